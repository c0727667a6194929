"""What a run renders, as tasks: the objects of a manifest, or scenes drawn from them. Each kind reads its own
config (RenderConfig for objects, SceneConfig for scenes); everything after this (resume, executors, merge,
report) is the same for both (runner.py).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

from opdsynth.assets.coverage import NO_PART, coverage_rows, drop_reason, result_outcomes
from opdsynth.assets.manifest import Manifest
from opdsynth.batch.tasks import Task
from opdsynth.dataset.runs import TaskResult
from opdsynth.render.backgrounds import load_backgrounds
from opdsynth.render.pipeline import ObjectRendererSpec, ObjectTask, config_hash, object_hash
from opdsynth.render.plan import RenderConfig, planned_renders


@dataclass
class Job:
    kind: str  # "objects" | "scenes"
    tasks: list[Task]  # every selected task, longest first
    # objects that no task renders (scenes: broken or partless objects left out of the pool); for objects,
    # those are failed tasks and are in `known`
    left_out: list[TaskResult] = field(default_factory=list)
    known: list[TaskResult] = field(default_factory=list)  # results known without rendering (objects)
    kept_categories: list[str] | None = None  # scenes: the pool's objects; objects: from the results
    prepare: Callable[[Task], Task] = lambda t: t  # what a task needs before it renders (a scene: its plan)
    backgrounds: int = 0  # composites per render at most (objects)
    config_hash: str | None = None  # the run's object config hash (objects)
    pool_hash: str | None = None  # the object pool's hash (scenes)

    def coverage(self, results: list[TaskResult]):
        if self.kind == "objects":
            return coverage_rows(result_outcomes(results))
        return coverage_rows(
            [(r.category, r.reason) for r in self.left_out] + [(c, None) for c in self.kept_categories]
        )


def shard_slice(ids: list[int], shard: tuple[int, int] | None) -> list[int]:
    """Deterministic slices: ids sorted, dealt round-robin to N shards."""
    ids = sorted(ids)
    return ids if shard is None else ids[shard[0] :: shard[1]]


def _left_out(manifest: Manifest) -> list[TaskResult]:
    """The manifest's failures (unreadable objects), as failed object results."""
    return [
        TaskResult(
            "object",
            int(f.object) if f.object.isdigit() else -1,
            f.category,
            False,
            error=f.error,
            reason=f.reason,
        )
        for f in manifest.failures
    ]


def _no_part(record) -> TaskResult:
    return TaskResult("object", record.model_id, record.category, False, error=NO_PART, reason=NO_PART)


def object_job(render: RenderConfig, seed: int, manifest: Manifest, root: Path, out: Path, backgrounds_dir, shard):
    backgrounds = load_backgrounds(backgrounds_dir, render.size)
    chash = config_hash(render, seed, backgrounds)
    selected = set(shard_slice([o.model_id for o in manifest.objects], shard))
    known, tasks = _left_out(manifest), []
    bg = _resolved(backgrounds_dir)
    for o in manifest.objects:
        if o.model_id not in selected:
            continue
        if not o.parts:
            known.append(_no_part(o))
            continue
        folder = str((root / o.path).resolve())
        tasks.append(ObjectTask(o, folder, render, seed, str(out), bg, object_hash(chash, o)))
    n_bg = min(render.backgrounds_per_image, len(backgrounds))
    return Job("objects", longest_first(tasks), known=known, backgrounds=n_bg, config_hash=chash)


def longest_first(tasks: list[ObjectTask]) -> list[ObjectTask]:
    """Objects with the most renders first (ties by id): the last to start are the small ones, so workers finish
    together instead of one rendering a four-part cabinet while the others wait. Output does not depend on it."""
    return sorted(tasks, key=lambda t: (-planned_renders(t.record, t.config), t.task_id))


def object_warm_spec(render: RenderConfig, backgrounds_dir) -> ObjectRendererSpec:
    return ObjectRendererSpec(render, _resolved(backgrounds_dir))


def _resolved(folder) -> str | None:
    return None if folder is None else str(Path(folder).resolve())


def scene_job(scenes, seed: int, manifest: Manifest, root: Path, out: Path, shard) -> Job:
    """`scenes` (runner.ScenesJob): scene ids first_id .. first_id + count - 1 (the `shard` slice of them), drawn
    from the manifest's objects that can be measured (those without an openable part as distractors); the others
    are left out, with their reason."""
    from opdsynth.scenes.geometry import measure_objects
    from opdsynth.scenes.task import SceneTask, pool_hash, scene_hash

    # objects without an openable part are drawn as distractors (never annotated); every object is measured
    records = sorted(manifest.objects, key=lambda r: r.model_id)
    geometry, broken = measure_objects(records, root)
    usable = [r for r in records if r.model_id not in broken]
    pool = pool_hash(usable, geometry)
    left_out = _left_out(manifest) + [
        TaskResult(
            "object",
            r.model_id,
            r.category,
            False,
            error=broken[r.model_id],
            reason=drop_reason(broken[r.model_id]),
        )
        for r in records
        if r.model_id in broken
    ]
    data_root = str(Path(root).resolve())
    ids = shard_slice(list(range(scenes.first_id, scenes.first_id + scenes.count)), shard)
    tasks = [
        SceneTask(i, scenes.config, seed, data_root, str(out), scene_hash(scenes.config, seed, i, pool))
        for i in ids
    ]
    return Job(
        "scenes",
        tasks,
        left_out=left_out,
        kept_categories=[r.category for r in usable],
        prepare=lambda t: t.planned(usable, geometry),
        pool_hash=pool,
    )


def scene_warm_spec(scenes):
    from opdsynth.scenes.task import SceneRendererSpec

    return SceneRendererSpec.of(scenes.config)
