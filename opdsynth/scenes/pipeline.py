"""One scene end to end: plan, build, articulate, render, annotate, write its images, obj_info and shard.

The all-closed state is rendered from the plan's views, each drawn state (states.py) from its own views; an image
of a drawn state in which none of its openings is annotated is dropped, a drawn state none of whose images shows an
opening is redrawn (plan.draw_open_state, from its next try; `state_tries` in all, then it is left out), and an
image whose pixels are those of one already written for the scene is not written again. The stem is
`<scene_id>-<frame>` with the frame `<state>-<view>` (opd flavour) or `state * views + view` (opdmulti). Masks are visible-only (the camera's
segmentation: an occluded pixel belongs to the occluder); each part's `visible_fraction` divides them by the
part's pixels in a render of its object alone from the same camera. Motion is in the camera frame with the room
as the world, and in the object frame of the scaled object; the flavour (flavours.py) writes it for its loader.

`render_scenes` runs scenes as tasks (SceneTask) through an executor it is given (batch.executors' pool or Ray,
through their task hook; a pool started ahead warms up with SceneWarmUp) or in this process; a scene whose shard
has its config hash is skipped.
"""

from __future__ import annotations

import hashlib
import json
import time
from collections.abc import Callable, Iterable, Sequence
from dataclasses import asdict, dataclass, replace
from pathlib import Path

import numpy as np

from opdsynth.assets.coverage import NO_PART, coverage_json, coverage_rows, drop_reason
from opdsynth.assets.manifest import Failure, ObjectRecord
from opdsynth.dataset.obj_info import merge_obj_info, scene_obj_info_path, write_scene_obj_info
from opdsynth.dataset.writer import (
    SHARD_VERSION,
    DatasetPaths,
    MergeCounts,
    annotation_record,
    atomic_write_json,
    image_record,
    merge_shards,
    read_shard,
    write_depth_png,
    write_rgb_png,
)
from opdsynth.render.annotate import annotate_part, build_motion
from opdsynth.render.pipeline import NOT_IN_OUTPUT, ObjectResult, current_rss_mb, peak_rss_mb, shard_status
from opdsynth.scenes.camera import CameraSpec
from opdsynth.scenes.flavours import ObjectInfo, T_obj_cam, flavour_writer, frame_name, object_key
from opdsynth.scenes.geometry import ObjectGeometry, measure_objects, object_geometry
from opdsynth.scenes.plan import (
    FIRST_SCENE_ID,
    PlacedObject,
    SceneConfig,
    ScenePlan,
    SceneState,
    SceneView,
    draw_open_state,
    plan_scene,
)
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


def scaled_part(part, scale: float):
    """The part's record at the object's scale: prismatic limits and values scale (as SAPIEN loads them)."""
    if part.joint_type != "prismatic":
        return part
    return replace(
        part,
        lower=part.lower * scale,
        upper=part.upper * scale,
        closed_value=part.closed_value * scale,
        open_value=part.open_value * scale,
    )


def check_limits(renderer: SceneRenderer, obj: PlacedObject) -> None:
    limits = renderer.qlimits(obj.instance)
    for p in obj.record.parts:
        sp = scaled_part(p, obj.scale)
        lo, hi = limits.get(p.joint, (None, None))
        if lo is None or abs(lo - sp.lower) > 1e-4 or abs(hi - sp.upper) > 1e-4:
            raise ValueError(
                f"object {obj.model_id} at scale {obj.scale:.4f}, {p.joint}: SAPIEN loads limits ({lo}, {hi}), "
                f"the manifest scaled says ({sp.lower}, {sp.upper}): re-run relabel-parts on this data"
            )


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


def scene_record(plan: ScenePlan, scene_state: SceneState, draws: dict | None = None) -> dict:
    """The `opdsynth.scene` block of an image: the room, the supports, the distractors, every object's scale, pose
    and state, which draw of its state the image shows and the scene's `draws` (scene_draws)."""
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


def rgb_sha256(rgb: np.ndarray) -> str:
    """The hash of an image's pixels (and shape), to find an image that repeats another."""
    return hashlib.sha256(repr(rgb.shape).encode() + np.ascontiguousarray(rgb).tobytes()).hexdigest()


