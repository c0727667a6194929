"""Pure, seeded planning of one scene: a room, 2-5 articulated objects placed in it, their joint states, cameras.

The plan is a function of (config, seed, scene id, object records, their measured geometry) alone: no SAPIEN.
Frames: `_room` is the scene's world frame (z up, the floor is z = 0, the room spans [0, Lx] x [0, Ly]); `_obj`
an object's frame as SAPIEN loads it at its scale (the URDF frame times `scale`), placed by `T_room_obj`.

Placement (seeded rejection sampling, walls and neighbours as axis-aligned boxes):
- floor categories stand with their back to a wall, their front (-x of the object frame) along the wall's inward
  normal, `wall_gap_m` from it, min z = 0, at least `neighbour_gap_m[0]` from every other box;
- ON_SUPPORT categories stand on a plain box support (a counter) that is itself placed like a floor object;
- yaws are multiples of 90 degrees, so the rest footprint (the all-closed box after scale and rotation) is exact.
Openings: each opened part's swept box (geometry.PartBoxes.swept_obj) must clear the walls, the floor, the
supports, every other object's rest box and the openings already chosen for other objects; if the drawn openness
does not, the largest sampled openness that does is found by bisection and the blocker is recorded.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np

from opdsynth.assets.manifest import SPLITS, ObjectRecord, PartRecord
from opdsynth.render.plan import LightSpec, RenderConfig, look_at_T_world_cam
from opdsynth.render.seeds import object_rng
from opdsynth.scenes.camera import CAMERAS, OPDMULTI_CAMERA, CameraSpec
from opdsynth.scenes.geometry import (
    MAX_FOOTPRINT_M,
    ObjectGeometry,
    PartBoxes,
    box_room,
    boxes_overlap,
    inflate,
    on_support,
    size_prior_m,
)

STATE_KINDS = ("closed", "one open", "several open")
FLAVOURS = ("opd", "opdmulti")  # what the files are written for: OPD's loader, or OPDMulti's (scenes/flavours.py)
MIN_PART_FRAC = {"opd": 0.005, "opdmulti": 0.05}  # default share of the image a part needs, per flavour
VIEW_INTENTS = ("objects", "empty")
FIRST_SCENE_ID = 1_000_000  # scene ids start here, above every PartNet-Mobility model id
WALL_THICKNESS_M = 0.1

Vec3 = tuple[float, float, float]
Box = tuple[Vec3, Vec3]
Matrix4 = tuple[tuple[float, ...], ...]


@dataclass(frozen=True)
class SceneConfig:
    render: RenderConfig = field(default_factory=lambda: RenderConfig(size=256))  # size, fov, rle, png level
    objects: tuple[int, int] = (2, 5)  # articulated objects per scene, inclusive
    views: int = 4
    open_states: int = 1  # drawn joint states per scene, rendered from every view besides the all-closed one
    state_probs: tuple[float, float, float] = (0.4, 0.4, 0.2)  # per object: all closed / one open / several open
    openness_range: tuple[float, float] = (0.2, 1.0)  # drawn openness of an opened part, uniform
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
        if self.flavour not in FLAVOURS:
            raise ValueError(f"SceneConfig.flavour = {self.flavour!r}: expected one of {', '.join(FLAVOURS)}")
        if self.camera is not None and self.camera not in CAMERAS:
            raise ValueError(f"SceneConfig.camera = {self.camera!r}: expected one of {', '.join(CAMERAS)}")
        lo, hi = self.objects
        if not 1 <= lo <= hi:
            raise ValueError(f"SceneConfig.objects = {self.objects}: need 1 <= low <= high")
        if self.views < 1 or self.open_states < 0:
            raise ValueError(f"SceneConfig: views = {self.views} must be >= 1, open_states >= 0")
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
class SceneState:
    index: int  # 0: every part of every object closed
    objects: tuple[ObjectState, ...]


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


# ---- room ---------------------------------------------------------------------------------------------------


def _pastel(rng: np.random.Generator, lo: float, hi: float) -> Vec3:
    base = rng.uniform(lo, hi)
    return _t3(np.clip(base + rng.uniform(-0.08, 0.08, 3), 0.0, 1.0))


def draw_room(config: SceneConfig, rng: np.random.Generator) -> RoomSpec:
    lx, ly = (float(v) for v in rng.uniform(*config.room_size_m, 2))
    layout = "corner" if rng.random() < 0.5 else "U"
    t, h = WALL_THICKNESS_M, config.wall_height_m
    walls = [
        Wall("x0", (1.0, 0.0), _box((-t, -t, 0.0), (0.0, ly + t, h)), _pastel(rng, 0.6, 0.95)),
        Wall("y0", (0.0, 1.0), _box((-t, -t, 0.0), (lx + t, 0.0, h)), _pastel(rng, 0.6, 0.95)),
    ]
    if layout == "U":
        walls.append(Wall("y1", (0.0, -1.0), _box((-t, ly, 0.0), (lx + t, ly + t, h)), _pastel(rng, 0.6, 0.95)))
    return RoomSpec(layout, (lx, ly), h, tuple(walls), floor_box(layout, (lx, ly)), _pastel(rng, 0.25, 0.65))


def floor_box(layout: str, size_m: tuple[float, float]) -> Box:
    """The floor slab (top at z = 0) under a room of this layout and size, walls included."""
    (lx, ly), t = size_m, WALL_THICKNESS_M
    return _box((-t, -t, -t), (lx, ly + (t if layout == "U" else 0.0), 0.0))


def room_obstacles(room: RoomSpec) -> list[tuple[str, Box]]:
    return [(w.name, w.box_room) for w in room.walls] + [("floor", room.floor_box_room)]


# ---- placement ----------------------------------------------------------------------------------------------


def draw_scale(rng: np.random.Generator, category: str, geo: ObjectGeometry) -> tuple[float, float]:
    """(scale, drawn height in m): the all-closed height drawn from the category's prior, the larger horizontal
    side capped at MAX_FOOTPRINT_M."""
    height = float(rng.uniform(*size_prior_m(category)))
    ext = geo.extent_obj
    scale = height / max(float(ext[2]), 1e-6)
    cap = MAX_FOOTPRINT_M["support" if on_support(category) else "floor"]
    scale = min(scale, cap / max(float(ext[0]), float(ext[1]), 1e-6))
    return scale, height


def _wall_slot(rng, room: RoomSpec, wall: Wall, extent_xy, gap: float) -> tuple[float, float] | None:
    """The min-xy corner of a footprint of `extent_xy` with its back `gap` from `wall`, at a random place along it."""
    (lx, ly), (ex, ey), edge = room.size_m, extent_xy, 0.01
    nx, ny = wall.normal_room
    if nx != 0.0:
        if ly - ey - 2 * edge < 0:
            return None
        x0 = gap if nx > 0 else lx - gap - ex
        return x0, float(rng.uniform(edge, ly - ey - edge))
    if lx - ex - 2 * edge < 0:
        return None
    y0 = gap if ny > 0 else ly - gap - ey
    return float(rng.uniform(edge, lx - ex - edge)), y0


def _clear(box: Box, obstacles: list[tuple[str, Box]], margin_m: float) -> str | None:
    """The first obstacle that `box`, grown by `margin_m` sideways, overlaps; None if none."""
    grown = inflate(box, margin_m)
    for name, other in obstacles:
        if boxes_overlap(grown if not name.startswith(("x", "y", "floor")) else box, other):
            return name
    return None


@dataclass(frozen=True)
class _Pose:
    yaw: float
    T: np.ndarray
    box: Box


def _posed(geo: ObjectGeometry, scale: float, yaw: float, corner_xy, z0: float) -> _Pose:
    R = _rotation_z_exact(yaw)
    T = np.eye(4)
    T[:3, :3] = R
    lo, _ = box_room(geo.closed_min_obj, geo.closed_max_obj, scale, T)
    T[:3, 3] = np.array([corner_xy[0], corner_xy[1], z0]) - lo
    return _Pose(yaw, T, _box(*box_room(geo.closed_min_obj, geo.closed_max_obj, scale, T)))


def _rotated_extent(geo: ObjectGeometry, scale: float, yaw: float) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = _rotation_z_exact(yaw)
    lo, hi = box_room(geo.closed_min_obj, geo.closed_max_obj, scale, T)
    return hi - lo


def _place(rng, config: SceneConfig, room: RoomSpec, geo: ObjectGeometry, scale: float, obstacles, n_supports):
    """One object against a wall: on the floor (`n_supports` None) or on a new support box (the scene has
    `n_supports` already). Returns (pose, wall name, the new support or None), or None after `placement_tries`."""
    for _ in range(config.placement_tries):
        wall = room.walls[int(rng.integers(len(room.walls)))]
        yaw = yaw_facing(wall.normal_room)
        ext = _rotated_extent(geo, scale, yaw)
        gap = float(rng.uniform(*config.wall_gap_m))
        if n_supports is None:  # on the floor
            corner = _wall_slot(rng, room, wall, ext[:2], gap)
            if corner is None:
                continue
            pose = _posed(geo, scale, yaw, corner, 0.0)
            if _clear(pose.box, obstacles, config.neighbour_gap_m[0]) is None:
                return pose, wall.name, None
            continue
        margins = rng.uniform(*config.support_margin_m, 3)  # sides, front
        height = float(rng.uniform(*config.support_height_m))
        normal = np.array([*wall.normal_room, 0.0])
        side = np.abs(np.array([normal[1], normal[0], 0.0]))
        s_ext = ext + 2 * margins[0] * side + margins[2] * np.abs(normal)
        corner = _wall_slot(rng, room, wall, s_ext[:2], gap)
        if corner is None:
            continue
        s_box = _box((corner[0], corner[1], 0.0), (corner[0] + s_ext[0], corner[1] + s_ext[1], height))
        if _clear(s_box, obstacles, config.neighbour_gap_m[0]) is not None:
            continue
        # centred along the wall, its back at the support's back (plus the side margin)
        o_corner = np.array(corner) + margins[0] * side[:2]
        if normal[0] < 0 or normal[1] < 0:  # the wall is on the max side: the back is the max side
            o_corner += (s_ext[:2] - ext[:2] - 2 * margins[0] * side[:2]) * np.abs(normal[:2])
        pose = _posed(geo, scale, yaw, o_corner, height)
        support = SupportBox(f"support{n_supports + 1}", s_box, _pastel(rng, 0.3, 0.8))
        return pose, wall.name, support
    return None


def pick_objects(config: SceneConfig, rng, records: Sequence[ObjectRecord]) -> tuple[str, list[ObjectRecord]]:
    """A split (weighted by its number of objects) and 2-5 objects of it (repeated only if it has too few)."""
    pool = [r for r in records if r.parts and r.split in SPLITS]
    if not pool:
        raise ValueError("no object with an openable part in a split (train, valid, test) to build scenes of")
    splits = sorted({r.split for r in pool}, key=SPLITS.index)
    counts = np.array([sum(r.split == s for r in pool) for s in splits], float)
    split = splits[int(rng.choice(len(splits), p=counts / counts.sum()))]
    cands = sorted((r for r in pool if r.split == split), key=lambda r: r.model_id)
    n = int(rng.integers(config.objects[0], config.objects[1] + 1))
    picks = rng.choice(len(cands), size=n, replace=len(cands) < n)
    return split, [cands[int(i)] for i in picks]


def place_objects(config, rng, room: RoomSpec, chosen: list[ObjectRecord], geometry: Mapping[int, ObjectGeometry]):
    """Floor objects first, in draw order, then those on supports. Returns (placed, supports, notes)."""
    order = sorted(range(len(chosen)), key=lambda i: (on_support(chosen[i].category), i))
    obstacles = room_obstacles(room)
    placed: list[PlacedObject] = []
    supports: list[SupportBox] = []
    notes = []
    for i in order:
        rec = chosen[i]
        geo = geometry[rec.model_id]
        scale, height = draw_scale(rng, rec.category, geo)
        got = _place(rng, config, room, geo, scale, obstacles, len(supports) if on_support(rec.category) else None)
        if got is None:
            notes.append(
                f"object {rec.model_id} ({rec.category}) left out: no free place in {config.placement_tries} tries"
            )
            continue
        pose, wall, support = got
        if support is not None:
            supports.append(support)
            obstacles.append((support.name, support.box_room))
        instance = len(placed) + 1
        diagonal = float(np.linalg.norm(geo.extent_obj) * scale)
        placed.append(
            PlacedObject(
                instance,
                rec,
                float(scale),
                float(pose.yaw),
                _matrix(pose.T),
                wall,
                "floor" if support is None else support.name,
                pose.box,
                height,
                diagonal,
            )
        )
        obstacles.append((f"object {instance}", pose.box))
    return placed, supports, notes


# ---- joint states -------------------------------------------------------------------------------------------


def scaled_value(part: PartRecord, scale: float, openness: float) -> float:
    """The joint value at `openness` of an object loaded at `scale`: prismatic values scale with it."""
    value = part.closed_value + part.range * openness
    return value * scale if part.joint_type == "prismatic" else value


def clamp_openness(
    boxes: PartBoxes, target: float, scale: float, T_room_obj: np.ndarray, obstacles: list[tuple[str, Box]]
) -> tuple[float, str | None]:
    """(openness, blocker): `target` if the part's swept box up to it clears every obstacle; else the largest
    sampled openness k / K below it that clears (bisection: the swept box only grows with k), and the first
    obstacle the target hit. 0 when no opening clears."""

    def blocker(openness: float) -> str | None:
        box = box_room(*boxes.swept_obj(openness), scale, T_room_obj)
        return next((name for name, other in obstacles if boxes_overlap(box, other)), None)

    hit = blocker(target)
    if hit is None:
        return target, None
    k = len(boxes.boxes_obj) - 1
    lo, hi = 0, min(k, int(math.floor(target * k + 1e-9)))  # lo clears (closed), the answer is in [lo, hi]
    if blocker(hi / k) is None:
        return hi / k, hit
    while hi - lo > 1:  # invariant: lo clears, hi does not
        mid = (lo + hi) // 2
        if blocker(mid / k) is None:
            lo = mid
        else:
            hi = mid
    return lo / k, hit


def _closed_state(obj: PlacedObject) -> ObjectState:
    qpos = {p.joint: scaled_value(p, obj.scale, 0.0) for p in obj.record.parts}
    return ObjectState(obj.instance, "closed", (), tuple({**qpos, **_held(obj)}.items()))


def _held(obj: PlacedObject) -> dict[str, float]:
    return {h.joint: h.value * (obj.scale if h.type == "prismatic" else 1.0) for h in obj.record.held}


def draw_state(config: SceneConfig, rng, index: int, room, supports, placed, geometry) -> SceneState:
    """Per object a kind (all closed / one part open / several open, `state_probs`), openness U(openness_range)
    per opened part, each clamped against walls, floor, supports, other objects and their openings so far."""
    static = room_obstacles(room) + [(s.name, s.box_room) for s in supports]
    openings: list[tuple[int, str, Box]] = []  # (instance, name, swept box) of parts opened so far
    probs = np.array(config.state_probs, float)
    out = []
    for obj in placed:
        kind = STATE_KINDS[int(rng.choice(3, p=probs / probs.sum()))]
        parts = obj.record.parts
        if kind == "several open" and len(parts) < 2:
            kind = "one open"
        n_open = (
            {"closed": 0, "one open": 1}[kind] if kind != "several open" else int(rng.integers(2, len(parts) + 1))
        )
        chosen = sorted(int(i) for i in rng.choice(len(parts), size=n_open, replace=False))
        targets = rng.uniform(*config.openness_range, n_open)
        T = np.array(obj.T_room_obj)
        obstacles = static + [(f"object {o.instance}", o.box_room) for o in placed if o.instance != obj.instance]
        obstacles += [(name, box) for inst, name, box in openings if inst != obj.instance]
        states, qpos = [], {p.joint: scaled_value(p, obj.scale, 0.0) for p in parts}
        for i, target in zip(chosen, targets, strict=True):
            part = parts[i]
            boxes = geometry[obj.model_id].part(part.part_id)
            openness, hit = clamp_openness(boxes, float(target), obj.scale, T, obstacles)
            value = scaled_value(part, obj.scale, openness)
            qpos[part.joint] = value
            states.append(PartState(part.part_id, part.joint, float(target), float(openness), value, hit))
            if openness > 0:
                swept = _box(*box_room(*boxes.swept_obj(openness), obj.scale, T))
                openings.append((obj.instance, f"object {obj.instance} part {part.part_id}", swept))
        out.append(ObjectState(obj.instance, kind, tuple(states), tuple({**qpos, **_held(obj)}.items())))
    return SceneState(index, tuple(out))


# ---- cameras ------------------------------------------------------------------------------------------------


def _view(index, intent, targets, eye, target, width_m) -> SceneView:
    eye, target = np.asarray(eye, float), np.asarray(target, float)
    d = eye - target
    dist = float(np.linalg.norm(d))
    return SceneView(
        index,
        intent,
        tuple(targets),
        _matrix(look_at_T_world_cam(eye, target)),
        math.degrees(math.atan2(d[1], d[0])),
        math.degrees(math.asin(np.clip(d[2] / max(dist, 1e-9), -1.0, 1.0))),
        dist,
        dist / max(width_m, 1e-6),
        VIEW_INTENTS.index(intent),
    )


def _inside_room(room: RoomSpec, xy, margin: float = 0.3) -> np.ndarray:
    lx, ly = room.size_m
    return np.clip(np.asarray(xy, float), [margin, margin], [lx - margin, ly - margin])


def _eye_free(eye, placed, supports) -> bool:
    boxes = [o.box_room for o in placed] + [s.box_room for s in supports]
    return not any(boxes_overlap(inflate(b, 0.3), (eye - 0.01, eye + 0.01), 0.0) for b in boxes)


def draw_view(config: SceneConfig, rng, index: int, room: RoomSpec, placed, supports) -> SceneView:
    """A camera at eye height: aimed at 1-3 neighbouring objects from in front (+-45 degrees), or, with
    probability `empty_view_share`, at the stretch of wall farthest from every object."""
    intent = "empty" if rng.random() < config.empty_view_share or not placed else "objects"
    cam = config.camera_spec
    # the narrower field of view frames what is aimed at
    fov = math.radians(cam.fov_deg) if cam.width >= cam.height else 2.0 * math.atan(cam.width / 2.0 / cam.focal_px)
    for _ in range(20):
        eye_z = float(rng.uniform(*config.eye_height_m))
        if intent == "empty":
            wall = room.walls[int(rng.integers(len(room.walls)))]
            lo, hi = np.array(wall.box_room[0]), np.array(wall.box_room[1])
            along = 1 if wall.normal_room[0] != 0 else 0
            cands = []
            for s in np.linspace(0.1, 0.9, 9):
                p = (lo + hi) / 2.0
                p[along] = lo[along] + s * (hi[along] - lo[along])
                p[1 - along] = lo[1 - along] if np.sum(wall.normal_room) < 0 else hi[1 - along]
                dist = min([float(np.linalg.norm(p[:2] - np.mean(o.box_room, 0)[:2])) for o in placed] or [9.9])
                cands.append((dist, tuple(p)))
            target = np.array(max(cands)[1])
            target[2] = float(rng.uniform(0.9, 1.5))
            eye_xy = target[:2] + np.asarray(wall.normal_room) * float(rng.uniform(0.8, 1.6))
            width, targets = 1.0, ()
        else:
            anchor = placed[int(rng.integers(len(placed)))]
            k = int(rng.integers(1, min(3, len(placed)) + 1))
            centre = lambda o: np.mean(o.box_room, 0)  # noqa: E731
            near = sorted(placed, key=lambda o: float(np.linalg.norm(centre(o) - centre(anchor))))[:k]
            lo = np.min([o.box_room[0] for o in near], 0)
            hi = np.max([o.box_room[1] for o in near], 0)
            target = (lo + hi) / 2.0
            front = np.sum([[-math.cos(o.yaw_rad), -math.sin(o.yaw_rad)] for o in near], 0)
            if np.linalg.norm(front) < 0.1:
                front = np.array([-math.cos(anchor.yaw_rad), -math.sin(anchor.yaw_rad)])
            front = front / np.linalg.norm(front)
            turn = math.radians(float(rng.uniform(-45.0, 45.0)))
            c, s = math.cos(turn), math.sin(turn)
            direction = np.array([c * front[0] - s * front[1], s * front[0] + c * front[1]])
            width = float(max(hi[0] - lo[0], hi[1] - lo[1], hi[2] - lo[2]))
            dist = max(1.0, 0.65 * width / math.tan(fov / 2.0)) * float(rng.uniform(1.0, 1.4))
            eye_xy = target[:2] + dist * direction
            targets = tuple(o.instance for o in near)
        eye = np.array([*_inside_room(room, eye_xy), eye_z])
        if _eye_free(eye, placed, supports):
            break
    return _view(index, intent, targets, eye, target, width)


# ---- the scene ----------------------------------------------------------------------------------------------


def draw_light(config: SceneConfig, rng) -> LightSpec:
    dirs = []
    for _ in range(2):
        a, e = rng.uniform(0, 2 * math.pi), rng.uniform(math.radians(30), math.radians(75))
        dirs.append((-math.cos(e) * math.cos(a), -math.cos(e) * math.sin(a), -math.sin(e)))
    r = config.render
    return LightSpec(
        float(rng.uniform(*r.ambient_range)),
        tuple(dirs),
        tuple(float(rng.uniform(*r.light_range)) * w for w in (1.0, 0.5)),
    )


def plan_scene(
    config: SceneConfig,
    seed: int,
    scene_id: int,
    records: Sequence[ObjectRecord],
    geometry: Mapping[int, ObjectGeometry],
) -> ScenePlan:
    """Every decision of one scene, from (config, seed, scene id) and the objects to draw from; `geometry` maps
    each model id of `records` to its measured boxes (geometry.object_geometry)."""
    room = draw_room(config, scene_rng(seed, scene_id, "room"))
    obj_rng = scene_rng(seed, scene_id, "objects")
    split, chosen = pick_objects(config, obj_rng, records)
    missing = sorted({r.model_id for r in chosen} - set(geometry))
    if missing:
        raise KeyError(f"plan_scene: no geometry for objects {missing}; measure them with object_geometry")
    placed, supports, notes = place_objects(config, obj_rng, room, chosen, geometry)
    states = [SceneState(0, tuple(_closed_state(o) for o in placed))]
    for k in range(1, config.open_states + 1):
        rng = scene_rng(seed, scene_id, f"state{k}")
        states.append(draw_state(config, rng, k, room, supports, placed, geometry))
    view_rng = scene_rng(seed, scene_id, "views")
    views = tuple(draw_view(config, view_rng, i, room, placed, supports) for i in range(config.views))
    light = draw_light(config, scene_rng(seed, scene_id, "light"))
    return ScenePlan(
        scene_id, seed, split, room, tuple(supports), tuple(placed), tuple(states), views, light, tuple(notes)
    )
