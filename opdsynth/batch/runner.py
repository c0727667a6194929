"""`opdsynth render` at dataset scale, objects or scenes alike: resolve the objects, make the tasks (the run's job
kind, config.py and jobs.py), skip the complete ones, run an executor, merge the shards, write report.json, return
one RunReport."""

from __future__ import annotations

import json
import os
import platform
import signal
import time
from collections.abc import Callable, Iterator, Sequence
from concurrent.futures import ThreadPoolExecutor
from contextlib import contextmanager
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path

from opdsynth import __version__
from opdsynth.assets.coverage import CoverageRow, coverage_json, drop_reason
from opdsynth.assets.manifest import Manifest, load_manifest
from opdsynth.batch.config import ObjectsJob, RunConfig, ScenesJob, object_ids  # noqa: F401 - the jobs re-exported
from opdsynth.batch.jobs import Job
from opdsynth.batch.lock import hold_output
from opdsynth.batch.staging import clean_tmp
from opdsynth.batch.tasks import Task, remove_task_files, task_status
from opdsynth.dataset.obj_info import merge_obj_info
from opdsynth.dataset.runs import TaskResult, report_path
from opdsynth.dataset.writer import MergeCounts, atomic_write_json, merge_shards


def _demo_manifest(cfg: RunConfig) -> tuple[Manifest, Path]:
    from opdsynth.assets.procedural import make_objects
    from opdsynth.assets.relabel import relabel_parts

    assets = Path(cfg.out) / "assets"
    make_objects(cfg.demo_count, cfg.seed, assets)
    manifest = relabel_parts(assets, seed=cfg.seed)
    manifest.save(assets / "manifest.json")
    return manifest, assets


def resolve_objects(cfg: RunConfig) -> tuple[Manifest, Path]:
    """The manifest to render and the data root its object paths are relative to."""
    if cfg.objects == "demo":
        manifest, root = _demo_manifest(cfg)
    elif cfg.manifest is not None:
        manifest = load_manifest(cfg.manifest)
        root = Path(cfg.data_root or manifest.data_root)
    elif cfg.data_root is not None:
        from opdsynth.assets.relabel import relabel_parts

        manifest = relabel_parts(cfg.data_root, seed=cfg.seed)
        root = Path(cfg.data_root)
    else:
        raise ValueError("give --data-root (and optionally --manifest), or --objects demo")
    ids = object_ids(cfg.objects)
    if ids is not None:
        known = {o.model_id for o in manifest.objects}
        missing = [i for i in ids if i not in known]
        if missing:
            raise ValueError(f"--objects: {missing} are not in the manifest (it has {sorted(known)})")
        manifest = replace(manifest, objects=tuple(o for o in manifest.objects if o.model_id in ids))
    return manifest, root


def versions() -> dict:
    out = {"opdsynth": __version__, "python": platform.python_version(), "platform": platform.platform()}
    try:
        import sapien

        out["sapien"] = sapien.__version__
    except ImportError:
        out["sapien"] = None
    from opdsynth.doctor import mesa_version, vulkan_devices

    out["mesa"] = mesa_version()
    out["vulkan_devices"] = [f"{n} [{t}]" for n, t in vulkan_devices()]
    return out


class Terminated(BaseException):
    """SIGTERM, raised in the main thread by `sigterm_raises`: like KeyboardInterrupt it is no Exception, and it
    unwinds through the same cleanup (the renderer processes are stopped, nothing is merged)."""


@contextmanager
def sigterm_raises() -> Iterator[None]:
    """While inside, SIGTERM raises Terminated instead of ending the process where it stands (which would leave
    its renderer processes behind). Does nothing outside the main thread, where no handler can be set."""

    def raise_terminated(signum, frame):
        raise Terminated(signum)

    try:
        old = signal.signal(signal.SIGTERM, raise_terminated)
    except ValueError:
        yield
        return
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, old)


