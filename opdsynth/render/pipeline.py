"""The per-object worker: plan, load, articulate, render, annotate, composite, write. One call per step.

`render_object` renders one object into the staging folder the batch layer gives it and returns its shard; the
batch layer (batch/staging.py) moves the files into place and writes the shard, which marks the object done
under its content hash (hashing.py).
"""

from __future__ import annotations

import os
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path
from typing import ClassVar

import numpy as np

from opdsynth.assets.coverage import NO_PART, NOT_VISIBLE_ERROR
from opdsynth.assets.manifest import ObjectRecord
from opdsynth.assets.partnet import load_object
from opdsynth.dataset.runs import OBJECT, TaskOutput, TaskResult, shard_listed_files, shard_record
from opdsynth.dataset.writer import DatasetPaths, annotation_record, image_record
from opdsynth.render.annotate import annotate_part, build_motion
from opdsynth.render.backgrounds import Background, composite, depth_shift_m, load_backgrounds
from opdsynth.render.depth_noise import background_sensor_depth
from opdsynth.render.image_layers import ImageLayers, image_randomization, write_image
from opdsynth.render.joints import check_limits
from opdsynth.render.looks import current_environment, draw_looks, render_order, set_looks
from opdsynth.render.plan import RenderConfig, intrinsic_K, plan_object, planned_renders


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
    content_hash: str  # of its shard (render/hashing.object_hash)
    composites: int  # background composites per render at most: backgrounds_per_image, or fewer backgrounds

    kind: ClassVar[str] = OBJECT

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

    def planned_images(self) -> int:
        """Images an object renders at most: every planned render, plain and composited."""
        return planned_renders(self.record, self.config) * (1 + self.composites)


def _write_variants(
    paths: DatasetPaths, split: str, names: list[str], frame, bgs: list[Background], layers: ImageLayers
) -> None:
    """The plain image and its background composites, each through the one image writer (image_layers.py).
    Compositing reads the exact depth; sensor noise, if any, is computed once for the render's object and once per
    background (render/depth_noise.py) and put together for each variant."""
    on_object = frame.link_ids > 0
    noise = layers.sensor_depth(frame.depth_m, on_object, names[0])
    write_image(
        paths, split, names[0], frame.rgb, frame.depth_m, layers, None if noise is None else noise.plain_mm
    )
    far = float(frame.depth_m[on_object].max()) if bgs and on_object.any() else None  # once for all composites
    exact = layers.keeps_exact_depth  # else only the sensor depth is written
    for name, bg in zip(names[1:], bgs, strict=True):
        rgb, depth_m = composite(frame.rgb, frame.depth_m, on_object, bg, object_far_m=far, with_depth=exact)
        noisy_mm = None
        if noise is not None:
            depth = layers.randomize.depth
            own = None if bg.depth_m is None else background_sensor_depth(bg.depth_m, layers.K, depth, layers.seed, bg.name)  # fmt: skip
            noisy_mm = noise.composite_mm(depth_shift_m(frame.depth_m, on_object, bg, object_far_m=far), own)
        write_image(paths, split, name, rgb, depth_m, layers, noisy_mm)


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
        return TaskOutput(TaskResult(OBJECT, obj.model_id, obj.category, False, error=NO_PART))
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
                OBJECT,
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
        task.content_hash,
        task.seed,
        out.images,
        out.annotations,
        attrs,
        out.renders,
    )
    result = TaskResult(
        OBJECT,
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
    layers = ImageLayers(rz, task.seed, obj.model_id, intrinsic_K(cfg.size, cfg.fov_deg), cfg.png_compression)
    n_lights, model_id = len(plan.light.directions), obj.model_id
    looks = [draw_looks(rz, renderer, task.seed, model_id, item.stem(model_id), n_lights) for item in plan.items]
    out, kept = _Rendered([], []), [None] * len(plan.items)
    current_state, poses = None, {}
    for i in render_order(looks, current_environment(renderer, rz)):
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
            encoder.submit(tmp_paths, obj.split, names, frame, bgs, layers)
            kept[i] = (names, qpos, T_world_cam, anns)
        out.encode_s += time.perf_counter() - t0
    for item, k, look in zip(plan.items, kept, looks, strict=True):
        if k is not None:
            names, qpos, T_world_cam, anns = k
            _add_records(out, task, item, names, backgrounds, qpos, held, T_world_cam, anns, look, layers)
    t0 = time.perf_counter()
    encoder.finish()
    out.encode_s += time.perf_counter() - t0
    return out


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


def _add_records(
    out: _Rendered, task, item, names, backgrounds, qpos, held, T_world_cam, anns, looks, layers
) -> None:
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
            extra["randomization"] = image_randomization(layers, looks, name, names[0])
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
