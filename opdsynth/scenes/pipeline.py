"""One scene end to end: plan, build, articulate, render, annotate, write its images, obj_info and shard.

The all-closed state is rendered from the plan's views, each drawn state (states.py) from its own views; an image
of a drawn state in which none of its openings is annotated is dropped, a drawn state none of whose images shows an
opening is redrawn (plan.draw_open_state, from its next try; `state_tries` in all, then it is left out), and an
image whose pixels are those of one already written for the scene is not written again. The stem is
`<scene_id>-<frame>` with the frame `<state>-<view>` (opd flavour) or `state * views + view` (opdmulti). Masks are visible-only (the camera's
segmentation: an occluded pixel belongs to the occluder); each part's `visible_fraction` divides them by the
part's pixels in a render of its object alone from the same camera. Motion is in the camera frame with the room
as the world, and in the object frame of the scaled object; the flavour (flavours.py) writes it for its loader.

Many scenes run as tasks (scenes/task.py) through the one batch runner (batch/), like objects.
"""

from __future__ import annotations

import hashlib
import time
from dataclasses import asdict, dataclass, replace
from pathlib import Path

import numpy as np

from opdsynth.dataset.obj_info import write_scene_obj_info
from opdsynth.dataset.runs import shard_record
from opdsynth.dataset.writer import (
    DatasetPaths,
    annotation_record,
    atomic_write_json,
    image_record,
    write_depth_png,
    write_rgb_png,
    write_sensor_depth_png,
)
from opdsynth.render.annotate import annotate_part, build_motion
from opdsynth.render.camera_effects import CameraLook, draw_camera_effects, with_camera
from opdsynth.render.depth_noise import RenderSensorDepth
from opdsynth.render.pipeline import check_limits, draw_looks, scaled_part, set_looks
from opdsynth.render.randomize import depth_rng, randomization_record
from opdsynth.scenes.camera import CameraSpec
from opdsynth.scenes.flavours import ObjectInfo, T_obj_cam, flavour_writer, frame_name, object_key
from opdsynth.scenes.geometry import object_geometry
from opdsynth.scenes.plan import (
    PlacedObject,
    SceneConfig,
    ScenePlan,
    SceneState,
    SceneView,
    draw_open_state,
)
from opdsynth.scenes.room_look import room_look_record
from opdsynth.scenes.sapien_scene import SceneFrame, SceneRenderer
from opdsynth.scenes.states import acceptable, opened

SCENE_LABEL = "Scene"  # the image `label` of a scene image (OPD's single-object images carry the category)


@dataclass(frozen=True)
class SceneResult:
    scene_id: int
    split: str
    objects: int
    images: int
    annotations: int
    seconds: float
    notes: tuple[str, ...] = ()
    states: tuple[SceneState, ...] = ()  # the states rendered (after redraws), each with what it was seen from
    draws: dict | None = None  # the counts of scene_draws: states redrawn, left out, images dropped


def intrinsic_K_of(camera: CameraSpec) -> np.ndarray:
    f = camera.focal_px
    return np.array([[f, 0.0, camera.width / 2.0], [0.0, f, camera.height / 2.0], [0.0, 0.0, 1.0]])


def _obj_frame(obj: PlacedObject, pose) -> tuple[np.ndarray, np.ndarray]:
    T_obj_room = np.linalg.inv(np.array(obj.T_room_obj))
    return T_obj_room[:3, :3] @ pose.axis_obj, T_obj_room[:3, :3] @ pose.origin_obj + T_obj_room[:3, 3]


