"""The task protocol that the batch runner and its executors speak: an object (render/pipeline.ObjectTask) and a
scene (scenes/task.SceneTask) both implement it, so that resume, staleness, --force, --shard, the pool, Ray,
retries, merge and report.json are written once, here in batch/.

A task has
- `kind` ("object" | "scene"), `task_id` (model id | scene id), `category`, `out_root`;
- `content_hash`: the hash of what its shard holds, over exactly what changes its bytes (its shard's
  `content_hash`: a task whose shard has another is stale);
- `renderer_spec`: a hashable record whose `make()` builds the renderer it needs; a process keeps one renderer
  and reuses it for every task of the same spec (`process_renderer`);
- `render(renderer, stage) -> TaskOutput`: renders it in this process, writes its files into the staging folder
  `stage` (a dataset-shaped tree) and returns its result and its shard; `run_task` commits them (staging.py);
- `owned_files(shard) -> list[Path]`: every file its shard stands for (besides the shard itself);
- `planned_images() -> int`: an upper bound of the images it writes (progress).
"""

from __future__ import annotations

import os
import resource
import shutil
import socket
import sys
import time
import traceback
from dataclasses import replace
from pathlib import Path
from typing import ClassVar, Protocol

from opdsynth import faults
from opdsynth.batch.staging import commit, stage_folder
from opdsynth.dataset.runs import TaskOutput, TaskResult, read_shard_or_none
from opdsynth.dataset.writer import DatasetPaths


class Task(Protocol):
    kind: ClassVar[str]
    content_hash: str
    out_root: str

    @property
    def task_id(self) -> int: ...

    @property
    def category(self) -> str: ...

    @property
    def renderer_spec(self): ...

    def render(self, renderer, stage: Path) -> TaskOutput: ...

    def owned_files(self, shard: dict) -> list[Path]: ...

    def planned_images(self) -> int: ...


def task_status(task: Task) -> str:
    """'missing' (no readable shard), 'stale' (made under another content hash), 'incomplete' (the hash matches
    but a file it owns is gone) or 'complete'."""
    shard = read_shard_or_none(task.out_root, task.task_id)
    if shard is None:
        return "missing"
    if shard.get("content_hash") != task.content_hash:
        return "stale"
    return "complete" if all(p.is_file() for p in task.owned_files(shard)) else "incomplete"


def remove_task_files(task: Task) -> None:
    """Remove every file the task's present shard owns, then the shard."""
    shard = read_shard_or_none(task.out_root, task.task_id)
    for p in task.owned_files(shard) if shard else ():
        p.unlink(missing_ok=True)
    DatasetPaths(Path(task.out_root)).shard(task.task_id).unlink(missing_ok=True)


def failed(task: Task, error: str, **fields) -> TaskResult:
    return TaskResult(task.kind, task.task_id, task.category, False, error=error, **fields)


_PROCESS: dict = {}  # this process's renderer and the spec it was made from


def process_renderer(spec):
    """The renderer for `spec`, made on first use and kept; a task of another spec closes it and makes its own."""
    if _PROCESS.get("spec") != spec:
        close_process_renderer()
        _PROCESS["renderer"] = spec.make()
        _PROCESS["spec"] = spec
    return _PROCESS["renderer"]


def close_process_renderer() -> None:
    renderer = _PROCESS.pop("renderer", None)
    _PROCESS.pop("spec", None)
    if renderer is not None:
        renderer.close()


def run_task(task: Task) -> TaskResult:
    """Render one task in this process into its staging folder and commit it; the result says where and when it
    ran (the one place a result gets its times, process, host and memory). Any error becomes a failed result, so
    the batch goes on; nothing of a failed task stays in the dataset."""
    start, t0 = time.time(), time.perf_counter()
    faults.task_begins(task.task_id)
    try:
        result = render_committed(task, process_renderer(task.renderer_spec))
    except Exception as e:  # noqa: BLE001 - one broken task must not stop the batch; the reason is reported
        detail = f"{type(e).__name__}: {e}"
        if not isinstance(e, (ValueError, KeyError, OSError)):
            detail += " | " + traceback.format_exc(limit=3).replace("\n", " ")
        result = failed(task, detail)
    lp = os.environ.get("LP_NUM_THREADS", "")
    return replace(
        result,
        seconds=time.perf_counter() - t0,
        peak_rss_mb=resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0,
        pid=os.getpid(),
        node=_node_name(),
        start_unix_s=start,
        end_unix_s=time.time(),
        lavapipe_threads=int(lp) if lp.isdigit() else 0,
    )


def render_committed(task: Task, renderer) -> TaskResult:
    """Render `task` with `renderer` into its staging folder, then commit its files and shard (staging.py); the
    staging folder goes whatever happens."""
    stage = stage_folder(task.out_root, task.task_id)
    shutil.rmtree(stage, ignore_errors=True)
    try:
        out = task.render(renderer, stage)
        if out.shard is not None:
            commit(task.out_root, task.task_id, stage, out.shard, task.owned_files(out.shard))
        return out.result
    finally:
        shutil.rmtree(stage, ignore_errors=True)


def _node_name() -> str:
    """The host, and inside a Ray task the Ray node id: where a task was rendered (report.json)."""
    host = socket.gethostname()
    ray = sys.modules.get("ray")  # never imported here just to ask
    if ray is not None and ray.is_initialized():
        return f"{host}/{ray.get_runtime_context().get_node_id()}"
    return host
