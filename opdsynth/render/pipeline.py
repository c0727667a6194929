"""The per-object worker: plan, load, articulate, render, annotate, composite, write. One call per step.

`render_object` renders one object into the staging folder the batch layer gives it and returns its shard; the
batch layer (batch/staging.py) moves the files into place and writes the shard, which marks the object done
under its content hash.
"""

from __future__ import annotations

import hashlib
import json
import os
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import asdict, dataclass, replace
from pathlib import Path
from typing import ClassVar

import numpy as np

from opdsynth import faults
from opdsynth.assets.coverage import NO_PART, NOT_VISIBLE_ERROR
from opdsynth.assets.manifest import ObjectRecord, PartRecord
from opdsynth.assets.partnet import load_object
from opdsynth.dataset.runs import TaskOutput, TaskResult, shard_listed_files, shard_record
from opdsynth.dataset.writer import (
    CAMERA_RGB_ROW_FILTER,
    DatasetPaths,
    annotation_record,
    image_record,
    write_depth_png,
    write_rgb_png,
    write_sensor_depth_png,
)
from opdsynth.render.annotate import annotate_part, build_motion
from opdsynth.render.backgrounds import Background, composite, depth_shift_m, load_backgrounds
from opdsynth.render.camera_effects import CameraLook, draw_camera_effects, with_camera
from opdsynth.render.depth_noise import DepthNoise, RenderSensorDepth, background_sensor_depth
from opdsynth.render.plan import RenderConfig, intrinsic_K, plan_object, planned_renders
from opdsynth.render.randomize import (
    depth_rng,
    draw_environment,
    draw_light,
    draw_materials,
    randomization_record,
)


@dataclass(frozen=True)
class ObjectRenderer:
    """What a process keeps to render objects: the SAPIEN renderer and the background pool."""

    sapien: object  # render.sapien_renderer.SapienRenderer
    backgrounds: list[Background]

    def warm_up(self) -> dict[str, float]:
        return self.sapien.warm_up()

    def close(self) -> None:
        self.sapien.close()


@dataclass(frozen=True)
class ObjectRendererSpec:
    """The key of a process's object renderer: a task whose spec equals the one in use reuses it."""

    config: RenderConfig
    backgrounds_dir: str | None

    def make(self) -> ObjectRenderer:
        from opdsynth.render.sapien_renderer import SapienRenderer

        sapien = SapienRenderer(self.config)
        return ObjectRenderer(sapien, load_backgrounds(self.backgrounds_dir, self.config.size))


@dataclass(frozen=True)
class ObjectTask:
    """One object to render: the batch task protocol (batch/tasks.py) for objects."""

    record: ObjectRecord
    object_dir: str  # absolute folder of the object
    config: RenderConfig
    seed: int
    out_root: str
    backgrounds_dir: str | None
    config_hash: str  # the content hash of its shard (object_hash)

    kind: ClassVar[str] = "object"

    @property
    def task_id(self) -> int:
        return self.record.model_id

    @property
    def category(self) -> str:
        return self.record.category

    @property
    def renderer_spec(self) -> ObjectRendererSpec:
        return ObjectRendererSpec(self.config, self.backgrounds_dir)

    def render(self, renderer: ObjectRenderer, stage: Path) -> TaskOutput:
        return render_object(renderer.sapien, self, renderer.backgrounds, stage)

    def owned_files(self, shard: dict) -> list[Path]:
        return shard_listed_files(self.out_root, shard)

    def planned_images(self, backgrounds: int) -> int:
        """Images an object renders at most: every planned render, plain and composited."""
        return planned_renders(self.record, self.config) * (
            1 + min(self.config.backgrounds_per_image, backgrounds)
        )


NOT_IN_OUTPUT = ("encode_threads", "max_mesh_mb")  # settings that cannot change a written byte