def shows_opening(shot: Shot, min_openness: float) -> bool:
    """Whether an annotated part of the image is one its state opens by `min_openness`."""
    opens = opened(shot.state, min_openness)
    return any((f["instance_id"], ann.motion.part_id) in opens for f, ann in shot.annotations)


def shoot_state(renderer: SceneRenderer, plan: ScenePlan, config: SceneConfig, state: SceneState, joints, initial):
    """(poses, shots) of `state` from each of its views (the plan's for state 0); `initial` is the all-closed
    poses (state 0 gives them)."""
    renderer.set_state(state)
    poses = {key: renderer.joint_pose_room(*key) for key in joints}
    shots = []
    views = plan.views_of(state)
    for view in views:
        T = np.array(view.T_world_cam)
        frame = renderer.render(T)
        frame_id = frame_name(config.flavour, state.index, view.index, len(views))
        anns = annotate_view(renderer, plan, config, frame, T, state, frame_id, poses, initial or poses)
        shots.append(Shot(state, view, frame_id, T, frame, anns))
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


def render_scene(
    renderer: SceneRenderer, plan: ScenePlan, config: SceneConfig, data_root, out_root, config_hash: str = ""
) -> SceneResult:
    """Render the all-closed state and each drawn state of `plan` (redrawn when no image of it shows one of its
    openings); write images, depth, the scene's obj_info entries and, last, its shard `shards/<scene_id>.json`
    (under `config_hash`: a rerun skips the scene)."""
    t0 = time.perf_counter()
    paths = DatasetPaths(Path(out_root))
    cfg, cam = config.render, config.camera_spec
    writer = flavour_writer(config.flavour)
    renderer.build(plan, data_root)
    for obj in plan.objects:
        check_limits(renderer, obj)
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
    written, seen_rgb, duplicates = [], set(), 0
    for shot in shots:
        digest = rgb_sha256(shot.frame.rgb)
        if digest in seen_rgb:
            duplicates += 1
            continue
        seen_rgb.add(digest)
        stem = f"{plan.scene_id}-{shot.frame_id}"
        write_rgb_png(paths.image(plan.split, stem), shot.frame.rgb, cfg.png_compression)
        write_depth_png(paths.depth(stem), shot.frame.depth_m, cfg.png_compression)
        written.append((shot, stem, digest))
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
            "scene": scene_record(plan, shot.state, draws),
        }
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
    shard = {
        "version": SHARD_VERSION,
        "model_id": plan.scene_id,
        "category": SCENE_LABEL,
        "split": plan.split,
        "config_hash": config_hash,
        "seed": plan.seed,
        "flavour": config.flavour,
        "images": images,
        "annotations": annotations,
        # OPD's evaluator takes one diameter per image: the smallest object's, so no object's origin is judged
        # more loosely than its own size allows (opdsynth's and OPDMulti's take each part's object's, obj_info)
        "urdf_attr": {"diameter": diagonal, "min_bound": lo.tolist(), "max_bound": hi.tolist()},
        "renders": len(shots),
        "notes": list(plan.notes),
        **draws,
    }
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


# ---- many scenes: hashes, tasks, resume ----------------------------------------------------------------------


def pool_hash(records: Sequence[ObjectRecord], geometry: dict[int, ObjectGeometry]) -> str:
    """Everything of the object pool a plan can depend on: the records (parts, closed states, split, path) and
    their measured boxes. Any change re-plans every scene, since the objects a scene draws depend on the pool."""
    h = hashlib.sha256()
    for r in sorted(records, key=lambda r: r.model_id):
        h.update(json.dumps(asdict(r), sort_keys=True, default=str).encode())
        h.update(json.dumps(asdict(geometry[r.model_id]), sort_keys=True).encode())
    return h.hexdigest()[:16]


def scene_hash(config: SceneConfig, seed: int, scene_id: int, pool: str) -> str:
    """The config hash of one scene's shard: the output-changing config, the seed, the scene id, the pool."""
    cfg = asdict(config)
    cfg["render"] = {k: v for k, v in cfg["render"].items() if k not in NOT_IN_OUTPUT}
    text = json.dumps(
        {"config": cfg, "seed": seed, "scene_id": scene_id, "pool": pool}, sort_keys=True, default=str
    )
    return hashlib.sha256(text.encode()).hexdigest()[:16]


