"""The records of a scene plan (kubric-style plain records, no SAPIEN): the config, the room, supports, placed
objects, joint states, views, and the plan that holds them; with the seeded streams and small helpers that the
planning modules share.

Frames: `_room` is the scene's world frame (z up, the floor is z = 0, the room spans [0, Lx] x [0, Ly]); `_obj`
an object's frame as SAPIEN loads it at its scale (the URDF frame times `scale`), placed by `T_room_obj`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from opdsynth.assets.manifest import ObjectRecord
from opdsynth.assets.procedural.distractors import BoxPiece
from opdsynth.dataset.records import FLAVOURS
from opdsynth.render.plan import VIEWS, LightSpec, RenderConfig
from opdsynth.render.seeds import object_rng
from opdsynth.scenes.camera import CAMERAS, OPDMULTI_CAMERA, CameraSpec

STATE_KINDS = ("closed", "one open", "several open")
MIN_PART_FRAC = {"opd": 0.005, "opdmulti": 0.05}  # default share of the image a part needs, per flavour
VIEW_INTENTS = ("objects", "empty")
DISTRACTOR_PLACES = ("wall", "interior")  # back to a wall like the objects, or free-standing in the room
FIRST_SCENE_ID = 1_000_000  # scene ids start here, above every PartNet-Mobility model id
WALL_THICKNESS_M = 0.1
# The render settings a scene reads (its image size and field of view, the PNG level, how masks are written, the
# light's ranges, the randomised looks less their environment map, which a room's walls hide: shots.py), declared
# once: SceneConfig's check (every other field of SceneConfig.render keeps its default), the scene hash (task.py)
# and `render`'s refusals (batch/config.ScenesJob.reads) follow from it.
SCENE_RENDER_READS = (
    "size", "fov_deg", "png_compression", "polygon_tolerance", "rle", "ambient_range", "light_range", "randomize",
)  # fmt: skip
SCENE_RENDER_IGNORES = ("encode_threads",)  # read by nothing that writes a scene's bytes, so free to differ

Vec3 = tuple[float, float, float]
Box = tuple[Vec3, Vec3]
Matrix4 = tuple[tuple[float, ...], ...]


@dataclass(frozen=True)
class SceneConfig:
    render: RenderConfig = field(default_factory=lambda: RenderConfig(size=256))  # size, fov, rle, png level
    objects: tuple[int, int] = (2, 5)  # articulated objects per scene, inclusive
    views: int = VIEWS
    # drawn joint states per scene besides the all-closed one, each with its own `views` views aimed at the
    # objects it opens (states.py); a state opens at least one part by `min_openness` after clamping
    states: int = 3
    state_probs: tuple[float, float, float] = (0.3, 0.4, 0.3)  # per object: all closed / one open / several open
    openness_range: tuple[float, float] = (0.3, 1.0)  # drawn openness of an opened part, uniform
    min_openness: float = 0.3  # an opening clamped below this (by a neighbour, a wall) leaves the part closed
    state_tries: int = 8  # draws of one state (at planning and after a render that shows none of its openings)
    distractors: int = 4  # objects without openable parts per scene (never annotated); 0: none
    distractor_interior_share: float = 0.7  # of the distractors, the share free-standing in the room
    empty_view_share: float = 0.1  # probability that a view aims at a bare wall (no openable part meant in view)
    min_part_frac: float | None = None  # share of the image's pixels a part needs; None: MIN_PART_FRAC[flavour]
    eye_height_m: tuple[float, float] = (1.0, 1.7)
    room_size_m: tuple[float, float] = (3.0, 5.0)  # each side of the floor, uniform
    wall_height_m: float = 2.6
    wall_gap_m: tuple[float, float] = (0.01, 0.03)  # an object's back to its wall
    neighbour_gap_m: tuple[float, float] = (0.02, 0.10)  # the least gap is kept to every box; drawn per object
    support_height_m: tuple[float, float] = (0.6, 0.9)
    support_margin_m: tuple[float, float] = (0.02, 0.10)  # support top beyond the object's footprint, per side
    placement_tries: int = 60
    flavour: str = "opd"  # one of FLAVOURS
    camera: str | None = None  # one of CAMERAS; None: "opdmulti" for the opdmulti flavour, else "default"

    def __post_init__(self) -> None:
        base = RenderConfig()
        unread = [
            f"{k} = {getattr(self.render, k)!r}"
            for k in RenderConfig.__dataclass_fields__
            if k not in SCENE_RENDER_READS + SCENE_RENDER_IGNORES and getattr(self.render, k) != getattr(base, k)
        ]
        if unread:
            raise ValueError(
                f"SceneConfig.render: {', '.join(unread)} would be ignored (a scene reads only "
                f"{', '.join(SCENE_RENDER_READS)} of it); leave them at their defaults"
            )
        if self.flavour not in FLAVOURS:
            raise ValueError(f"SceneConfig.flavour = {self.flavour!r}: expected one of {', '.join(FLAVOURS)}")
        if self.camera is not None and self.camera not in CAMERAS:
            raise ValueError(f"SceneConfig.camera = {self.camera!r}: expected one of {', '.join(CAMERAS)}")
        lo, hi = self.objects
        if not 1 <= lo <= hi:
            raise ValueError(f"SceneConfig.objects = {self.objects}: need 1 <= low <= high")
        if self.views < 1:
            raise ValueError(f"SceneConfig.views = {self.views}: must be >= 1")
        if self.states < 0 or self.state_tries < 1 or self.distractors < 0:
            raise ValueError(
                f"SceneConfig: states = {self.states} and distractors = {self.distractors} must be >= 0, "
                f"state_tries = {self.state_tries} >= 1"
            )
        lo_open, hi_open = self.openness_range
        if not 0.0 < self.min_openness <= hi_open <= 1.0 or not 0.0 <= lo_open <= hi_open:
            raise ValueError(
                f"SceneConfig: min_openness = {self.min_openness}, openness_range = {self.openness_range}: need "
                "0 < min_openness <= high, 0 <= low <= high <= 1"
            )
        if not 0.0 <= self.distractor_interior_share <= 1.0:
            raise ValueError(
                f"SceneConfig.distractor_interior_share = {self.distractor_interior_share}: in [0, 1]"
            )
        if len(self.state_probs) != 3 or min(self.state_probs) < 0 or sum(self.state_probs) <= 0:
            raise ValueError(f"SceneConfig.state_probs = {self.state_probs}: three weights >= 0 for {STATE_KINDS}")
        if not 0.0 <= self.part_frac < 1.0 or not 0.0 <= self.empty_view_share <= 1.0:
            raise ValueError("SceneConfig: min_part_frac must be in [0, 1), empty_view_share in [0, 1]")

    @property
    def part_frac(self) -> float:
        return MIN_PART_FRAC[self.flavour] if self.min_part_frac is None else self.min_part_frac

    @property
    def camera_spec(self) -> CameraSpec:
        name = self.camera or ("opdmulti" if self.flavour == "opdmulti" else "default")
        if name == "opdmulti":
            return OPDMULTI_CAMERA
        return CameraSpec(self.render.size, self.render.size, self.render.fov_deg)

    @property
    def min_part_pixels(self) -> int:
        cam = self.camera_spec
        return max(1, math.ceil(self.part_frac * cam.width * cam.height))


@dataclass(frozen=True)
class Wall:
    name: str  # x0 (the wall at x = 0), y0, y1 (at y = Ly)
    normal_room: tuple[float, float]  # inward, horizontal
    box_room: Box
    color_rgb: Vec3


@dataclass(frozen=True)
class RoomSpec:
    layout: str  # corner (walls x0, y0) | U (x0, y0, y1)
    size_m: tuple[float, float]  # Lx, Ly
    wall_height_m: float
    walls: tuple[Wall, ...]
    floor_box_room: Box
    floor_color_rgb: Vec3


@dataclass(frozen=True)
class SupportBox:
    name: str  # support<k>
    box_room: Box
    color_rgb: Vec3


@dataclass(frozen=True)
class PlacedObject:
    instance: int  # 1..n in the scene
    record: ObjectRecord
    scale: float  # SAPIEN's loader.scale
    yaw_rad: float  # about +z, a multiple of pi/2
    T_room_obj: Matrix4  # 4x4 object-to-room
    wall: str  # the wall its back is to
    support: str  # floor | support<k>
    box_room: Box  # all closed, after scale and pose
    height_prior_m: float  # the drawn height before the footprint cap
    diagonal_m: float  # scaled all-closed diagonal

    @property
    def model_id(self) -> int:
        return self.record.model_id


@dataclass(frozen=True)
class PartState:
    part_id: int
    joint: str
    target_openness: float  # drawn
    openness: float  # rendered: the target, or the largest sampled openness that clears
    value: float  # the joint value at the object's scale (rad, or m for prismatic joints)
    blocked_by: str | None  # what the target opening hit (wall x0, floor, object 2, support1), None if clear


@dataclass(frozen=True)
class ObjectState:
    instance: int
    kind: str  # one of STATE_KINDS (asked for; a blocked opening may leave a part closed)
    parts: tuple[PartState, ...]  # the parts that were to open
    qpos: tuple[tuple[str, float], ...]  # every active joint: parts, then held joints at rest


@dataclass(frozen=True)
class Distractor:
    """An object without openable parts: a PartNet-Mobility object whose record has no part (`record`), or one of
    opdsynth's own box-built tables, chairs, shelves and boxes (`pieces`, object frame). Never annotated."""

    index: int  # 1..n in the scene
    kind: str  # table | chair | shelf | box (procedural), or the PartNet-Mobility category
    record: ObjectRecord | None  # a PartNet-Mobility object, loaded like the objects; None: procedural
    pieces: tuple[BoxPiece, ...]  # procedural: boxes in the object frame (front -x, min z = 0); () for PartNet
    scale: float
    yaw_rad: float
    T_room_obj: Matrix4
    place: str  # one of DISTRACTOR_PLACES
    wall: str | None  # the wall its back is to (place "wall")
    box_room: Box

    @property
    def source(self) -> str:
        return "procedural" if self.record is None else "partnet"

    @property
    def name(self) -> str:
        return f"distractor{self.index}"