def config_hash(config: RenderConfig, seed: int, backgrounds: list[Background], extra: dict | None = None) -> str:
    h = hashlib.sha256()
    output_config = {k: v for k, v in asdict(config).items() if k not in NOT_IN_OUTPUT}
    # settings added after datasets were made, left out at their defaults so that those datasets stay complete
    if not config.randomize.enabled:
        del output_config["randomize"]
    if config.shader == "default":
        del output_config["shader"], output_config["spp"]
    h.update(json.dumps({"config": output_config, "seed": seed, "extra": extra or {}}, sort_keys=True).encode())
    for bg in backgrounds:
        h.update(bg.name.encode())
        h.update(hashlib.sha256(bg.rgb.tobytes()).digest())
    return h.hexdigest()[:16]


def object_hash(chash: str, record: ObjectRecord) -> str:
    """The run's config hash and everything the manifest says of one object (parts, closed states, held joints,
    split, box): relabelling an object differently (an override, a new closed state) makes its shard stale."""
    h = hashlib.sha256(chash.encode())
    h.update(json.dumps(asdict(record), sort_keys=True, default=str).encode())
    return h.hexdigest()[:16]


@dataclass(frozen=True)
class _SensorDepth:
    """Depth noise for the written depth of one object's images: one seeded draw per render."""

    noise: DepthNoise
    K: np.ndarray
    seed: int
    model_id: int


def _write_variants(
    paths: DatasetPaths,
    split: str,
    names: list[str],
    frame,
    bgs: list[Background],
    compression: int,
    sensor: _SensorDepth | None = None,
    camera: CameraLook | None = None,
) -> None:
    """The plain image and its background composites, with their depth maps. Compositing reads the exact depth;
    sensor noise, if any, is computed once for the render's object and once per background (render/depth_noise.py)
    and put together for each variant."""
    on_object = frame.link_ids > 0
    noise = None
    if sensor is not None:
        rng = depth_rng(sensor.seed, sensor.model_id, names[0])
        noise = RenderSensorDepth(frame.depth_m, on_object, sensor.K, sensor.noise, rng)
    row_filter = "none" if camera is None else CAMERA_RGB_ROW_FILTER
    write_rgb_png(paths.image(split, names[0]), with_camera(camera, frame.rgb, names[0]), compression, row_filter)
    faults.image_written()
    _write_depth(paths, names[0], frame.depth_m, compression, sensor, None if noise is None else noise.plain_mm)
    far = float(frame.depth_m[on_object].max()) if bgs and on_object.any() else None  # once for all composites
    exact = sensor is None or sensor.noise.keep_exact  # else only the sensor depth is written
    for name, bg in zip(names[1:], bgs, strict=True):
        rgb, depth_m = composite(frame.rgb, frame.depth_m, on_object, bg, object_far_m=far, with_depth=exact)
        write_rgb_png(paths.image(split, name), with_camera(camera, rgb, name), compression, row_filter)
        faults.image_written()
        noisy_mm = None
        if noise is not None:
            own = (
                None
                if bg.depth_m is None
                else background_sensor_depth(bg.depth_m, sensor.K, sensor.noise, sensor.seed, bg.name)
            )
            shift_m = depth_shift_m(frame.depth_m, on_object, bg, object_far_m=far)
            noisy_mm = noise.composite_mm(shift_m, own)
        _write_depth(paths, name, depth_m, compression, sensor, noisy_mm)


def _write_depth(paths: DatasetPaths, name: str, depth_m, compression: int, sensor, noisy_mm) -> None:
    if sensor is None:
        write_depth_png(paths.depth(name), depth_m, compression)
        return
    if sensor.noise.keep_exact:
        write_depth_png(paths.depth_exact(name), depth_m, compression)
    write_sensor_depth_png(paths.depth(name), noisy_mm, compression)


class MeshTooLarge(ValueError):
    """An object whose meshes exceed RenderConfig.max_mesh_mb: skipped before SAPIEN loads it."""


@dataclass
class _Rendered:
    """What the render loop of one object produced."""

    images: list[dict]
    annotations: list[dict]
    renders: int = 0
    render_s: float = 0.0
    encode_s: float = 0.0