@dataclass(frozen=True)
class SceneKey:
    """What an executor names a task by (`task.record.model_id`, `.category`): the scene id and "Scene"."""

    model_id: int
    category: str = SCENE_LABEL


@dataclass(frozen=True)
class SceneTask:
    """One scene to render, as a batch executor runs it: `render()` is the hook its workers call."""

    plan: ScenePlan
    config: SceneConfig
    data_root: str
    out_root: str
    config_hash: str

    @property
    def record(self) -> SceneKey:
        return SceneKey(self.plan.scene_id)

    def render(self) -> ObjectResult:
        """Render in this process with its scene renderer (made on first use, reused by later scenes)."""
        return run_scene_task(self, _process_renderer(self.config))


@dataclass(frozen=True)
class SceneWarmUp:
    """The `warm` of a batch.executors.WorkerPool started ahead of scene tasks: each worker makes the scene
    renderer that SceneTask.render will reuse and draws an empty frame from each of its cameras."""

    config: SceneConfig

    def warm_up(self) -> dict[str, float]:
        return _process_renderer(self.config).warm_up()


_PROCESS: dict = {}


def _process_renderer(config: SceneConfig) -> SceneRenderer:
    key = (config.render, config.camera_spec)
    if _PROCESS.get("key") != key:
        if "renderer" in _PROCESS:
            _PROCESS.pop("renderer").close()
        _PROCESS["renderer"] = SceneRenderer(config.render, config.camera_spec)
        _PROCESS["key"] = key
    return _PROCESS["renderer"]


def run_scene_task(task: SceneTask, renderer: SceneRenderer) -> ObjectResult:
    r = render_scene(renderer, task.plan, task.config, task.data_root, task.out_root, task.config_hash)
    return ObjectResult(
        r.scene_id,
        SCENE_LABEL,
        True,
        images=r.images,
        annotations=r.annotations,
        renders=r.images,
        seconds=r.seconds,
        peak_rss_mb=peak_rss_mb(),
        end_unix_s=time.time(),
    )


def remove_scene_files(out_root: Path | str, scene_id: int) -> None:
    """The images, depth, obj_info entries and shard of a scene rendered under another config."""
    paths = DatasetPaths(Path(out_root))
    try:
        shard = read_shard(paths.shard(scene_id))
    except (OSError, ValueError):
        shard = {"images": [], "split": None}
    for img in shard["images"]:
        paths.image(shard["split"], img["file_name"][:-4]).unlink(missing_ok=True)
        paths.depth(img["depth_file_name"][:-6]).unlink(missing_ok=True)
    scene_obj_info_path(out_root, scene_id).unlink(missing_ok=True)
    paths.shard(scene_id).unlink(missing_ok=True)


def _in_process(tasks: Sequence[SceneTask], config: SceneConfig) -> Iterable[ObjectResult]:
    """Every task in this process with one renderer; a scene that fails is reported and the others go on."""
    if not tasks:
        return
    renderer = SceneRenderer(config.render, config.camera_spec)
    try:
        for task in tasks:
            t0 = time.perf_counter()
            try:
                yield run_scene_task(task, renderer)
            except (ValueError, KeyError, OSError, RuntimeError) as e:
                yield ObjectResult(
                    task.plan.scene_id, SCENE_LABEL, False, error=f"{type(e).__name__}: {e}",
                    seconds=time.perf_counter() - t0,
                )  # fmt: skip
    finally:
        renderer.close()


Executor = Callable[[Sequence[SceneTask]], Iterable[ObjectResult]]


