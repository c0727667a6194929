"""Testing hook: make a renderer process die or hang at a chosen point of a chosen task, so that tests kill a run
where they mean to instead of polling for a file and racing the render.

    OPDSYNTH_FAULT_INJECT="<what>:<task id>[:<n>],..."   (<task id> may be `*`: any task)

| what | where it fires |
| --- | --- |
| `crash` / `hang` | as the task begins |
| `crash-after-images` / `hang-after-images` | once its n-th image (colour file) is written to its staging folder |
| `crash-in-commit` | once n of its files are moved into the dataset, before its shard is written |

`crash` is SIGKILL of the process itself (what a native crash of the renderer or the OOM killer look like from
outside: no handler, no cleanup); `hang` sleeps for an hour. With OPDSYNTH_FAULT_MARK=<folder>, a process writes
`<folder>/<what>.<task id>.<pid>` just before a fault fires: a test waits for that file, which cannot race.
Unset, every call here is one dictionary lookup.
"""

from __future__ import annotations

import os
import signal
import threading
import time
from pathlib import Path

FAULT_ENV = "OPDSYNTH_FAULT_INJECT"
MARK_ENV = "OPDSYNTH_FAULT_MARK"
FAULTS = ("crash", "hang", "crash-after-images", "hang-after-images", "crash-in-commit")
_state = {"task": None, "images": 0}
_lock = threading.Lock()  # images are written on encoder threads


def _items() -> list[tuple[str, str, int]]:
    out = []
    for item in filter(None, os.environ.get(FAULT_ENV, "").split(",")):
        what, _, rest = item.partition(":")
        target, _, n = rest.partition(":")
        if what not in FAULTS:
            raise ValueError(f"{FAULT_ENV}: {what!r} in {item!r}; valid: {FAULTS}")
        out.append((what, target, int(n or 0)))
    return out


def _fire(what: str, task_id) -> None:
    mark = os.environ.get(MARK_ENV)
    if mark:
        Path(mark).mkdir(parents=True, exist_ok=True)
        Path(mark, f"{what}.{task_id}.{os.getpid()}").touch()
    if what.startswith("crash"):
        os.kill(os.getpid(), signal.SIGKILL)
    time.sleep(3600)


def _check(points: tuple[str, ...], count: int) -> None:
    task = _state["task"]
    for what, target, n in _items():
        if what in points and target in (str(task), "*") and count == n:
            _fire(what, task)


def task_begins(task_id: int) -> None:
    """A renderer process starts task `task_id`: `crash` and `hang` fire here; the image count starts at 0."""
    if FAULT_ENV not in os.environ:
        return
    with _lock:
        _state["task"], _state["images"] = task_id, 0
    _check(("crash", "hang"), 0)


def image_written() -> None:
    """One more image of the current task is on disk."""
    if FAULT_ENV not in os.environ:
        return
    with _lock:
        _state["images"] += 1
        n = _state["images"]
    _check(("crash-after-images", "hang-after-images"), n)


def file_committed(moved: int) -> None:
    """`moved` files of the current task are in the dataset, its shard not yet."""
    if FAULT_ENV in os.environ:
        _check(("crash-in-commit",), moved)