def render_object(renderer, task: ObjectTask, backgrounds: list[Background], stage: Path) -> TaskOutput:
    """Plan, check, render every state and view, write the images into `stage`; the result and the shard."""
    obj, cfg = task.record, task.config
    if not obj.parts:
        return TaskOutput(TaskResult("object", obj.model_id, obj.category, False, error=NO_PART))
    plan = plan_object(cfg, task.seed, obj, len(backgrounds))
    urdf = _checked_urdf(task)
    encoder = _Encoder(cfg.encode_threads)
    renderer.load(urdf, plan.light)
    try:
        check_limits(renderer.qlimits(), obj)
        out = _render_plan(renderer, task, plan, backgrounds, encoder, DatasetPaths(stage))
    finally:
        renderer.unload()
        encoder.close()
    if not out.images:
        return TaskOutput(
            TaskResult(
                "object",
                obj.model_id,
                obj.category,
                False,
                renders=out.renders,
                reason="not visible",
                error=f"{NOT_VISIBLE_ERROR} in any of its {out.renders} renders (fewer than "
                f"{max(cfg.min_part_pixels, 1)} pixels, --min-part-pixels)",
            )
        )
    attrs = (obj.diagonal, obj.bbox_min_obj, obj.bbox_max_obj)
    shard = shard_record(
        obj.model_id,
        obj.category,
        obj.split,
        task.config_hash,
        task.seed,
        out.images,
        out.annotations,
        attrs,
        out.renders,
    )
    result = TaskResult(
        "object",
        obj.model_id,
        obj.category,
        True,
        len(out.images),
        len(out.annotations),
        out.renders,
        render_s=out.render_s,
        encode_s=out.encode_s,
    )
    return TaskOutput(result, shard)


def _checked_urdf(task: ObjectTask) -> Path:
    """Re-check the folder (never hand SAPIEN a path that escapes it) and the mesh size limit."""
    obj, cfg = task.record, task.config
    asset = load_object(task.object_dir)
    mesh_mb = sum(p.stat().st_size for p in {v.mesh_path for link in asset.links for v in link.visuals}) / 2**20
    if mesh_mb > cfg.max_mesh_mb:
        raise MeshTooLarge(
            f"object {obj.model_id}: its meshes total {mesh_mb:.2f} MB, over the limit of "
            f"{cfg.max_mesh_mb:.2f} MB (RenderConfig.max_mesh_mb / --max-mesh-mb)"
        )
    return Path(task.object_dir) / "mobility.urdf"


def scaled_part(part: PartRecord, scale: float) -> PartRecord:
    """The part's record at an object's scale: prismatic limits and values scale (as SAPIEN loads them)."""
    if part.joint_type != "prismatic" or scale == 1.0:
        return part
    return replace(
        part,
        lower=part.lower * scale,
        upper=part.upper * scale,
        closed_value=part.closed_value * scale,
        open_value=part.open_value * scale,
    )


def check_limits(loaded: dict, obj: ObjectRecord, scale: float = 1.0) -> None:
    """The joint limits SAPIEN loaded (`loaded`: joint -> (lower, upper)) are the manifest's, at `scale`; a
    manifest made from other data raises, naming the object, the joint and both ranges."""
    where = f"object {obj.model_id}" + ("" if scale == 1.0 else f" at scale {scale:.4f}")
    for p in obj.parts:
        sp = scaled_part(p, scale)
        lo, hi = loaded.get(p.joint, (None, None))
        if lo is None or abs(lo - sp.lower) > 1e-4 or abs(hi - sp.upper) > 1e-4:
            raise ValueError(
                f"{where}, {p.joint}: SAPIEN loads limits ({lo}, {hi}), the manifest says "
                f"({sp.lower}, {sp.upper}): re-run relabel-parts on this data"
            )


class _Encoder:
    """PNG encoding releases the GIL: overlap it with rendering on a few threads (0 = inline)."""

    def __init__(self, threads: int):
        self.pool = ThreadPoolExecutor(max_workers=threads) if threads > 0 else None
        self.pending: list = []

    def submit(self, *job) -> None:
        if self.pool is None:
            _write_variants(*job)
            return
        self.pending.append(self.pool.submit(_write_variants, *job))
        if len(self.pending) > 8:  # bounded: frames waiting to be encoded hold memory
            self.pending.pop(0).result()

    def finish(self) -> None:
        while self.pending:
            self.pending.pop(0).result()

    def close(self) -> None:
        if self.pool is not None:
            self.pool.shutdown(wait=True)


