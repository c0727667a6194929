"""`opdsynth render` at dataset scale: resolve objects, skip finished ones, run an executor, merge, report."""

from __future__ import annotations

import json
import os
import platform
import shutil
import signal
import time
from collections.abc import Callable, Iterator, Sequence
from concurrent.futures import ThreadPoolExecutor
from contextlib import contextmanager
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path

from opdsynth import __version__
from opdsynth.assets.coverage import (
    NO_PART,
    CoverageRow,
    coverage_json,
    coverage_rows,
    drop_reason,
    result_outcomes,
)
from opdsynth.assets.manifest import Manifest, load_manifest
from opdsynth.dataset.writer import DatasetPaths, atomic_write_json, merge_shards
from opdsynth.render.backgrounds import load_backgrounds
from opdsynth.render.pipeline import ObjectResult, ObjectTask, config_hash, object_hash, shard_status
from opdsynth.render.plan import RenderConfig, planned_renders

EXECUTORS = ("local", "ray")
DEMO_COUNT = 11  # one object of each category


@dataclass(frozen=True)
class RunConfig:
    out: Path
    render: RenderConfig = field(default_factory=RenderConfig)
    data_root: Path | None = None
    manifest: Path | None = None
    objects: str = "demo"  # demo | all | comma-separated ids
    seed: int = 0
    workers: int = 0  # 0: render in this process
    executor: str = "local"
    ray_address: str | None = None
    shard: tuple[int, int] | None = None  # (i, n): the i-th of n slices, 0-based
    backgrounds: Path | None = None
    force: bool = False
    timeout_s: float | None = 900.0
    retries: int = 1  # more attempts of an object whose renderer process died (local workers)
    demo_count: int = DEMO_COUNT
    merge: bool = True

    def __post_init__(self) -> None:
        if self.executor not in EXECUTORS:
            raise ValueError(f"executor {self.executor!r}; valid: {EXECUTORS}")
        if self.retries < 0:
            raise ValueError(f"retries {self.retries}: need 0 or more")
        if self.shard is not None and not 0 <= self.shard[0] < self.shard[1]:
            raise ValueError(f"shard {self.shard[0]}/{self.shard[1]}: need 0 <= I < N")
        if self.objects == "demo" and (self.data_root or self.manifest):
            raise ValueError(
                "--objects demo renders opdsynth's own objects: drop --data-root/--manifest, "
                "or pass --objects all or a list of ids"
            )


@dataclass
class RunReport:
    results: list[ObjectResult]
    counts: dict[str, int]
    seconds: float
    report_path: Path
    coverage: list[CoverageRow] = field(default_factory=list)

    @property
    def failed(self) -> list[ObjectResult]:
        return [r for r in self.results if not r.ok]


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
    if cfg.objects not in ("demo", "all"):
        try:
            ids = [int(t) for t in cfg.objects.replace(",", " ").split()]
        except ValueError:
            raise ValueError(f"--objects {cfg.objects!r}: expected 'demo', 'all' or integer model ids") from None
        known = {o.model_id for o in manifest.objects}
        missing = [i for i in ids if i not in known]
        if missing:
            raise ValueError(f"--objects: {missing} are not in the manifest (it has {sorted(known)})")
        manifest = replace(manifest, objects=tuple(o for o in manifest.objects if o.model_id in ids))
    return manifest, root


def shard_slice(model_ids: list[int], shard: tuple[int, int] | None) -> set[int]:
    """Deterministic slices: objects sorted by id, dealt round-robin to N shards."""
    ids = sorted(model_ids)
    if shard is None:
        return set(ids)
    i, n = shard
    return set(ids[i::n])


def _remove_object_files(paths: DatasetPaths, model_id: int) -> None:
    shard_path = paths.shard(model_id)
    try:
        shard = json.loads(shard_path.read_text())
    except (OSError, json.JSONDecodeError):
        shard = {"images": [], "split": None}
    for img in shard["images"]:
        for p in (
            paths.image(shard["split"], img["file_name"][:-4]),
            paths.root / "depth" / img["depth_file_name"],
        ):
            p.unlink(missing_ok=True)
    shard_path.unlink(missing_ok=True)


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


