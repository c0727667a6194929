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

import time
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from opdsynth.dataset.obj_info import write_scene_obj_info
from opdsynth.dataset.records import col_major, intrinsic_K
from opdsynth.dataset.runs import shard_record
from opdsynth.dataset.writer import DatasetPaths, annotation_record, image_record
from opdsynth.render.image_layers import ImageLayers, image_randomization, write_image
from opdsynth.render.joints import check_limits
from opdsynth.scenes.flavours import ObjectInfo, T_obj_cam, flavour_writer, object_key
from opdsynth.scenes.records import SceneConfig, ScenePlan, SceneState
from opdsynth.scenes.room_look import room_look_record
from opdsynth.scenes.sapien_scene import SceneRenderer
from opdsynth.scenes.shots import (
    Shot,
    content_sha256,
    rgb_sha256,
    scene_draws,
    scene_randomize,
    shoot_open_state,
    shoot_state,
)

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
    shard: dict | None = None  # its shard, for the batch layer to write once the files are in place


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
                "pose_room": col_major(d.T_room_obj),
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
                "pose_room": col_major(o.T_room_obj),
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


def write_scene_image(paths: DatasetPaths, plan: ScenePlan, shot: Shot, stem: str, layers: ImageLayers) -> str:
    """Write one image and its depth through the one image writer (render/image_layers.py); the sha256 of the
    written pixels."""
    depth_m = shot.frame.depth_m
    noise = layers.sensor_depth(depth_m, depth_m > 0, stem)
    rgb = write_image(
        paths, plan.split, stem, shot.frame.rgb, depth_m, layers, None if noise is None else noise.plain_mm
    )
    return rgb_sha256(rgb)


def render_scene(
    renderer: SceneRenderer, plan: ScenePlan, config: SceneConfig, data_root, stage, content_hash: str = ""
) -> SceneResult:
    """Render the all-closed state and each drawn state of `plan` (redrawn when no image of it shows one of its
    openings); write images, depth and the scene's obj_info entries into `stage` (a dataset-shaped folder) and
    return its shard (under `content_hash`: a rerun skips the scene), which the batch layer writes once the files
    are in place (batch/staging.py)."""
    t0 = time.perf_counter()
    paths = DatasetPaths(Path(stage))
    cam = config.camera_spec
    writer = flavour_writer(config.flavour)
    renderer.build(plan, data_root)
    for obj in plan.objects:
        check_limits(renderer.qlimits(obj.instance), obj.record, obj.scale)
    joints = [(o.instance, p.joint) for o in plan.objects for p in o.record.parts]
    K = intrinsic_K(cam.height, cam.width, cam.fov_deg)
    layers = ImageLayers(scene_randomize(config), plan.seed, plan.scene_id, K, config.render.png_compression)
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
        written.append((shot, stem, write_scene_image(paths, plan, shot, stem, layers)))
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
            extra["randomization"] = image_randomization(layers, shot.looks, stem, stem)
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
        plan.scene_id, SCENE_LABEL, plan.split, content_hash, plan.seed, images, annotations, attrs, len(shots),
        flavour=config.flavour, notes=list(plan.notes), **draws,
    )  # fmt: skip
    write_scene_obj_info(stage, plan.scene_id, infos)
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
        shard,
    )
