"""A run holds its output folder: a kernel lock (flock) on a file in `OUT/.locks/`, taken by the driver before any
work and dropped by the kernel when the driver ends, however it ends. Nothing a dead run leaves behind blocks the
next: the files stay (never unlinked, so two runs can never lock two different files of one name), only a live
holder's lock refuses.

A whole run takes `.locks/run` exclusively. A `--shard I/N` run takes it shared, and `.locks/shard<I>of<N>`
exclusively: the slices of one Slurm array render into one folder side by side, while a whole run and a slice,
or two runs of one slice, refuse each other. Each holder writes its pid and host into the file it holds
exclusively, for the refusal's message. A run given `wait_s` tries again every POLL_S seconds for that long before
it refuses (the first to find the lock free takes it; a dead holder's lock is free at once). Renderer processes
never hold it: the descriptor is not inherited
(Python opens files close-on-exec; pool workers are spawned), and Ray tasks run elsewhere.
"""

from __future__ import annotations

import fcntl
import json
import os
import socket
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

LOCKS_DIR = ".locks"
POLL_S = 1.0  # how often a waiting run tries the lock again


class OutputInUse(ValueError):
    """Another live run holds the output folder."""


def lock_path(out: Path, shard: tuple[int, int] | None = None) -> Path:
    return Path(out) / LOCKS_DIR / ("run" if shard is None else f"shard{shard[0]}of{shard[1]}")


def _holder(path: Path) -> str:
    try:
        h = json.loads(path.read_text())
        return f"pid {h['pid']} on host {h['host']}"
    except (OSError, ValueError, KeyError, TypeError):
        return "a run whose pid and host are not known yet"


def _live_slices(out: Path) -> list[str]:
    """The holders of the slice locks that are held now (a lock that can be taken has no live holder)."""
    found = []
    for path in sorted((Path(out) / LOCKS_DIR).glob("shard*of*")):
        with open(path, "a+") as f:
            try:
                fcntl.flock(f, fcntl.LOCK_SH | fcntl.LOCK_NB)
            except BlockingIOError:
                found.append(f"{_holder(path)} (--shard {path.name[5:].replace('of', '/')})")
    return found


def _take(path: Path, how: int, until: float = 0.0):
    """The open lock file, locked `how`; None if a live holder still has it at the monotonic time `until`."""
    f = open(path, "a+")  # never truncated before the lock is ours: the holder's pid and host stay readable
    while True:
        try:
            fcntl.flock(f, how | fcntl.LOCK_NB)
            return f
        except BlockingIOError:
            left = until - time.monotonic()
            if left <= 0:
                f.close()
                return None
            time.sleep(min(POLL_S, left))


def _refuse(out: Path, whom: str) -> OutputInUse:
    return OutputInUse(
        f"{out} is in use by another opdsynth run ({whom}): wait for it to end, or give another --out"
    )


def _write_holder(f) -> None:
    f.seek(0)
    f.truncate()
    f.write(json.dumps({"pid": os.getpid(), "host": socket.gethostname()}) + "\n")
    f.flush()


@contextmanager
def hold_output(out: Path, shard: tuple[int, int] | None = None, wait_s: float = 0.0) -> Iterator[None]:
    """Hold `out` for this run while inside; OutputInUse (one line naming the live holder) if a live run still holds
    it after `wait_s` seconds (0: at once)."""
    if wait_s < 0:
        raise ValueError(f"wait_s {wait_s}: need 0 or more seconds")
    out = Path(out)
    until = time.monotonic() + wait_s
    (out / LOCKS_DIR).mkdir(parents=True, exist_ok=True)
    whole = lock_path(out)
    held = []
    try:
        f = _take(whole, fcntl.LOCK_EX if shard is None else fcntl.LOCK_SH, until)
        if f is None:
            if shard is not None:
                raise _refuse(out, _holder(whole))
            slices = _live_slices(out)
            raise _refuse(out, "; ".join(slices) if slices else _holder(whole))
        held.append(f)
        if shard is None:
            _write_holder(f)
        else:
            mine = lock_path(out, shard)
            g = _take(mine, fcntl.LOCK_EX, until)
            if g is None:
                raise _refuse(out, f"{_holder(mine)}, --shard {shard[0]}/{shard[1]}")
            held.append(g)
            _write_holder(g)
        yield
    finally:
        for f in reversed(held):
            f.close()  # closing the last descriptor of the open file drops its lock