def longest_first(tasks: list[ObjectTask]) -> list[ObjectTask]:
    """Objects with the most renders first (ties by id): the last to start are the small ones, so workers finish
    together instead of one rendering a four-part cabinet while the others wait. Output does not depend on it."""
    return sorted(tasks, key=lambda t: (-planned_renders(t.record, t.config), t.record.model_id))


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
    """A cheap upper bound of the objects a run renders, known before relabelling (0: unknown)."""
    if cfg.objects == "demo":
        n = cfg.demo_count
    elif cfg.objects != "all":
        n = len(cfg.objects.replace(",", " ").split())
    elif cfg.manifest is not None and Path(cfg.manifest).is_file():
        try:
            n = len(json.loads(Path(cfg.manifest).read_text()).get("objects", []))
        except (OSError, ValueError):
            return 0
    elif cfg.data_root is not None and Path(cfg.data_root).is_dir():
        n = sum(1 for p in Path(cfg.data_root).iterdir() if p.is_dir() and p.name.isdigit())
    else:
        return 0
    if cfg.shard is not None:
        n = len(range(cfg.shard[0], n, cfg.shard[1]))
    return n


def _prestarted_pool(cfg: RunConfig, bg_dir: str | None):
    """Local renderer processes started before relabelling and planning, so that their start-up (SAPIEN, the
    Vulkan device, an empty first frame) overlaps the parent's work; None for in-process and Ray runs."""
    if cfg.executor != "local" or cfg.workers < 1:
        return None
    n = min(cfg.workers, _expected_objects(cfg))
    if n < 1:
        return None
    from opdsynth.batch.executors import WorkerPool

    return WorkerPool(n, warm=(cfg.render, bg_dir))


def _tasks_and_known_results(cfg, manifest, root, out, chash, selected, bg_dir):
    """The objects to render (longest first), and the results known without rendering: failures of the
    manifest, objects without a part, objects already complete under the same config and record."""
    tasks, results = [], []
    paths = DatasetPaths(out)
    for f in manifest.failures:
        model_id = int(f.object) if f.object.isdigit() else -1
        results.append(ObjectResult(model_id, f.category, False, error=f.error, reason=f.reason))
    for o in manifest.objects:
        if o.model_id not in selected:
            continue
        if not o.parts:
            results.append(ObjectResult(o.model_id, o.category, False, error=NO_PART, reason=NO_PART))
            continue
        ohash = object_hash(chash, o)
        status = shard_status(out, o.model_id, ohash)
        if status == "complete" and not cfg.force:
            results.append(ObjectResult(o.model_id, o.category, True, skipped=True))
            continue
        if status != "missing":
            _remove_object_files(paths, o.model_id)
        folder = (root / o.path).resolve()
        tasks.append(ObjectTask(o, str(folder), cfg.render, cfg.seed, str(out), bg_dir, ohash))
    return longest_first(tasks), results


def executor_of(cfg: RunConfig, pool=None) -> Callable[[Sequence], Iterator] | None:
    """The executor `cfg` names (tasks in, results out in completion order): Ray, the local renderer processes
    (`pool` if started ahead), or None for this process."""
    from opdsynth.batch.executors import run_pool, run_ray

    if cfg.executor == "ray":
        return lambda tasks: run_ray(tasks, cfg.ray_address, max(1, cfg.workers))
    if cfg.workers >= 1:
        return lambda tasks: run_pool(tasks, cfg.workers, cfg.timeout_s, cfg.retries, pool=pool)
    return None