def annotate_view(
    renderer: SceneRenderer,
    plan: ScenePlan,
    config: SceneConfig,
    frame: SceneFrame,
    T_room_cam: np.ndarray,
    scene_state: SceneState,
    frame_id: str,
    poses: dict,
    initial: dict,
) -> list[tuple[dict, object]]:
    """(extra fields, PartAnnotation) of every part with at least `config.min_part_pixels` visible pixels."""
    state = {o.instance: dict(o.qpos) for o in scene_state.objects}
    link_index = {key: i + 1 for i, key in enumerate(renderer.links)}
    masks = {
        (obj.instance, part.part_id): np.isin(frame.link_ids, [link_index[(obj.instance, n)] for n in part.links])
        for obj in plan.objects
        for part in obj.record.parts
    }
    seen = [o.instance for o in plan.objects if any(masks[(o.instance, p.part_id)].sum() >= config.min_part_pixels for p in o.record.parts)]  # fmt: skip
    solo = renderer.render_solo(seen, T_room_cam, frame) if seen else {}
    out = []
    for obj in plan.objects:
        T_obj_cam_gl = np.linalg.inv(np.array(obj.T_room_obj)) @ T_room_cam
        lo = np.array(obj.record.bbox_min_obj) * obj.scale
        hi = np.array(obj.record.bbox_max_obj) * obj.scale
        for part in obj.record.parts:
            ids = [link_index[(obj.instance, name)] for name in part.links]
            mask = masks[(obj.instance, part.part_id)]
            n = int(mask.sum())
            if n < config.min_part_pixels:
                continue
            amodal = int(np.isin(solo[obj.instance], ids).sum())  # the part's pixels with its object alone
            axis, origin = _obj_frame(obj, poses[(obj.instance, part.joint)])
            axis0, origin0 = _obj_frame(obj, initial[(obj.instance, part.joint)])
            sp = scaled_part(part, obj.scale)
            value = state[obj.instance][part.joint]
            motion = build_motion(sp, part.label, axis, origin, axis0, origin0, value, T_obj_cam_gl, lo, hi)
            ann = annotate_part(mask, motion, config.render.rle, config.render.polygon_tolerance)
            if ann is None:
                continue
            key = object_key(plan.scene_id, frame_id, obj.instance)
            extra = {
                "object_key": key,
                "instance_id": obj.instance,
                "model_id": obj.model_id,
                "visible_fraction": float(n / max(amodal, n)),
                "amodal_pixel_count": amodal,
            }
            out.append((extra, ann))
    return out


def scene_record(plan: ScenePlan, scene_state: SceneState, draws: dict | None = None, room_look=None) -> dict:
    """The `opdsynth.scene` block of an image: the room (and its look: room_look.room_look_record), the supports,
    the distractors, every object's scale, pose and state, which draw of its state the image shows and the
    scene's `draws` (scene_draws)."""
    state = {o.instance: o for o in scene_state.objects}
    room = plan.room
    return {
        "scene_id": plan.scene_id,
        "split": plan.split,
        "room": {
            "layout": room.layout,
            "size_m": list(room.size_m),
            "walls": [
                {"name": w.name, "normal": list(w.normal_room), "box": [list(b) for b in w.box_room]}
                for w in room.walls
            ],
        },
        "supports": [{"name": s.name, "box": [list(b) for b in s.box_room]} for s in plan.supports],
        "distractors": [
            {
                "index": d.index,
                "kind": d.kind,
                "source": d.source,
                "model_id": None if d.record is None else d.record.model_id,
                "scale": d.scale,
                "pose_room": [float(v) for v in np.array(d.T_room_obj).T.reshape(-1)],
                "place": d.place,
                "wall": d.wall,
                "box_room": [list(b) for b in d.box_room],
                "pieces": [asdict(p) for p in d.pieces],
            }
            for d in plan.distractors
        ],
        "state_attempt": scene_state.attempt,
        "draws": draws or {},
        "room_look": None if room_look is None else room_look_record(room_look),
        "objects": [
            {
                "instance": o.instance,
                "model_id": o.model_id,
                "category": o.record.category,
                "scale": o.scale,
                "pose_room": [float(v) for v in np.array(o.T_room_obj).T.reshape(-1)],
                "wall": o.wall,
                "support": o.support,
                "box_room": [list(b) for b in o.box_room],
                "diagonal": o.diagonal_m,
                "state_kind": state[o.instance].kind,
                "parts": [asdict(p) for p in state[o.instance].parts],
                "qpos": dict(state[o.instance].qpos),
            }
            for o in plan.objects
        ],
    }


