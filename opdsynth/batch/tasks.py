"""The task protocol that the batch runner and its executors speak: an object (render/pipeline.ObjectTask) and a
scene (scenes/task.SceneTask) both implement it, so that resume, staleness, --force, --shard, the pool, Ray,
retries, merge and report.json are written once, here in batch/.

A task has
- `kind` ("object" | "scene"), `task_id` (model id | scene id), `category`, `out_root`;
- `config_hash`: the content hash of its shard, over exactly what changes its bytes;
- `renderer_spec`: a hashable record whose `make()` builds the renderer it needs; a process keeps one renderer
  and reuses it for every task of the same spec (`process_renderer`);
- `render(renderer) -> TaskResult`: renders it in this process and writes its files, its shard last;
- `owned_files(shard) -> list[Path]`: every file its shard stands for (besides the shard itself);
- `planned_images(backgrounds) -> int`: an upper bound of the images it writes (progress).
"""

from __future__ import annotations

import os
import shutil
import traceback
from pathlib import Path
from typing import ClassVar, Protocol

from opdsynth.dataset.runs import TaskResult, read_shard_or_none
from opdsynth.dataset.writer import DatasetPaths


class Task(Protocol):
    kind: ClassVar[str]
    config_hash: str
    out_root: str

    @property
    def task_id(self) -> int: ...

    @property
    def category(self) -> str: ...

    @property
    def renderer_spec(self): ...

    def render(self, renderer) -> TaskResult: ...

    def owned_files(self, shard: dict) -> list[Path]: ...

    def planned_images(self, backgrounds: int) -> int: ...


def task_status(task: Task) -> str:
    """'missing' (no readable shard), 'stale' (made under another content hash), 'incomplete' (the hash matches
    but a file it owns is gone) or 'complete'."""
    shard = read_shard_or_none(task.out_root, task.task_id)
    if shard is None:
        return "missing"
    if shard.get("config_hash") != task.config_hash:
        return "stale"
    return "complete" if all(p.is_file() for p in task.owned_files(shard)) else "incomplete"


def remove_task_files(task: Task) -> None:
    """Remove every file the task's present shard owns, then the shard."""
    shard = read_shard_or_none(task.out_root, task.task_id)
    for p in task.owned_files(shard) if shard else ():
        p.unlink(missing_ok=True)
    DatasetPaths(Path(task.out_root)).shard(task.task_id).unlink(missing_ok=True)


def remove_leftovers(task: Task, pid: int) -> None:
    """What a process stopped mid-task leaves: its private folder and the temporary of the shard's atomic write
    (atomic_write_text's name). Files already moved into place are rewritten with the same bytes by the next
    attempt; the shard, the task's completion mark, is never half written."""
    paths = DatasetPaths(Path(task.out_root))
    shutil.rmtree(paths.tmp_dir / f"{task.task_id}.{pid}", ignore_errors=True)
    shard = paths.shard(task.task_id)
    shard.with_name(f".{shard.name}.{pid}.tmp").unlink(missing_ok=True)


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


def render_here(task: Task) -> TaskResult:
    """Render one task in this process; any error becomes a failed result so the batch goes on."""
    import time

    t0 = time.perf_counter()
    _inject_fault(task.task_id)
    try:
        return task.render(process_renderer(task.renderer_spec))
    except Exception as e:  # noqa: BLE001 - one broken task must not stop the batch; the reason is reported
        detail = f"{type(e).__name__}: {e}"
        if not isinstance(e, (ValueError, KeyError, OSError)):
            detail += " | " + traceback.format_exc(limit=3).replace("\n", " ")
        return failed(task, detail, seconds=time.perf_counter() - t0)


def _inject_fault(task_id: int) -> None:
    """Testing hook: OPDSYNTH_FAULT_INJECT="crash:<id>,hang:<id>" makes a worker die or hang on that task."""
    import time

    spec = os.environ.get("OPDSYNTH_FAULT_INJECT", "")
    for item in filter(None, spec.split(",")):
        kind, _, target = item.partition(":")
        if target == str(task_id):
            if kind == "crash":
                os._exit(134)  # what a native crash of the renderer looks like from outside
            if kind == "hang":
                time.sleep(3600)
