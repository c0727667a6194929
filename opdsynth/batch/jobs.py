"""What a run renders, as tasks: the objects of a manifest (ObjectsJob), or scenes drawn from them (ScenesJob);
the kinds of config.py make their Job here. Everything after this (resume, executors, merge, report) is the same
for both (runner.py).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

from opdsynth.assets.coverage import NO_PART, CoverageRow, coverage_rows, drop_reason, result_outcomes
from opdsynth.assets.manifest import Manifest
from opdsynth.batch.tasks import Task
from opdsynth.dataset.runs import OBJECT, SCENE, TaskResult
from opdsynth.render.backgrounds import load_backgrounds
from opdsynth.render.hashing import object_hash, run_hash
from opdsynth.render.pipeline import ObjectRendererSpec, ObjectTask
from opdsynth.render.plan import RenderConfig, planned_renders
from opdsynth.scenes.records import SceneConfig


@dataclass(frozen=True)
class Job:
    """A run's tasks, made by its kind (config.JobKind.make); everything after (resume, executors, merge,
    report) reads only this."""

    kind: str  # its tasks' kind (dataset/runs.TASK_KINDS)
    tasks: list[Task]  # every selected task, longest first
    coverage: Callable[[list[TaskResult]], list[CoverageRow]]  # objects found, kept, dropped, from the results
    # objects that no task renders (scenes: broken or partless objects left out of the pool); for objects,
    # those are failed tasks and are in `known`
    left_out: list[TaskResult] = field(default_factory=list)
    known: list[TaskResult] = field(default_factory=list)  # results known without rendering (objects)
    prepare: Callable[[Task], Task] = lambda t: t  # what a task needs before it renders (a scene: its plan)
    run_hash: str | None = None  # the hash of an object run (render/hashing.run_hash)
    pool_hash: str | None = None  # the hash of a scene run's object pool (scenes/task.pool_hash)


def shard_slice(ids: list[int], shard: tuple[int, int] | None) -> list[int]:
    """Deterministic slices: ids sorted, dealt round-robin to N shards."""
    ids = sorted(ids)
    return ids if shard is None else ids[shard[0] :: shard[1]]


def _left_out(manifest: Manifest) -> list[TaskResult]:
    """The manifest's failures (unreadable objects), as failed object results."""
    return [
        TaskResult(
            OBJECT,
            int(f.object) if f.object.isdigit() else -1,
            f.category,
            False,
            error=f.error,
            reason=f.reason,
        )
        for f in manifest.failures
    ]


def _no_part(record) -> TaskResult:
    return TaskResult(OBJECT, record.model_id, record.category, False, error=NO_PART, reason=NO_PART)


def object_job(
    render: RenderConfig, backgrounds_dir: Path | None, seed: int, manifest: Manifest, root: Path, out: Path, shard
) -> Job:
    """An object run's tasks (config.ObjectsJob): each object of the `shard` slice with an openable part; the
    manifest's failures and the partless objects are failed results known without rendering. Coverage follows the
    results."""
    backgrounds = load_backgrounds(backgrounds_dir, render.size)
    run = run_hash(render, seed, backgrounds)
    selected = set(shard_slice([o.model_id for o in manifest.objects], shard))
    known, tasks = _left_out(manifest), []
    bg = _resolved(backgrounds_dir)
    composites = min(render.backgrounds_per_image, len(backgrounds))
    for o in manifest.objects:
        if o.model_id not in selected:
            continue
        if not o.parts:
            known.append(_no_part(o))
            continue
        folder = str((root / o.path).resolve())
        tasks.append(ObjectTask(o, folder, render, seed, str(out), bg, object_hash(run, o), composites))
    return Job(OBJECT, longest_first(tasks), _object_coverage, known=known, run_hash=run)


def _object_coverage(results: list[TaskResult]) -> list[CoverageRow]:
    return coverage_rows(result_outcomes(results))


def longest_first(tasks: list[ObjectTask]) -> list[ObjectTask]:
    """Objects with the most renders first (ties by id): the last to start are the small ones, so workers finish
    together instead of one rendering a four-part cabinet while the others wait. Output does not depend on it."""
    return sorted(tasks, key=lambda t: (-planned_renders(t.record, t.config), t.task_id))


def object_warm_spec(render: RenderConfig, backgrounds_dir: Path | None) -> ObjectRendererSpec:
    return ObjectRendererSpec(render, _resolved(backgrounds_dir))


def _resolved(folder) -> str | None:
    return None if folder is None else str(Path(folder).resolve())


def scene_job(config: SceneConfig, ids: range, seed: int, manifest: Manifest, root: Path, out: Path, shard) -> Job:
    """A scene run's tasks (config.ScenesJob): the scenes `ids` (the `shard` slice of them), drawn from the
    manifest's objects that can be measured (those without an openable part as distractors); the others are left
    out, with their reason. Coverage is the pool's: known before any scene renders."""
    from opdsynth.scenes.geometry import measure_objects
    from opdsynth.scenes.task import SceneTask, pool_hash, scene_hash

    # objects without an openable part are drawn as distractors (never annotated); every object is measured
    records = sorted(manifest.objects, key=lambda r: r.model_id)
    geometry, broken = measure_objects(records, root)
    usable = [r for r in records if r.model_id not in broken]
    pool = pool_hash(usable, geometry)
    left_out = _left_out(manifest) + [
        TaskResult(
            OBJECT,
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
    tasks = [
        SceneTask(i, config, seed, data_root, str(out), scene_hash(config, seed, i, pool))
        for i in shard_slice(list(ids), shard)
    ]
    rows = coverage_rows([(r.category, r.reason) for r in left_out] + [(r.category, None) for r in usable])
    return Job(
        SCENE,
        tasks,
        lambda results: rows,
        left_out=left_out,
        prepare=lambda t: t.planned(usable, geometry),
        pool_hash=pool,
    )


def scene_warm_spec(config: SceneConfig):
    from opdsynth.scenes.task import SceneRendererSpec

    return SceneRendererSpec.of(config)
