"""Rendering a scene's states: the all-closed state from the plan's views, each drawn state from its own views,
redrawn while no image of it shows one of its openings (states.py, plan.draw_open_state); which images are kept
and what that took (scene_draws). Looks (`--randomize`) are set before each render and never decide which
images are kept: `content_sha256` compares depth and segmentation."""

from __future__ import annotations

import hashlib
from dataclasses import dataclass, replace

import numpy as np

from opdsynth.render.looks import draw_looks, set_looks
from opdsynth.scenes.annotate import annotate_view
from opdsynth.scenes.flavours import frame_name
from opdsynth.scenes.geometry import object_geometry
from opdsynth.scenes.plan import draw_open_state
from opdsynth.scenes.records import SceneConfig, ScenePlan, SceneState, SceneView
from opdsynth.scenes.sapien_scene import SceneFrame, SceneRenderer
from opdsynth.scenes.states import acceptable, opened


@dataclass(frozen=True)
class Shot:
    """One rendered (state, view), before it is written."""

    state: SceneState
    view: SceneView
    frame_id: str
    T_room_cam: np.ndarray
    frame: SceneFrame
    annotations: list  # annotate_view's (fields, PartAnnotation)
    looks: object = None  # render.looks.draw_looks's draw for this render (None: not randomised)


def rgb_sha256(rgb: np.ndarray) -> str:
    """The hash of an image's pixels (and shape), as written (`rgb_sha256` of its record)."""
    return hashlib.sha256(repr(rgb.shape).encode() + np.ascontiguousarray(rgb).tobytes()).hexdigest()


def content_sha256(frame: SceneFrame) -> str:
    """The hash of what a render shows whatever its looks: its depth and segmentation. Two renders with the same
    are the same picture under the same light (without randomisation, byte for byte): the second is not written,
    and which ones are written never depends on the looks, so labels are those of `--randomize none`."""
    h = hashlib.sha256(repr(frame.depth_m.shape).encode())
    h.update(np.ascontiguousarray(frame.depth_m).tobytes())
    h.update(np.ascontiguousarray(frame.link_ids).tobytes())
    return h.hexdigest()


def scene_randomize(config: SceneConfig):
    """What a scene randomises of `--randomize`: light, object materials, sensor depth and camera effects; no
    environment map (the room's walls hide it)."""
    return replace(config.render.randomize, environment=None)


def shows_opening(shot: Shot, min_openness: float) -> bool:
    """Whether an annotated part of the image is one its state opens by `min_openness`."""
    opens = opened(shot.state, min_openness)
    return any((f["instance_id"], ann.motion.part_id) in opens for f, ann in shot.annotations)


def shoot_state(renderer: SceneRenderer, plan: ScenePlan, config: SceneConfig, state: SceneState, joints, initial):
    """(poses, shots) of `state` from each of its views (the plan's for state 0); `initial` is the all-closed
    poses (state 0 gives them)."""
    renderer.set_state(state)
    poses = {key: renderer.joint_pose_room(*key) for key in joints}
    shots, rz = [], scene_randomize(config)
    views = plan.views_of(state)
    for view in views:
        T = np.array(view.T_world_cam)
        frame_id = frame_name(config.flavour, state.index, view.index, len(views))
        looks = draw_looks(rz, renderer, plan.seed, plan.scene_id, f"{plan.scene_id}-{frame_id}", len(plan.light.directions))  # fmt: skip
        set_looks(renderer, rz, looks)
        frame = renderer.render(T)
        anns = annotate_view(renderer, plan, config, frame, T, state, frame_id, poses, initial or poses)
        shots.append(Shot(state, view, frame_id, T, frame, anns, looks if rz.enabled else None))
    return poses, shots


def shoot_open_state(renderer, plan: ScenePlan, config: SceneConfig, k: int, joints, initial, kept, data_root):
    """(state, shots that show one of its openings, images dropped) of drawn state `k`: the plan's, or, while it is
    not acceptable after the states `kept` so far or none of its images shows an opening, the next draw
    (plan.draw_open_state); (None, [], dropped) when `state_tries` draws gave none."""
    state = next((s for s in plan.states if s.index == k), None)
    next_try = config.state_tries if state is None else state.attempt + 1  # planning left it out: none is left
    geometry, dropped = None, 0
    while True:
        if state is not None and not acceptable(config, state, kept):
            next_try, state = state.attempt + 1, None
        if state is None:
            if geometry is None:
                geometry = {o.model_id: object_geometry(o.record, data_root) for o in plan.objects}
            state = draw_open_state(
                config, plan.seed, plan.scene_id, k, next_try, plan.room, plan.supports, plan.objects,
                plan.distractors, geometry, kept,
            )  # fmt: skip
            if state is None:
                return None, [], dropped
        _, shots = shoot_state(renderer, plan, config, state, joints, initial)
        shown = [s for s in shots if shows_opening(s, config.min_openness)]
        dropped += len(shots) - len(shown)
        if shown:
            return state, shown, dropped
        next_try, state = state.attempt + 1, None


def scene_draws(config: SceneConfig, states: list[SceneState], dropped: int, duplicates: int) -> dict:
    """What it took to render the scene's drawn states: `state_redraws` (draws beyond the first of each drawn
    state, at planning and after renders that showed none of its openings), `states_left_out` (drawn states with
    no acceptable draw in `state_tries`), `images_dropped` (images of a drawn state that show none of its
    openings), `duplicate_images` (images whose pixels repeat one already written for the scene)."""
    kept = [s for s in states if s.index >= 1]
    left_out = config.states - len(kept)
    return {
        "states_drawn": config.states,
        "state_redraws": sum(s.attempt for s in kept) + left_out * (config.state_tries - 1),
        "states_left_out": left_out,
        "images_dropped": dropped,
        "duplicate_images": duplicates,
    }