def scene_image_record(
    image_id: int, stem: str, plan: ScenePlan, config: SceneConfig, K, T_room_cam, view, diagonal: float, extra
) -> dict:
    """The canonical (opd flavour) image record of a scene image, at the scene camera's size."""
    cam = config.camera_spec
    record = image_record(
        image_id, stem, cam.width, cam.fov_deg, K, T_room_cam, SCENE_LABEL, diagonal, plan.seed, view, extra
    )
    record["height"] = cam.height
    record["camera"]["intrinsic"]["aspect"] = cam.width / cam.height
    return record


def object_infos(plan: ScenePlan, frame_id: str, T_room_cam, instances, flavour: str) -> list[ObjectInfo]:
    """The obj_info entries of one image: every object with an annotated part in it."""
    out = []
    for obj in plan.objects:
        if obj.instance not in instances:
            continue
        out.append(
            ObjectInfo(
                object_key(plan.scene_id, frame_id, obj.instance),
                T_obj_cam(np.array(obj.T_room_obj), T_room_cam, flavour),
                obj.diagonal_m,
                np.array(obj.record.bbox_min_obj) * obj.scale,
                np.array(obj.record.bbox_max_obj) * obj.scale,
                plan.scene_id,
                obj.instance,
                obj.model_id,
                flavour,
            )
        )
    return out


@dataclass(frozen=True)
class Shot:
    """One rendered (state, view), before it is written."""

    state: SceneState
    view: SceneView
    frame_id: str
    T_room_cam: np.ndarray
    frame: SceneFrame
    annotations: list  # annotate_view's (fields, PartAnnotation)
    looks: object = None  # render.pipeline.draw_looks's draw for this render (None: not randomised)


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


def write_scene_image(paths: DatasetPaths, plan: ScenePlan, config: SceneConfig, shot: Shot, stem: str, K) -> str:
    """Write one image and its depth: with `--randomize`, through the camera effects and the sensor depth (the
    exact depth beside it with --keep-exact-depth); the sha256 of the written pixels."""
    rz, level = scene_randomize(config), config.render.png_compression
    rgb = shot.frame.rgb
    if rz.camera is not None:
        rgb = with_camera(CameraLook(rz.camera, plan.seed, plan.scene_id), rgb, stem)
    write_rgb_png(paths.image(plan.split, stem), rgb, level)
    if rz.depth is None or rz.depth.keep_exact:
        write_depth_png((paths.depth if rz.depth is None else paths.depth_exact)(stem), shot.frame.depth_m, level)
    if rz.depth is not None:
        rng = depth_rng(plan.seed, plan.scene_id, stem)
        noisy = RenderSensorDepth(shot.frame.depth_m, shot.frame.depth_m > 0, K, rz.depth, rng)
        write_sensor_depth_png(paths.depth(stem), noisy.plain_mm, level)
    return rgb_sha256(rgb)


def scene_randomization_record(plan: ScenePlan, config: SceneConfig, shot: Shot, stem: str) -> dict:
    """What was drawn for one scene image (`opdsynth.randomization`), as for objects."""
    rz, looks = scene_randomize(config), shot.looks
    exact = f"{stem}_d.png" if rz.depth is not None and rz.depth.keep_exact else None
    camera = None if rz.camera is None else draw_camera_effects(rz.camera, plan.seed, plan.scene_id, stem)
    return randomization_record(rz, looks.light, looks.materials, exact, stem, None, camera)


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


