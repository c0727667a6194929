"""Ctrl-C, SIGTERM and SIGKILL sent to a running `opdsynth render` with two renderer processes.

Ctrl-C (SIGINT to the whole process group, as a terminal sends it) and SIGTERM (to the render alone) end it with
one plain line, the complete count and the command that resumes, exit 130 or 143, no traceback from any process,
no process left and no half-written shard; the rerun then completes to the bytes of a clean run. SIGKILL of the
render leaves no renderer process behind for long. One object hangs (fault injection), so the render is surely
still running when the signal lands, with a worker mid-object.
"""

from __future__ import annotations

import json
import os
import re
import signal
import subprocess
import sys
import time
import uuid
from pathlib import Path

import pytest
from fixtures_procs import MARK, TINY, TINY_ARGS, clean_render, linked_objects, marked, wait_gone
from test_scale import tree_digest

pytestmark = [pytest.mark.render, pytest.mark.slow]  # three signalled runs and their reruns
OBJECTS = (20279, 7236, 47645, 40147)
HUNG = 40147  # hangs in the signalled runs: the others complete, and the render cannot end by itself


@pytest.fixture(scope="module")
def root(samples_root, tmp_path_factory) -> Path:
    return linked_objects(samples_root, OBJECTS, tmp_path_factory.mktemp("signal_root"))


@pytest.fixture(scope="module")
def reference(require_renderer, root, tmp_path_factory) -> Path:
    return clean_render(root, tmp_path_factory.mktemp("signal_ref"), TINY)


def _command(root: Path, out: Path) -> list[str]:
    cmd = ["render", "--data-root", str(root), "--objects", "all", "--out", str(out), "--workers", "2", *TINY_ARGS]
    return [sys.executable, "-m", "opdsynth_cli.main", *cmd]


def _start(cmd: list[str], mark: str, log: Path) -> subprocess.Popen:
    env = {**os.environ, MARK: mark, "OPDSYNTH_FAULT_INJECT": f"hang:{HUNG}"}
    with open(log, "w") as f:
        return subprocess.Popen(cmd, env=env, stdout=f, stderr=subprocess.STDOUT, start_new_session=True)


def _wait_for(moment: str, out: Path, mark: str, proc: subprocess.Popen) -> None:
    """'startup': the first renderer process exists (still starting); 'midway': every object but the hung one
    is complete (the hung one's worker is mid-object)."""
    deadline = time.monotonic() + 180
    while time.monotonic() < deadline and proc.poll() is None:
        if moment == "startup" and any(p != proc.pid for p in marked(mark)):
            return
        shards = {p.name for p in (out / "shards").glob("*.json")}
        if moment == "midway" and shards >= {f"{m}.json" for m in OBJECTS if m != HUNG}:
            return
        time.sleep(0.02)
    raise AssertionError(f"the render never reached {moment} (exit code {proc.poll()})")


def _check_shards(out: Path) -> int:
    """Every file in shards/ is a complete shard (no temporary left); how many."""
    files = list((out / "shards").iterdir()) if (out / "shards").is_dir() else []
    assert all(re.fullmatch(r"\d+\.json", p.name) for p in files), files
    for p in files:
        assert json.loads(p.read_text())["task_id"] == int(p.stem)
    return len(files)


@pytest.mark.timeout(400)
@pytest.mark.parametrize(
    "signame, moment",
    [("SIGINT", "midway"), ("SIGTERM", "midway"), ("SIGINT", "startup"), ("SIGTERM", "startup")],
)
def test_a_signal_stops_the_render_with_one_line_and_it_resumes(reference, root, tmp_path, signame, moment):
    out, log, mark = tmp_path / "out", tmp_path / "log.txt", uuid.uuid4().hex
    cmd = _command(root, out)
    proc = _start(cmd, mark, log)
    try:
        _wait_for(moment, out, mark, proc)
        if signame == "SIGINT":
            os.killpg(proc.pid, signal.SIGINT)  # what Ctrl-C in a terminal does: the whole foreground group
        else:
            os.kill(proc.pid, signal.SIGTERM)  # what `kill PID` does: the render alone
        rc = proc.wait(timeout=60)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
    text = log.read_text()
    assert rc == (130 if signame == "SIGINT" else 143), text
    assert "Traceback" not in text, text
    found = re.search(r"stopped by (Ctrl-C|SIGTERM): (\d+) tasks complete in (.+); resume with: (.+)$", text, re.M)
    assert found, text
    assert found.group(3) == str(out) and found.group(4) == "opdsynth " + " ".join(cmd[3:]), found.group(0)
    assert not wait_gone(mark, 15), "processes of the render outlived it"
    assert int(found.group(2)) == _check_shards(out)
    if moment == "midway":
        assert int(found.group(2)) == len(OBJECTS) - 1
    rerun = subprocess.run(cmd, capture_output=True, text=True, timeout=300)  # no fault this time
    assert rerun.returncode == 0, rerun.stderr
    assert tree_digest(out) == tree_digest(reference)


@pytest.mark.timeout(300)
@pytest.mark.parametrize("moment", ["startup", "midway"])
def test_sigkill_of_the_render_leaves_no_renderer_behind(require_renderer, root, tmp_path, moment):
    out, mark = tmp_path / "out", uuid.uuid4().hex
    proc = _start(_command(root, out), mark, tmp_path / "log.txt")
    try:
        _wait_for(moment, out, mark, proc)
        # the render and at least one renderer process: polled, since the first child seen may be a short-lived one
        # and the pool's renderers follow it within moments
        deadline = time.monotonic() + 60
        while len(marked(mark)) < 2 and time.monotonic() < deadline and proc.poll() is None:
            time.sleep(0.02)
        assert len(marked(mark)) >= 2, marked(mark)
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait(timeout=30)
        left = wait_gone(mark, 10)
        assert not left, f"processes outlived the killed render: {left}"
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
        for pid in marked(mark):
            os.kill(pid, signal.SIGKILL)
    _check_shards(out)