def render_scenes(
    config: SceneConfig,
    seed: int,
    records: Sequence[ObjectRecord],
    data_root: Path | str,
    out_root: Path | str,
    count: int,
    first_id: int = FIRST_SCENE_ID,
    progress: Callable[[ObjectResult], None] | None = None,
    execute: Executor | None = None,
    force: bool = False,
    shard: tuple[int, int] | None = None,
    failures: Sequence[Failure] = (),
) -> list[ObjectResult]:
    """`count` scenes (ids first_id, first_id + 1, ...) of objects drawn from `records`: planned here, rendered by
    `execute` (tasks in, results out in any order: batch.executors.run_pool / run_ray; default this process). A
    scene whose shard has its config hash is skipped (unless `force`), one under another hash re-rendered. Then
    the split files and obj_info.json are merged and report.json is written. `shard` (i, n) renders the scene
    ids i, i + n, ... of them only, merges nothing and writes report.shard<i>of<n>.json.

    An object that cannot be measured (a missing mesh, a malformed URDF) is left out of the pool: the scenes are
    drawn without it, and it is reported in report.json's `failures` and `coverage`, as are `failures` (the
    manifest's). A scene that fails to render is reported with its reason; the others go on."""
    t0 = time.perf_counter()
    out = Path(out_root).resolve()
    with_parts = sorted((r for r in records if r.parts), key=lambda r: r.model_id)
    geometry, broken = measure_objects(with_parts, data_root)
    usable = [r for r in with_parts if r.model_id not in broken]
    pool = pool_hash(usable, geometry)
    tasks, results = [], []
    scene_ids = range(first_id, first_id + count)
    for scene_id in scene_ids if shard is None else scene_ids[shard[0] :: shard[1]]:
        chash = scene_hash(config, seed, scene_id, pool)
        status = shard_status(out, scene_id, chash)
        if status == "complete" and not force:
            results.append(ObjectResult(scene_id, SCENE_LABEL, True, skipped=True))
            if progress is not None:
                progress(results[-1])
            continue
        if status != "missing":
            remove_scene_files(out, scene_id)
        plan = plan_scene(config, seed, scene_id, usable, geometry)
        tasks.append(SceneTask(plan, config, str(Path(data_root).resolve()), str(out), chash))
    stream = _in_process(tasks, config) if execute is None else execute(tasks)
    for result in stream:
        results.append(result)
        if progress is not None:
            progress(result)
    results.sort(key=lambda r: r.model_id)
    counts = merge_shards(out) if shard is None else MergeCounts({}, {})
    left_out = [(_model_id(f.object), f.category, f.error, f.reason) for f in failures]
    left_out += [(r.model_id, r.category, NO_PART, NO_PART) for r in records if not r.parts]
    left_out += [(r.model_id, r.category, broken[r.model_id], drop_reason(broken[r.model_id])) for r in with_parts if r.model_id in broken]  # fmt: skip
    kept = [(r.category, None) for r in usable]
    if shard is None:
        merge_obj_info(out)
    report = {
        "mode": "scenes",
        "config": asdict(config),
        "seed": seed,
        "pool_hash": pool,
        "scenes": {
            "selected": count,
            "rendered": sum(r.ok and not r.skipped for r in results),
            "skipped_complete": sum(r.skipped for r in results),
            "failed": sum(not r.ok for r in results),
        },
        "images_per_split": counts.images,
        "annotations_per_split": counts.annotations,
        "images": sum(counts.images.values()),
        "annotations": sum(counts.annotations.values()),
        "failures": [{"scene_id": r.model_id, "error": r.error} for r in results if not r.ok]
        + [{"model_id": i, "category": c, "error": e, "reason": why} for i, c, e, why in left_out],
        "coverage": coverage_json(coverage_rows([(c, why) for _, c, _, why in left_out] + kept)),
        "timings": {"seconds": time.perf_counter() - t0, "rss_mb": current_rss_mb()},
        "per_scene": [asdict(r) for r in results],
    }
    atomic_write_json(scene_report_path(out, shard), json.loads(json.dumps(report, default=str)))
    return results


def scene_report_path(out_root: Path | str, shard: tuple[int, int] | None = None) -> Path:
    """report.json, or report.shard<i>of<n>.json of a `shard` (i, n) run."""
    out = Path(out_root)
    return DatasetPaths(out).report if shard is None else out / f"report.shard{shard[0]}of{shard[1]}.json"


def _model_id(name: str) -> int:
    return int(name) if name.isdigit() else -1