def render_scene(
    renderer: SceneRenderer, plan: ScenePlan, config: SceneConfig, data_root, out_root, config_hash: str = ""
) -> SceneResult:
    """Render the all-closed state and each drawn state of `plan` (redrawn when no image of it shows one of its
    openings); write images, depth, the scene's obj_info entries and, last, its shard `shards/<scene_id>.json`
    (under `config_hash`: a rerun skips the scene)."""
    t0 = time.perf_counter()
    paths = DatasetPaths(Path(out_root))
    cam = config.camera_spec
    writer = flavour_writer(config.flavour)
    renderer.build(plan, data_root)
    for obj in plan.objects:
        check_limits(renderer.qlimits(obj.instance), obj.record, obj.scale)
    joints = [(o.instance, p.joint) for o in plan.objects for p in o.record.parts]
    K = intrinsic_K_of(cam)
    diagonal = min((o.diagonal_m for o in plan.objects), default=1.0)
    initial, shots = shoot_state(renderer, plan, config, plan.states[0], joints, None)
    states, dropped = [plan.states[0]], 0
    for k in range(1, config.states + 1):
        state, shown, lost = shoot_open_state(renderer, plan, config, k, joints, initial, states, data_root)
        dropped += lost
        if state is not None:
            states.append(state)
            shots += shown
    written, seen, duplicates = [], set(), 0
    for shot in shots:
        content = content_sha256(shot.frame)
        if content in seen:
            duplicates += 1
            continue
        seen.add(content)
        stem = f"{plan.scene_id}-{shot.frame_id}"
        written.append((shot, stem, write_scene_image(paths, plan, config, shot, stem, K)))
    draws = scene_draws(config, states, dropped, duplicates)
    images, annotations, infos = [], [], {}
    for shot, stem, digest in written:
        view, T, anns = shot.view, shot.T_room_cam, shot.annotations
        extra = {
            "scene_id": plan.scene_id,
            "state_index": shot.state.index,
            "view_index": view.index,
            "view_intent": view.intent,
            "view_targets": list(view.targets),
            "background": None,
            "flavour": config.flavour,
            "rgb_sha256": digest,
            "scene": scene_record(plan, shot.state, draws, renderer.room_look),
        }
        if shot.looks is not None:
            extra["randomization"] = scene_randomization_record(plan, config, shot, stem)
        image_id = len(images) + 1
        record = scene_image_record(image_id, stem, plan, config, K, T, view, diagonal, extra)
        images.append(writer.image(record, T, K))
        for fields, ann in anns:
            record = annotation_record(len(annotations) + 1, image_id, ann, cam.width)
            record["height"] = cam.height
            record.update(fields)
            record["motion"]["object_key"] = fields["object_key"]
            annotations.append(writer.annotation(record))
        seen = {fields["instance_id"] for fields, _ in anns}
        for info in object_infos(plan, shot.frame_id, T, seen, config.flavour):
            infos[info.key] = info.record()
    lo = np.min([o.box_room[0] for o in plan.objects], 0) if plan.objects else np.zeros(3)
    hi = np.max([o.box_room[1] for o in plan.objects], 0) if plan.objects else np.zeros(3)
    # OPD's evaluator takes one diameter per image: the smallest object's, so no object's origin is judged more
    # loosely than its own size allows (opdsynth's and OPDMulti's take each part's object's, obj_info)
    attrs = (diagonal, lo.tolist(), hi.tolist())
    shard = shard_record(
        plan.scene_id, SCENE_LABEL, plan.split, config_hash, plan.seed, images, annotations, attrs, len(shots),
        flavour=config.flavour, notes=list(plan.notes), **draws,
    )  # fmt: skip
    write_scene_obj_info(out_root, plan.scene_id, infos)  # before the shard, which marks the scene complete
    atomic_write_json(paths.shard(plan.scene_id), shard)
    return SceneResult(
        plan.scene_id,
        plan.split,
        len(plan.objects),
        len(images),
        len(annotations),
        time.perf_counter() - t0,
        plan.notes,
        tuple(states),
        draws,
    )