def _render_plan(renderer, task: ObjectTask, plan, backgrounds, encoder: _Encoder, tmp_paths) -> _Rendered:
    """Every item of the plan: articulate, render, annotate, queue the images; the held joints never move.
    Renders run grouped by environment map (`render_order`), records are kept in plan order: the same bytes in
    any order, since every look is set in full before each render."""
    obj, cfg = task.record, task.config
    held = dict(plan.held_qpos)
    renderer.set_qpos({**held, **obj.closed_qpos()})
    initial = {p.part_id: renderer.joint_pose(p.joint) for p in obj.parts}
    link_index = {name: i + 1 for i, name in enumerate(renderer.link_names)}
    part_link_ids = {p.part_id: np.array([link_index[n] for n in p.links]) for p in obj.parts}
    rz = cfg.randomize
    sensor = (
        None
        if rz.depth is None
        else _SensorDepth(rz.depth, intrinsic_K(cfg.size, cfg.fov_deg), task.seed, obj.model_id)
    )
    camera = None if rz.camera is None else CameraLook(rz.camera, task.seed, obj.model_id)
    n_lights, model_id = len(plan.light.directions), obj.model_id
    looks = [draw_looks(rz, renderer, task.seed, model_id, item.stem(model_id), n_lights) for item in plan.items]
    out, kept = _Rendered([], []), [None] * len(plan.items)
    current_state, poses = None, {}
    for i in render_order(looks, _current_environment(renderer, rz)):
        item = plan.items[i]
        qpos = dict(item.state.qpos)
        if item.state != current_state:
            renderer.set_qpos({**held, **qpos})
            poses = {p.part_id: renderer.joint_pose(p.joint) for p in obj.parts}
            current_state = item.state
        T_world_cam = np.array(item.view.T_world_cam)
        t0 = time.perf_counter()
        set_looks(renderer, rz, looks[i])
        frame = renderer.render(T_world_cam)
        out.render_s += time.perf_counter() - t0
        out.renders += 1
        t0 = time.perf_counter()
        anns = _annotate_frame(obj, cfg, frame, part_link_ids, poses, initial, qpos, T_world_cam)
        if anns:  # no openable part visible: the view is dropped
            names = _image_names(item, obj.model_id)
            bgs = [backgrounds[b] for b in item.backgrounds]
            encoder.submit(tmp_paths, obj.split, names, frame, bgs, cfg.png_compression, sensor, camera)
            kept[i] = (names, qpos, T_world_cam, anns)
        out.encode_s += time.perf_counter() - t0
    for item, k, look in zip(plan.items, kept, looks, strict=True):
        if k is not None:
            names, qpos, T_world_cam, anns = k
            _add_records(out, task, item, names, backgrounds, qpos, held, T_world_cam, anns, look)
    t0 = time.perf_counter()
    encoder.finish()
    out.encode_s += time.perf_counter() - t0
    return out


@dataclass(frozen=True)
class _Looks:
    """One render's drawn looks (render/randomize.py); None for what is not randomised."""

    light: object = None
    materials: tuple | None = None
    environment: str | None = None  # the map's name; None: no map


def render_order(looks: list[_Looks], first: str | None = None) -> list[int]:
    """The plan's items grouped by environment map, the map `first` (the one set now) first, in plan order
    within a map (so also by articulation state): on lavapipe a change of map costs about a third of a render
    (docs/realism.md, Cost), so an object pays at most one per map it draws."""
    return sorted(range(len(looks)), key=lambda i: (looks[i].environment != first, looks[i].environment or "", i))


def _current_environment(renderer, rz) -> str | None:
    """The name of the environment map the renderer has set now (None: none, or randomisation without maps)."""
    if rz.environment is None:
        return None
    maps = renderer.environment_maps(rz.environment.folder)
    return next((n for n, m in maps.items() if str(m.ktx) == renderer.environment_ktx), None)


