"""Joint states of a scene, purely from seeds: which parts of which objects open and how far, clamped so that every
opening clears the walls, the floor, the supports, the distractors, the other objects and their openings.

A drawn state (index >= 1) is worth an image only if it opens something: `acceptable` asks that it opens at least
one part by `min_openness` after clamping (an opening clamped below it leaves its part closed, so no sliver of a
door is annotated as open) and that it differs from every state drawn before it for the scene (another set of
opened parts, or one of them moved by OPENNESS_STEP or more). plan.draw_open_state draws until one is acceptable,
each try from its own stream; scenes/pipeline.py redraws again from the next try when no camera of a state shows
any of its openings.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence

import numpy as np

from opdsynth.assets.manifest import PartRecord
from opdsynth.scenes.geometry import ObjectGeometry, PartBoxes, box_room, boxes_overlap
from opdsynth.scenes.placement import room_obstacles
from opdsynth.scenes.records import (
    STATE_KINDS,
    Box,
    Distractor,
    ObjectState,
    PartState,
    PlacedObject,
    RoomSpec,
    SceneConfig,
    SceneState,
    SupportBox,
    _box,
)

OPENNESS_STEP = 0.2  # two states that open the same parts differ if one of them moves by this much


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


def held_values(obj: PlacedObject) -> dict[str, float]:
    return {h.joint: h.value * (obj.scale if h.type == "prismatic" else 1.0) for h in obj.record.held}


def closed_state(obj: PlacedObject) -> ObjectState:
    qpos = {p.joint: scaled_value(p, obj.scale, 0.0) for p in obj.record.parts}
    return ObjectState(obj.instance, "closed", (), tuple({**qpos, **held_values(obj)}.items()))


def draw_state(
    config: SceneConfig,
    rng: np.random.Generator,
    index: int,
    room: RoomSpec,
    supports: Sequence[SupportBox],
    placed: Sequence[PlacedObject],
    geometry: Mapping[int, ObjectGeometry],
    distractors: Sequence[Distractor] = (),
) -> SceneState:
    """Per object a kind (all closed / one part open / several open, `state_probs`), openness U(openness_range)
    per opened part, each clamped against walls, floor, supports, distractors, other objects and their openings
    so far; a part clamped below `min_openness` stays closed (its PartState says how far it was to open)."""
    static = room_obstacles(room) + [(s.name, s.box_room) for s in supports]
    static += [(d.name, d.box_room) for d in distractors]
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
            if openness < config.min_openness - 1e-9:
                openness = 0.0
            value = scaled_value(part, obj.scale, openness)
            qpos[part.joint] = value
            states.append(PartState(part.part_id, part.joint, float(target), float(openness), value, hit))
            if openness > 0:
                swept = _box(*box_room(*boxes.swept_obj(openness), obj.scale, T))
                openings.append((obj.instance, f"object {obj.instance} part {part.part_id}", swept))
        out.append(ObjectState(obj.instance, kind, tuple(states), tuple({**qpos, **held_values(obj)}.items())))
    return SceneState(index, tuple(out))


def opened(state: SceneState, min_openness: float) -> dict[tuple[int, int], float]:
    """(instance, part id) -> openness of every part the state opens by `min_openness` or more."""
    return {
        (o.instance, p.part_id): p.openness
        for o in state.objects
        for p in o.parts
        if p.openness >= min_openness - 1e-9
    }


def differs(a: SceneState, b: SceneState, min_openness: float) -> bool:
    """Whether two states look different: other parts open, or a part open in both moves by OPENNESS_STEP."""
    oa, ob = opened(a, min_openness), opened(b, min_openness)
    return set(oa) != set(ob) or any(abs(oa[k] - ob[k]) >= OPENNESS_STEP for k in oa)


def acceptable(config: SceneConfig, state: SceneState, previous: Sequence[SceneState]) -> bool:
    """A drawn state opens a part by `min_openness` and differs from every state before it."""
    return bool(opened(state, config.min_openness)) and all(
        differs(state, s, config.min_openness) for s in previous
    )