def _expected_objects(cfg: RunConfig) -> int:
    """A cheap upper bound of the objects a run resolves, known before relabelling (0: unknown)."""
    if cfg.objects == "demo":
        return cfg.demo_count
    ids = object_ids(cfg.objects)
    if ids is not None:
        return len(ids)
    if cfg.manifest is not None and Path(cfg.manifest).is_file():
        try:
            return len(load_manifest(cfg.manifest).objects)
        except ValueError:  # ManifestError: resolve_objects reports it, with the file and the field
            return 0
    if cfg.data_root is not None and Path(cfg.data_root).is_dir():
        return sum(1 for p in Path(cfg.data_root).iterdir() if p.is_dir() and p.name.isdigit())
    return 0


def _expected_tasks(cfg: RunConfig) -> int:
    """A cheap upper bound of the tasks a run renders, known before relabelling (0: unknown)."""
    n = cfg.job.expected_tasks(_expected_objects(cfg))
    return n if cfg.shard is None else len(range(cfg.shard[0], n, cfg.shard[1]))


@dataclass
class RunReport:
    """What a run did, as the caller gets it (report.json holds the same)."""

    kind: str  # its tasks' kind (dataset/runs.TASK_KINDS)
    results: list[TaskResult]  # one per selected task, by task id
    left_out: list[TaskResult]  # scenes: objects left out of the pool, with their reason
    counts: MergeCounts  # images and annotations per split (empty without a merge)
    seconds: float
    report_path: Path
    coverage: list[CoverageRow] = field(default_factory=list)

    @property
    def failed(self) -> list[TaskResult]:
        return [r for r in self.results if not r.ok]

    @property
    def rendered(self) -> list[TaskResult]:
        return [r for r in self.results if r.ok and not r.skipped]

    @property
    def skipped(self) -> list[TaskResult]:
        return [r for r in self.results if r.skipped]


def _prestarted_pool(cfg: RunConfig):
    """Local renderer processes started before relabelling and planning, so that their start-up (SAPIEN, the
    Vulkan device, an empty first frame) overlaps the parent's work; None for in-process and Ray runs."""
    if cfg.executor != "local" or cfg.workers < 1:
        return None
    n = min(cfg.workers, _expected_tasks(cfg))
    if n < 1:
        return None
    from opdsynth.batch.executors import WorkerPool

    return WorkerPool(n, warm=cfg.job.warm_spec())


def executor_of(cfg: RunConfig, pool=None) -> Callable[[Sequence[Task]], Iterator[TaskResult]]:
    """The executor `cfg` names (tasks in, results out in completion order): Ray, the local renderer processes
    (`pool` if started ahead), or this process."""
    from opdsynth.batch.executors import run_inprocess, run_pool, run_ray

    if cfg.executor == "ray":
        return lambda tasks: run_ray(tasks, cfg.ray_address, max(1, cfg.workers))
    if cfg.workers >= 1:
        return lambda tasks: run_pool(tasks, cfg.workers, cfg.timeout_s, cfg.retries, pool=pool)
    return run_inprocess


def _job(cfg: RunConfig, out: Path, resolved: tuple[Manifest, Path] | None) -> Job:
    manifest, root = resolve_objects(cfg) if resolved is None else resolved
    return cfg.job.make(cfg.seed, manifest, root, out, cfg.shard)


def _to_render(cfg: RunConfig, job: Job) -> tuple[list[Task], list[TaskResult]]:
    """Resume: a complete task is skipped (unless --force); one stale or incomplete has its files removed."""
    todo, skipped = [], []
    for task in job.tasks:
        status = task_status(task)
        if status == "complete" and not cfg.force:
            skipped.append(TaskResult(task.kind, task.task_id, task.category, True, skipped=True))
            continue
        if status != "missing":
            remove_task_files(task)
        todo.append(job.prepare(task))
    return todo, skipped


