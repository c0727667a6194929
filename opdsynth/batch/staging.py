"""A task's files reach the dataset only through its commit, for objects and scenes alike.

A task renders into its own staging folder, `.tmp/<task id>.<pid>.<host>/` (a dataset-shaped tree: split folders,
depth/, depth_exact/, obj_info/), and returns its shard. `commit` then
1. writes a journal beside the staging folder (`<staging>.commit.json`: the task, its content hash, its files),
2. moves the files into place,
3. writes the shard (atomically: its presence marks the task complete), then drops the journal.
A process killed at any moment leaves its staging folder, or a journal whose files no shard lists yet: `undo`
removes those files (unless the task's shard under the same content hash exists: then they are its files, the
same bytes any attempt writes), `remove_leftovers` does so for one dead attempt, `clean_tmp` for every attempt of
a run's tasks (at the start of a run and at its end). So the dataset never holds a file that no shard lists.
"""

from __future__ import annotations

import json
import os
import shutil
import socket
from collections.abc import Iterable
from pathlib import Path

from opdsynth import faults
from opdsynth.dataset.runs import read_shard_or_none
from opdsynth.dataset.writer import DatasetPaths, atomic_write_json

JOURNAL_SUFFIX = ".commit.json"


def stage_folder(out_root: Path | str, task_id: int, pid: int | None = None) -> Path:
    """The staging folder of one attempt of a task: by task, process and host (Ray's nodes share the folder)."""
    name = f"{task_id}.{os.getpid() if pid is None else pid}.{socket.gethostname()}"
    return DatasetPaths(Path(out_root)).tmp_dir / name


def _journal(stage: Path) -> Path:
    return stage.with_name(stage.name + JOURNAL_SUFFIX)


def staged_files(stage: Path) -> list[str]:
    """The files of a staging folder, relative to it (as they go into the dataset), sorted."""
    return sorted(p.relative_to(stage).as_posix() for p in stage.rglob("*") if p.is_file())


def commit(out_root: Path | str, task_id: int, stage: Path, shard: dict, owned: Iterable[Path]) -> None:
    """Move a task's staged files into the dataset, then write its shard. `owned`: the files the shard stands
    for (the task's `owned_files`), which must be exactly the staged ones."""
    root = Path(out_root)
    files = staged_files(stage)
    staged, listed = {root / f for f in files}, set(owned)
    if staged != listed:  # a task that stages a file its shard does not list (or the reverse) is a bug
        raise RuntimeError(
            f"task {task_id}: staged files and its shard differ: not listed {sorted(map(str, staged - listed))[:3]}, "
            f"not staged {sorted(map(str, listed - staged))[:3]}"
        )
    journal = _journal(stage)
    atomic_write_json(journal, {"task_id": task_id, "content_hash": shard["content_hash"], "files": files})
    try:
        for i, rel in enumerate(files, 1):
            dst = root / rel
            dst.parent.mkdir(parents=True, exist_ok=True)
            os.replace(stage / rel, dst)
            faults.file_committed(i)
        atomic_write_json(DatasetPaths(root).shard(task_id), shard)
    except BaseException:
        undo(root, journal)  # a full disk, Ctrl-C: none of it stays
        raise
    journal.unlink()
    shutil.rmtree(stage, ignore_errors=True)


def undo(root: Path, journal: Path) -> None:
    """Remove the files an interrupted commit moved into place, unless its shard was written after all."""
    try:
        entry = json.loads(journal.read_text())
    except (OSError, ValueError):
        entry = None  # written atomically: no journal, no file moved
    if entry is not None:
        shard = read_shard_or_none(root, entry["task_id"])
        if shard is None or shard.get("content_hash") != entry["content_hash"]:
            for rel in entry["files"]:
                (root / rel).unlink(missing_ok=True)
    journal.unlink(missing_ok=True)


def _task_of(name: str) -> int | None:
    head = name.lstrip(".").split(".", 1)[0]
    return int(head) if head.isdigit() else None


def remove_leftovers(out_root: Path | str, task_id: int, pid: int) -> None:
    """What one attempt (process `pid` on this host) stopped mid-task leaves: its staging folder, its journal's
    files, the temporaries of its atomic writes (atomic_write_text's names)."""
    root = Path(out_root)
    stage = stage_folder(root, task_id, pid)
    undo(root, _journal(stage))
    _remove(stage)
    journal = _journal(stage)
    journal.with_name(f".{journal.name}.{pid}.tmp").unlink(missing_ok=True)
    shard = DatasetPaths(root).shard(task_id)
    shard.with_name(f".{shard.name}.{pid}.tmp").unlink(missing_ok=True)


def clean_tmp(out_root: Path | str, task_ids: set[int] | None = None) -> None:
    """What every earlier attempt of these tasks (None: of any task) left: journals undone first, then staging
    folders and temporaries; `.tmp` itself goes once empty. The caller holds the output folder (batch/lock.py)."""
    paths = DatasetPaths(Path(out_root))
    mine = (lambda name: True) if task_ids is None else (lambda name: _task_of(name) in task_ids)
    if paths.tmp_dir.is_dir():
        entries = sorted(paths.tmp_dir.iterdir())
        for p in entries:
            if p.name.endswith(JOURNAL_SUFFIX) and mine(p.name):
                undo(paths.root, p)
        for p in entries:
            if mine(p.name):
                _remove(p)
        try:
            paths.tmp_dir.rmdir()
        except OSError:
            pass  # not empty: another slice's attempts (a --shard run), left to it
    if paths.shards_dir.is_dir():
        for p in paths.shards_dir.glob(".*.tmp"):
            if mine(p.name):
                p.unlink(missing_ok=True)


def _remove(p: Path) -> None:
    if p.is_dir() and not p.is_symlink():
        shutil.rmtree(p, ignore_errors=True)
    else:
        p.unlink(missing_ok=True)
