"""Pure, seeded planning of one scene: a room, 2-5 articulated objects placed in it, distractors, joint states,
cameras.

The plan is a function of (config, seed, scene id, object records, their measured geometry) alone: no SAPIEN.
The records are in records.py, the room and the placement of objects and distractors in placement.py, the joint
states in states.py; here the cameras, the light, `draw_open_state` (a drawn state with its own views, redrawn
until acceptable) and `plan_scene`, which runs them in order (each from its own seeded stream).

Openings: each opened part's swept box (geometry.PartBoxes.swept_obj) must clear the walls, the floor, the
supports, the distractors, every other object's rest box and the openings already chosen for other objects; if
the drawn openness does not, the largest sampled openness that does is found by bisection and the blocker is
recorded (states.clamp_openness).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import replace

import numpy as np

from opdsynth.assets.manifest import ObjectRecord
from opdsynth.render.plan import LightSpec, look_at_T_world_cam
from opdsynth.scenes.geometry import ObjectGeometry, boxes_overlap, inflate
from opdsynth.scenes.placement import (
    draw_room,
    pick_objects,
    place_distractors,
    place_objects,
)
from opdsynth.scenes.records import (
    VIEW_INTENTS,
    Distractor,
    PlacedObject,
    RoomSpec,
    SceneConfig,
    ScenePlan,
    SceneState,
    SceneView,
    SupportBox,
    _matrix,
    scene_rng,
)
from opdsynth.scenes.states import acceptable, closed_state, draw_state, opened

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


def _eye_free(eye, placed, supports, distractors=()) -> bool:
    boxes = [o.box_room for o in placed] + [s.box_room for s in supports] + [d.box_room for d in distractors]
    return not any(boxes_overlap(inflate(b, 0.3), (eye - 0.01, eye + 0.01), 0.0) for b in boxes)


def draw_view(
    config: SceneConfig,
    rng,
    index: int,
    room: RoomSpec,
    placed,
    supports,
    distractors: Sequence[Distractor] = (),
    anchors: Sequence[PlacedObject] = (),
) -> SceneView:
    """A camera at eye height, outside every object, support and distractor: aimed at 1-3 neighbouring objects
    from in front (+-45 degrees), or, with probability `empty_view_share`, at the stretch of wall farthest from
    every object. Given `anchors` (the objects a state opens), always at one of them and its neighbours."""
    empty = not anchors and (rng.random() < config.empty_view_share or not placed)
    intent = "empty" if empty else "objects"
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
            pool = anchors or placed
            anchor = pool[int(rng.integers(len(pool)))]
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
        if _eye_free(eye, placed, supports, distractors):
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


def draw_open_state(
    config: SceneConfig,
    seed: int,
    scene_id: int,
    index: int,
    first_try: int,
    room: RoomSpec,
    supports: Sequence[SupportBox],
    placed: Sequence[PlacedObject],
    distractors: Sequence[Distractor],
    geometry: Mapping[int, ObjectGeometry],
    previous: Sequence[SceneState],
) -> SceneState | None:
    """Drawn state `index`: the first of the draws `first_try`, ..., `state_tries` - 1 (each from the stream
    state<index>.try<t>) that is acceptable (states.acceptable against `previous`), with `views` views of its own
    aimed at the objects it opens (stream state<index>.try<t>.views); None if no draw is."""
    for t in range(first_try, config.state_tries):
        rng = scene_rng(seed, scene_id, f"state{index}.try{t}")
        state = draw_state(config, rng, index, room, supports, placed, geometry, distractors)
        if not acceptable(config, state, previous):
            continue
        opened_at = {inst for inst, _ in opened(state, config.min_openness)}
        anchors = [o for o in placed if o.instance in opened_at]
        view_rng = scene_rng(seed, scene_id, f"state{index}.try{t}.views")
        views = tuple(
            draw_view(config, view_rng, i, room, placed, supports, distractors, anchors)
            for i in range(config.views)
        )
        return replace(state, attempt=t, views=views)
    return None


def plan_scene(
    config: SceneConfig,
    seed: int,
    scene_id: int,
    records: Sequence[ObjectRecord],
    geometry: Mapping[int, ObjectGeometry],
) -> ScenePlan:
    """Every decision of one scene, from (config, seed, scene id) and the objects to draw from; `geometry` maps
    each model id of `records` to its measured boxes (geometry.object_geometry). Records without openable parts
    that have geometry are the scene's PartNet-Mobility distractors (those of the scene's split)."""
    room = draw_room(config, scene_rng(seed, scene_id, "room"))
    obj_rng = scene_rng(seed, scene_id, "objects")
    split, chosen = pick_objects(config, obj_rng, records)
    missing = sorted({r.model_id for r in chosen} - set(geometry))
    if missing:
        raise KeyError(f"plan_scene: no geometry for objects {missing}; measure them with object_geometry")
    placed, supports, notes = place_objects(config, obj_rng, room, chosen, geometry)
    partless = sorted(
        (r for r in records if not r.parts and r.split == split and r.model_id in geometry),
        key=lambda r: r.model_id,
    )
    distractors, more_notes = place_distractors(
        config, scene_rng(seed, scene_id, "distractors"), room, placed, supports, geometry, partless
    )
    states = [SceneState(0, tuple(closed_state(o) for o in placed))]
    left_out = []
    for k in range(1, config.states + 1):
        state = draw_open_state(
            config, seed, scene_id, k, 0, room, supports, placed, distractors, geometry, states
        )
        if state is None:
            left_out.append(k)
            more_notes.append(f"state {k} left out: no draw of {config.state_tries} opens a part by "
                              f"{config.min_openness} and differs from the states before it")  # fmt: skip
        else:
            states.append(state)
    view_rng = scene_rng(seed, scene_id, "views")
    views = tuple(draw_view(config, view_rng, i, room, placed, supports, distractors) for i in range(config.views))
    light = draw_light(config, scene_rng(seed, scene_id, "light"))
    return ScenePlan(
        scene_id, seed, split, room, tuple(supports), tuple(placed), tuple(states), views, light,
        tuple(notes + more_notes), tuple(distractors), tuple(left_out),
    )  # fmt: skip