def run_dataset(
    cfg: RunConfig,
    on_plan: Callable[[int, int], None] | None = None,
    on_result: Callable[[TaskResult], None] | None = None,
    resolved: tuple[Manifest, Path] | None = None,
) -> RunReport:
    """Render every selected task (objects or scenes), then merge the shards into the split files (and
    obj_info.json for scenes) and write report.json. `on_plan(tasks, images)` once the tasks to render are
    known, `on_result(result)` as each of them ends. `resolved` (manifest, data root): objects the caller has
    already resolved, used instead of cfg's data root, manifest and --objects."""
    t0 = time.perf_counter()
    out = Path(cfg.out).resolve()
    with hold_output(out, cfg.shard, cfg.wait_s):  # before any work: a second run into `out` is refused here
        job, results, counts, versions_found = _run_held(cfg, out, on_plan, on_result, resolved)
        results.sort(key=lambda r: r.task_id)
        coverage = job.coverage(results)
        seconds = time.perf_counter() - t0
        path = report_path(out, cfg.shard)
        report = RunReport(job.kind, results, job.left_out, counts, seconds, path, coverage)
        _write_report(cfg, job, report, versions_found)
    return report


def _run_held(cfg: RunConfig, out: Path, on_plan, on_result, resolved):
    """run_dataset's work while it holds `out`: the job, every result, the merge's counts, the versions."""
    pool = _prestarted_pool(cfg)
    side = ThreadPoolExecutor(max_workers=1)  # the version probe (subprocesses) runs beside the rendering
    probed = side.submit(versions)
    try:
        job = _job(cfg, out, resolved)
        # what earlier attempts left: all of it for a whole run, its own tasks' for a slice (others run beside it)
        mine = None if cfg.shard is None else {t.task_id for t in job.tasks}
        clean_tmp(out, mine)
        todo, skipped = _to_render(cfg, job)
        results = [*job.known, *skipped]
        if on_plan:
            on_plan(len(todo), sum(t.planned_images() for t in todo))
        for result in executor_of(cfg, pool)(todo):
            results.append(result)
            if on_result:
                on_result(result)
        if pool is not None:
            pool.release()  # the workers exit while the shards are merged
        clean_tmp(out, mine)  # what killed attempts left (a lost Ray node's task, a dead worker's)
        counts = merge_shards(out) if cfg.merge else MergeCounts({}, {})
        if cfg.merge:
            merge_obj_info(out)  # scenes: obj_info.json from obj_info/ (nothing for objects)
    finally:
        if pool is not None:
            pool.close()
        side.shutdown(wait=False)
    return job, results, counts, probed.result()


def _failure(r: TaskResult) -> dict:
    return {
        "kind": r.kind,
        "task_id": r.task_id,
        "category": r.category,
        "reason": r.reason or drop_reason(r.error),
        "error": r.error,
    }


def _write_report(cfg: RunConfig, job: Job, report: RunReport, versions_found: dict) -> None:
    results = report.results
    body = {
        "kind": job.kind,
        "config": {**asdict(cfg), "out": str(Path(cfg.out).resolve())},
        "run_hash": job.run_hash,
        "config_hash": job.run_hash,  # run_hash's name in 0.1: an alias for one release, gone in 0.3
        "pool_hash": job.pool_hash,
        "seed": cfg.seed,
        "versions": versions_found,
        "tasks": {
            "selected": len(results),
            "rendered": len(report.rendered),
            "skipped_complete": len(report.skipped),
            "failed": len(report.failed),
        },
        "coverage": coverage_json(report.coverage),
        "images_per_split": report.counts.images,
        "annotations_per_split": report.counts.annotations,
        "images": sum(report.counts.images.values()),
        "annotations": sum(report.counts.annotations.values()),
        "failures": [_failure(r) for r in (*report.failed, *report.left_out)],
        "timings": {
            "seconds": report.seconds,
            "render_s": sum(r.render_s for r in results),
            "encode_s": sum(r.encode_s for r in results),
            "renders": sum(r.renders for r in results),
            "workers": cfg.workers,
            "executor": cfg.executor,
            "pid": os.getpid(),
        },
        "per_task": [asdict(r) for r in results],
    }
    atomic_write_json(report.report_path, json.loads(json.dumps(body, default=str)))
