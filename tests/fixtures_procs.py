"""Processes seen from /proc, for the signal and kill tests: which are alive, whose children, marked how.

A test marks a command with an environment variable (MARK=<unique value>): every process it starts inherits it,
so after the command ends `marked(value)` finds whatever it left behind, re-parented or not. Kills go through a
pidfd, which names one process for good: a pid that was freed and reused in the meantime is never signalled.
"""

from __future__ import annotations

import os
import signal
import time
from pathlib import Path

from opdsynth.render.plan import RenderConfig

MARK = "OPDSYNTH_TEST_MARK"
# the tiny render of the signal and kill tests (their references and their interrupted runs), as a config and as
# the CLI's flags, the flags made from the config
TINY = RenderConfig(views=1, random_states=1, backgrounds_per_image=1, size=64)
TINY_ARGS = [
    a
    for field in ("views", "random_states", "backgrounds_per_image", "size")
    for a in ("--" + field.replace("_", "-"), str(getattr(TINY, field)))
]


def _stat(pid: int) -> tuple[str, int] | None:
    """(state, ppid) of a process, None once it is gone."""
    try:
        text = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return None
    fields = text[text.rindex(")") + 2 :].split()  # the name, in brackets, may hold spaces
    return fields[0], int(fields[1])


def _cmdline(pid: int) -> str:
    try:
        return Path(f"/proc/{pid}/cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace")
    except OSError:
        return ""


def _pids() -> list[int]:
    return [int(p.name) for p in Path("/proc").iterdir() if p.name.isdigit()]


def alive(pid: int) -> bool:
    st = _stat(pid)
    return st is not None and st[0] not in ("Z", "X")


def marked(value: str) -> list[int]:
    """Live processes whose environment holds MARK=value."""
    needle = f"{MARK}={value}".encode()
    found = []
    for pid in _pids():
        try:
            env = Path(f"/proc/{pid}/environ").read_bytes()
        except OSError:
            continue
        if needle in env.split(b"\0") and alive(pid):
            found.append(pid)
    return found


def wait_gone(value: str, timeout_s: float) -> list[int]:
    """Wait until no process marked `value` is alive; those still alive after `timeout_s` (empty: all gone)."""
    deadline = time.monotonic() + timeout_s
    while (left := marked(value)) and time.monotonic() < deadline:
        time.sleep(0.1)
    return left


def pool_children(parent: int) -> list[int]:
    """Live multiprocessing children of `parent` that run a task (not its resource tracker)."""
    out = []
    for pid in _pids():
        st = _stat(pid)
        if st is None or st[1] != parent or st[0] in ("Z", "X"):
            continue
        cmd = _cmdline(pid)
        if "spawn_main" in cmd and "resource_tracker" not in cmd:
            out.append(pid)
    return out


def kill_child(pid: int, parent: int) -> bool:
    """SIGKILL `pid` if it is still a pool child of `parent`; True if the signal was sent."""
    try:
        fd = os.pidfd_open(pid)
    except (ProcessLookupError, OSError):
        return False
    try:
        if pid not in pool_children(parent):  # the pidfd pins the process: checked after it is opened
            return False
        signal.pidfd_send_signal(fd, signal.SIGKILL)
        return True
    except ProcessLookupError:
        return False
    finally:
        os.close(fd)


def age_s(pid: int) -> float | None:
    """Seconds since the process started (from /proc: its start time and the uptime), None once it is gone."""
    try:
        text = Path(f"/proc/{pid}/stat").read_text()
        uptime = float(Path("/proc/uptime").read_text().split()[0])
    except OSError:
        return None
    start_ticks = int(text[text.rindex(")") + 2 :].split()[19])  # field 22, starttime
    return uptime - start_ticks / os.sysconf("SC_CLK_TCK")


def linked_objects(samples_root: Path, model_ids, root: Path) -> Path:
    """A data root of symlinks to some of the samples (the tests' object folders stay read-only)."""
    for m in model_ids:
        (root / str(m)).symlink_to(samples_root / str(m), target_is_directory=True)
    return root


def clean_render(root: Path, out: Path, render) -> Path:
    """A render in this process, nothing killed: what the tests compare their interrupted runs with."""
    from opdsynth.batch.runner import ObjectsJob, RunConfig, run_dataset

    assert not run_dataset(
        RunConfig(out=out, job=ObjectsJob(render), data_root=root, objects="all", workers=0)
    ).failed
    return out