def run_scenes(cfg: RunConfig, scene_cfg, count: int, progress: Callable | None = None) -> list:
    """`render --scenes N`: rooms of several of the resolved objects (opdsynth/scenes/), one task per scene
    through the executor `cfg` names, complete scenes skipped; the scenes' results (report.json beside them)."""
    from opdsynth.batch.executors import WorkerPool
    from opdsynth.scenes.pipeline import SceneWarmUp, render_scenes

    pool = None
    if cfg.executor == "local" and cfg.workers >= 1:  # started now: their warm-up overlaps the planning
        pool = WorkerPool(min(cfg.workers, count), warm=SceneWarmUp(scene_cfg))
    try:
        manifest, root = resolve_objects(cfg)
        return render_scenes(
            scene_cfg,
            cfg.seed,
            manifest.objects,
            root,
            cfg.out,
            count,
            progress=progress,
            execute=executor_of(cfg, pool),
            force=cfg.force,
            shard=cfg.shard,
            failures=manifest.failures,
        )
    finally:
        if pool is not None:
            pool.close()


def run_render(
    cfg: RunConfig,
    on_plan: Callable[[int, int], None] | None = None,
    on_result: Callable[[ObjectResult], None] | None = None,
) -> RunReport:
    """Render every selected object, then merge the shards into the split files and write report.json."""
    from opdsynth.batch.executors import run_inprocess

    t0 = time.perf_counter()
    out = Path(cfg.out).resolve()
    paths = DatasetPaths(out)
    bg_dir = str(Path(cfg.backgrounds).resolve()) if cfg.backgrounds else None
    pool = _prestarted_pool(cfg, bg_dir)
    side = ThreadPoolExecutor(max_workers=1)  # the version probe (subprocesses) runs beside the rendering
    probed = side.submit(versions)
    try:
        manifest, root = resolve_objects(cfg)
        backgrounds = load_backgrounds(cfg.backgrounds, cfg.render.size)
        chash = config_hash(cfg.render, cfg.seed, backgrounds)
        selected = shard_slice([o.model_id for o in manifest.objects], cfg.shard)
        tasks, results = _tasks_and_known_results(cfg, manifest, root, out, chash, selected, bg_dir)
        per_render = 1 + min(cfg.render.backgrounds_per_image, len(backgrounds))
        planned = sum(planned_renders(t.record, cfg.render) * per_render for t in tasks)
        if on_plan:
            on_plan(len(tasks), planned)
        for result in (executor_of(cfg, pool) or run_inprocess)(tasks):
            results.append(result)
            if on_result:
                on_result(result)
        if pool is not None:
            pool.release()  # the workers exit while the shards are merged
        shutil.rmtree(paths.tmp_dir, ignore_errors=True)
        merged = merge_shards(out) if cfg.merge else None
    finally:
        if pool is not None:
            pool.close()
        side.shutdown(wait=False)
    counts = merged.images if merged else {}
    coverage = coverage_rows(result_outcomes(results))
    report = {
        "config": {**asdict(cfg), "out": str(out)},
        "config_hash": chash,
        "seed": cfg.seed,
        "versions": probed.result(),
        "objects": {
            "selected": len(selected),
            "rendered": sum(r.ok and not r.skipped for r in results),
            "skipped_complete": sum(r.skipped for r in results),
            "failed": sum(not r.ok for r in results),
        },
        "coverage": coverage_json(coverage),
        "images_per_split": counts,
        "images": sum(counts.values()),
        "annotations": sum(merged.annotations.values()) if merged else None,
        "failures": [
            {
                "model_id": r.model_id,
                "category": r.category,
                "reason": r.reason or drop_reason(r.error),
                "error": r.error,
            }
            for r in results
            if not r.ok
        ],
        "timings": {
            "seconds": time.perf_counter() - t0,
            "render_s": sum(r.render_s for r in results),
            "encode_s": sum(r.encode_s for r in results),
            "renders": sum(r.renders for r in results),
            "workers": cfg.workers,
            "executor": cfg.executor,
            "pid": os.getpid(),
        },
        "per_object": [asdict(r) for r in sorted(results, key=lambda r: r.model_id)],
    }
    report_path = paths.report if cfg.shard is None else out / f"report.shard{cfg.shard[0]}of{cfg.shard[1]}.json"
    atomic_write_json(report_path, json.loads(json.dumps(report, default=str)))
    return RunReport(results, counts, time.perf_counter() - t0, report_path, coverage)
