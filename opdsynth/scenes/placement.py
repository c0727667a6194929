"""Seeded placement of a scene's room and objects (rejection sampling, walls and neighbours as axis-aligned boxes).

- floor categories stand with their back to a wall, their front (-x of the object frame) along the wall's inward
  normal, `wall_gap_m` from it, min z = 0, at least `neighbour_gap_m[0]` from every other box;
- ON_SUPPORT categories stand on a plain box support (a counter) that is itself placed like a floor object;
- yaws are multiples of 90 degrees, so the rest footprint (the all-closed box after scale and rotation) is exact;
- distractors (objects without openable parts) are placed last, by the same rules or free-standing in the room,
  clear of every object's box with its parts open by `min_openness`: they hide parts from some cameras and may
  clamp a wide opening, never one below the minimum.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from opdsynth.assets.manifest import SPLITS, ObjectRecord
from opdsynth.assets.procedural.distractors import INTERIOR_KINDS, make_distractor, pieces_box
from opdsynth.scenes.geometry import (
    MAX_FOOTPRINT_M,
    ObjectGeometry,
    box_room,
    boxes_overlap,
    inflate,
    on_support,
    size_prior_m,
)
from opdsynth.scenes.records import (
    WALL_THICKNESS_M,
    Box,
    Distractor,
    PlacedObject,
    RoomSpec,
    SceneConfig,
    SupportBox,
    Vec3,
    Wall,
    _box,
    _matrix,
    _rotation_z_exact,
    _t3,
    yaw_facing,
)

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


# ---- distractors --------------------------------------------------------------------------------------------


def opening_boxes(
    placed: Sequence[PlacedObject], geometry: Mapping[int, ObjectGeometry], openness: float
) -> list[tuple[str, Box]]:
    """Per object the box around it with every part open by `openness`: no distractor stands there, so that a
    distractor may clamp a wider opening but never keeps a part from opening by `openness`."""
    out = []
    for obj in placed:
        T = np.array(obj.T_room_obj)
        boxes = [obj.box_room] + [
            box_room(*geo_part.swept_obj(openness), obj.scale, T) for geo_part in geometry[obj.model_id].parts
        ]
        out.append((f"object {obj.instance} open", _box(np.min([b[0] for b in boxes], 0), np.max([b[1] for b in boxes], 0))))  # fmt: skip
    return out


def _interior_corner(rng, room: RoomSpec, ext, placed, fronts) -> np.ndarray:
    """The min-xy corner of a free-standing footprint of `ext`: in front of an object (between it and where
    cameras stand) or anywhere in the room."""
    lx, ly = room.size_m
    if placed and rng.random() < 0.7:
        i = int(rng.integers(len(placed)))
        obj, (_, (lo, hi)) = placed[i], fronts[i]
        normal = np.array([-np.cos(obj.yaw_rad), -np.sin(obj.yaw_rad)]).round(12)
        centre = (np.asarray(lo[:2]) + np.asarray(hi[:2])) / 2.0
        half = (np.asarray(hi[:2]) - np.asarray(lo[:2])) / 2.0
        reach = float(np.abs(normal) @ half) + float(np.abs(normal) @ ext[:2]) / 2.0
        side = np.array([-normal[1], normal[0]])
        along = float(rng.uniform(-1.0, 1.0)) * float(np.abs(side) @ half)
        centre = centre + normal * (reach + float(rng.uniform(0.05, 0.6))) + side * along
    else:
        centre = rng.uniform([0.0, 0.0], [lx, ly])
    corner = centre - ext[:2] / 2.0
    return np.clip(corner, [0.05, 0.05], [lx - ext[0] - 0.05, ly - ext[1] - 0.05])


def place_distractors(
    config: SceneConfig,
    rng: np.random.Generator,
    room: RoomSpec,
    placed: Sequence[PlacedObject],
    supports: Sequence[SupportBox],
    geometry: Mapping[int, ObjectGeometry],
    partless: Sequence[ObjectRecord] = (),
) -> tuple[list[Distractor], list[str]]:
    """`config.distractors` objects without openable parts: free-standing (a table, a chair, a box on the floor;
    share `distractor_interior_share`) or back to a wall (a shelf, a table, a box, or a PartNet-Mobility object of
    `partless`, whose geometry is in `geometry`), clear of the walls, the supports, each other and every object's
    box with its parts open by `min_openness`. Returns (distractors, notes on those with no free place)."""
    fronts = opening_boxes(placed, geometry, config.min_openness)
    obstacles = room_obstacles(room) + [(s.name, s.box_room) for s in supports] + fronts
    out: list[Distractor] = []
    notes = []
    for _ in range(config.distractors):
        interior = rng.random() < config.distractor_interior_share
        record = None
        if interior:
            kind = INTERIOR_KINDS[int(rng.integers(len(INTERIOR_KINDS)))]
        elif partless and rng.random() < 0.5:
            record = partless[int(rng.integers(len(partless)))]
            kind = record.category
        else:
            kind = ("shelf", "table", "box")[int(rng.integers(3))]
        if record is None:
            pieces = make_distractor(kind, rng)
            geo, scale = ObjectGeometry(-1, *pieces_box(pieces), ()), 1.0
        else:
            pieces, geo = (), geometry[record.model_id]
            scale, _ = draw_scale(rng, record.category, geo)
        got = None
        if interior:
            for _ in range(config.placement_tries):
                yaw = float(rng.integers(4)) * np.pi / 2.0
                corner = _interior_corner(rng, room, _rotated_extent(geo, scale, yaw), placed, fronts)
                pose = _posed(geo, scale, yaw, corner, 0.0)
                if _clear(pose.box, obstacles, config.neighbour_gap_m[0]) is None:
                    got = (pose, None)
                    break
        else:
            at_wall = _place(rng, config, room, geo, scale, obstacles, None)
            got = None if at_wall is None else at_wall[:2]
        index = len(out) + 1
        if got is None:
            notes.append(f"distractor {kind} left out: no free place in {config.placement_tries} tries")
            continue
        pose, wall = got
        d = Distractor(
            index, kind, record, pieces, float(scale), float(pose.yaw), _matrix(pose.T),
            "interior" if interior else "wall", wall, pose.box,
        )  # fmt: skip
        out.append(d)
        obstacles.append((d.name, d.box_room))
    return out, notes