@dataclass(frozen=True)
class SceneState:
    index: int  # 0: every part of every object closed
    objects: tuple[ObjectState, ...]
    attempt: int = 0  # the draw (states.py: stream state<index>.try<attempt>) this state is; 0 for state 0
    views: tuple[SceneView, ...] = ()  # its own views (drawn states); () for state 0, which has the plan's


@dataclass(frozen=True)
class SceneView:
    index: int
    intent: str  # objects | empty
    targets: tuple[int, ...]  # instances aimed at
    T_world_cam: Matrix4  # 4x4 camera-to-room, OpenGL camera (x right, y up, looks down -z)
    azimuth_deg: float  # of the eye seen from the target, in the room's xy-plane from +x
    elevation_deg: float
    distance_m: float
    distance_scale: float  # distance over the width of what is aimed at
    mode: int = 0  # 0 objects, 1 empty (the image record's viewpoint.mode)


@dataclass(frozen=True)
class ScenePlan:
    scene_id: int
    seed: int
    split: str
    room: RoomSpec
    supports: tuple[SupportBox, ...]
    objects: tuple[PlacedObject, ...]
    states: tuple[SceneState, ...]
    views: tuple[SceneView, ...]
    light: LightSpec
    notes: tuple[str, ...] = ()  # what planning gave up on (an object with no free place)
    distractors: tuple[Distractor, ...] = ()
    states_left_out: tuple[int, ...] = ()  # drawn states with no acceptable draw in `state_tries` at planning

    def views_of(self, state: SceneState) -> tuple[SceneView, ...]:
        return state.views or self.views


def scene_rng(seed: int, scene_id: int, stream: str) -> np.random.Generator:
    return object_rng(seed, scene_id, f"scene/{stream}")


def _t3(v) -> Vec3:
    return (float(v[0]), float(v[1]), float(v[2]))


def _box(lo, hi) -> Box:
    return (_t3(lo), _t3(hi))


def _matrix(T: np.ndarray) -> Matrix4:
    return tuple(tuple(float(x) for x in row) for row in T)


def yaw_facing(normal_xy) -> float:
    """The yaw that turns the object's front (-x) onto `normal_xy`."""
    return math.atan2(-normal_xy[1], -normal_xy[0])


def _rotation_z_exact(yaw_rad: float) -> np.ndarray:
    c, s = round(math.cos(yaw_rad), 12), round(math.sin(yaw_rad), 12)  # exact for multiples of pi/2
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