def draw_looks(rz, renderer, seed: int, task_id: int, stem: str, lights: int) -> _Looks:
    """One render's light, materials and environment map, drawn (pure: from the seed, the task's id (a model or
    a scene) and the render's stem) for `renderer`'s links and maps; objects and scenes alike."""
    if not rz.enabled:
        return _Looks()
    env = light = materials = None
    if rz.environment is not None:
        maps = renderer.environment_maps(rz.environment.folder)
        env = draw_environment(rz.environment, seed, task_id, stem, sorted(maps))
    if rz.light is not None:
        light = draw_light(rz.light, seed, task_id, stem, lights)
    if rz.materials is not None:
        materials = draw_materials(rz.materials, seed, task_id, stem, renderer.link_names)
    return _Looks(light, materials, env)


def set_looks(renderer, rz, looks: _Looks) -> None:
    """Set a render's drawn looks in full. Nothing is set without randomisation: today's pictures, byte for
    byte."""
    if rz.environment is not None:
        maps = renderer.environment_maps(rz.environment.folder)
        renderer.set_environment_map(None if looks.environment is None else maps[looks.environment])
    else:
        renderer.set_environment_map(None)  # free when none is set
    if looks.light is not None:
        renderer.set_light_draw(looks.light)
    if looks.materials is not None:
        renderer.set_material_draws(looks.materials)


def _annotate_frame(obj, cfg, frame, part_link_ids, poses, initial, qpos, T_world_cam) -> list:
    anns = []
    for p in obj.parts:
        mask = np.isin(frame.link_ids, part_link_ids[p.part_id])
        if int(mask.sum()) < max(cfg.min_part_pixels, 1):
            continue
        pose, first = poses[p.part_id], initial[p.part_id]
        motion = build_motion(
            p,
            p.label,
            pose.axis_obj,
            pose.origin_obj,
            first.axis_obj,
            first.origin_obj,
            qpos[p.joint],
            T_world_cam,
            obj.bbox_min_obj,
            obj.bbox_max_obj,
        )
        ann = annotate_part(mask, motion, cfg.rle, cfg.polygon_tolerance)
        if ann is not None:
            anns.append(ann)
    return anns


def _image_names(item, model_id: int) -> list[str]:
    stem = item.stem(model_id)
    return [stem] + [f"{stem}+bg{k}" for k in range(len(item.backgrounds))]


def _add_records(out: _Rendered, task, item, names, backgrounds, qpos, held, T_world_cam, anns, looks) -> None:
    obj, cfg = task.record, task.config
    rz = cfg.randomize
    K = intrinsic_K(cfg.size, cfg.fov_deg)
    for name, b in zip(names, (None, *item.backgrounds), strict=True):
        image_id = len(out.images) + 1
        extra = {
            "model_id": obj.model_id,
            "part_id": None if item.state.part_id is None else str(item.state.part_id),
            "state_index": item.state.state_index,
            "view_index": item.view.index,
            "background": b,
            "background_file": None if b is None else backgrounds[b].name,
            "qpos": qpos,
            "held_qpos": held,
        }
        if rz.enabled:
            exact = f"{name}_d.png" if rz.depth is not None and rz.depth.keep_exact else None
            camera = None if rz.camera is None else draw_camera_effects(rz.camera, task.seed, obj.model_id, name)
            extra["randomization"] = randomization_record(
                rz, looks.light, looks.materials, exact, names[0], looks.environment, camera
            )
        out.images.append(
            image_record(
                image_id,
                name,
                cfg.size,
                cfg.fov_deg,
                K,
                T_world_cam,
                obj.category,
                obj.diagonal,
                task.seed,
                item.view,
                extra,
            )
        )
        for ann in anns:
            out.annotations.append(annotation_record(len(out.annotations) + 1, image_id, ann, cfg.size))


def current_rss_mb() -> float:
    with open("/proc/self/statm") as f:
        return int(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE") / 2**20
