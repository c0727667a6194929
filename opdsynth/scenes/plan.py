"""Pure, seeded planning of one scene: a room, 2-5 articulated objects placed in it, their joint states, cameras.

The plan is a function of (config, seed, scene id, object records, their measured geometry) alone: no SAPIEN.
The records are in records.py, the room and the placement of objects in placement.py; here the joint states, the
cameras, the light and `plan_scene`, which runs them in order (each from its own seeded stream).

Openings: each opened part's swept box (geometry.PartBoxes.swept_obj) must clear the walls, the floor, the
supports, every other object's rest box and the openings already chosen for other objects; if the drawn openness
does not, the largest sampled openness that does is found by bisection and the blocker is recorded.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence

import numpy as np

from opdsynth.assets.manifest import ObjectRecord, PartRecord
from opdsynth.render.plan import LightSpec, look_at_T_world_cam
from opdsynth.scenes.geometry import ObjectGeometry, PartBoxes, box_room, boxes_overlap, inflate
from opdsynth.scenes.placement import draw_room, floor_box, pick_objects, place_objects, room_obstacles
from opdsynth.scenes.records import (
    FIRST_SCENE_ID,
    FLAVOURS,
    MIN_PART_FRAC,
    STATE_KINDS,
    VIEW_INTENTS,
    WALL_THICKNESS_M,
    Box,
    ObjectState,
    PartState,
    PlacedObject,
    RoomSpec,
    SceneConfig,
    ScenePlan,
    SceneState,
    SceneView,
    SupportBox,
    Wall,
    _box,
    _matrix,
    scene_rng,
)

__all__ = [  # what callers import from here: the records and placement as well as the planning
    "FIRST_SCENE_ID", "FLAVOURS", "MIN_PART_FRAC", "STATE_KINDS", "VIEW_INTENTS", "WALL_THICKNESS_M",
    "ObjectState", "PartState", "PlacedObject", "RoomSpec", "SceneConfig", "ScenePlan", "SceneState", "SceneView",
    "SupportBox", "Wall", "clamp_openness", "draw_light", "draw_room", "draw_state", "draw_view", "floor_box",
    "pick_objects", "place_objects", "plan_scene", "room_obstacles", "scaled_value", "scene_rng",
]  # fmt: skip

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
