"""The batch layer owns what a task writes (batch/staging.py, batch/lock.py): a task killed at any moment leaves
nothing in the dataset that its shard does not list, the next run removes what it left, validate names a stray
file, and a run holds its output folder against a second live run (a kernel lock: a dead holder never blocks)."""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest

from opdsynth.batch.lock import OutputInUse, hold_output, lock_path
from opdsynth.batch.staging import commit, stage_folder
from opdsynth.dataset.runs import shard_listed_files
from opdsynth.dataset.validate import validate_dataset
from opdsynth.dataset.writer import DatasetPaths, shard_files

SCENE_ARGS = ["--scenes", "2", "--views", "2", "--size", "64", "--workers", "0"]
SCENE_IDS = (1000000, 1000001)
DATASET_FOLDERS = ("train", "valid", "test", "depth", "depth_exact", "obj_info")


def _render(root: Path, out: Path, *args: str, fault: str | None = None, mark: Path | None = None):
    cmd = [sys.executable, "-m", "opdsynth_cli.main", "render", "--data-root", str(root), "--objects", "all"]
    env = {k: v for k, v in os.environ.items() if not k.startswith("OPDSYNTH_FAULT")}
    if fault:
        env["OPDSYNTH_FAULT_INJECT"] = fault
    if mark:
        env["OPDSYNTH_FAULT_MARK"] = str(mark)
    return subprocess.run([*cmd, "--out", str(out), *args], env=env, capture_output=True, text=True, timeout=300)


def _dataset_files(out: Path) -> set[Path]:
    return {p for f in DATASET_FOLDERS if (out / f).is_dir() for p in (out / f).iterdir()}


def _shard_owned(out: Path) -> set[Path]:
    """Every file the present shards stand for (a scene's obj_info part included)."""
    owned = set()
    for path in shard_files(DatasetPaths(out)):
        shard = json.loads(path.read_text())
        owned |= set(shard_listed_files(out, shard))
        if (out / "obj_info").is_dir():
            owned.add(out / "obj_info" / f"{shard['task_id']}.json")
    return owned


@pytest.fixture(scope="module")
def scene_root(samples_root, tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("staging_root")
    for m in (20279, 7236, 47645, 40147):
        (root / str(m)).symlink_to(samples_root / str(m), target_is_directory=True)
    return root


@pytest.mark.slow
@pytest.mark.render
@pytest.mark.parametrize("fault", ["crash-after-images:1000001:2", "crash-in-commit:1000001:3"])
def test_a_killed_scene_leaves_nothing_its_shard_does_not_list(require_renderer, scene_root, tmp_path, fault):
    """SIGKILL of the render (its only process, --workers 0) while the second scene writes its images, or while
    its files move into place; then a rerun with other settings (the issue's steps)."""
    out, mark = tmp_path / "out", tmp_path / "mark"
    killed = _render(scene_root, out, *SCENE_ARGS, fault=fault, mark=mark)
    assert killed.returncode == -signal.SIGKILL, killed.stderr[-2000:]
    assert len(list(mark.iterdir())) == 1  # the fault fired, once
    assert [p.stem for p in shard_files(DatasetPaths(out))] == ["1000000"]
    files = _dataset_files(out)
    assert any(p.name.startswith("1000000-") for p in files)  # the first scene is in place
    if fault.startswith("crash-in-commit"):
        assert sum(p.name.startswith("1000001-") for p in files) == 3  # moved before the kill, listed by no shard
        assert list((out / ".tmp").glob("*.commit.json"))
    else:
        assert files == _shard_owned(out)  # the killed scene's images are only in its staging folder
    rerun = _render(scene_root, out, *SCENE_ARGS, "--views", "3")
    assert rerun.returncode == 0, rerun.stderr[-2000:]
    assert _dataset_files(out) == _shard_owned(out)
    assert not (out / ".tmp").exists()
    ok, problems = validate_dataset(out)
    assert ok, problems[:5]
    assert [p.stem for p in shard_files(DatasetPaths(out))] == [str(i) for i in SCENE_IDS]


def test_validate_names_a_stray_image_and_depth_file(tmp_path):
    from fixtures_dataset import write_fixture_dataset

    out = write_fixture_dataset(tmp_path / "d", size=32, views=1)
    assert validate_dataset(out) == (True, [])
    stray = [out / "test" / "999-0-0.png", out / "depth" / "999-0-0_d.png"]
    for p in stray:
        p.parent.mkdir(exist_ok=True)
        p.write_bytes(b"")
    ok, problems = validate_dataset(out)
    assert not ok
    assert problems == [f"{p}: no annotation file lists it (a stray file: delete it)" for p in stray]


def test_commit_refuses_a_staged_file_that_its_shard_does_not_list(tmp_path):
    out = tmp_path / "out"
    stage = stage_folder(out, 7)
    (stage / "train").mkdir(parents=True)
    (stage / "train" / "7-0-0.png").write_bytes(b"x")
    (stage / "train" / "8-0-0.png").write_bytes(b"y")
    shard = {"split": "train", "content_hash": "h", "images": [{"file_name": "7-0-0.png", "depth_file_name": "x"}]}
    with pytest.raises(RuntimeError, match="8-0-0.png"):
        commit(out, 7, stage, shard, shard_listed_files(out, shard))
    assert not (out / "train").exists() and not (out / "shards").exists()


HOLDER = """
import sys, time
from pathlib import Path
from opdsynth.batch.lock import hold_output
shard = None if sys.argv[2] == "-" else tuple(int(v) for v in sys.argv[2].split("/"))
with hold_output(Path(sys.argv[1]), shard):
    print("held", flush=True)
    time.sleep(600)
"""


def _holder(out: Path, shard: str = "-") -> subprocess.Popen:
    p = subprocess.Popen([sys.executable, "-c", HOLDER, str(out), shard], stdout=subprocess.PIPE, text=True)
    assert p.stdout.readline() == "held\n"
    return p


def _stop(p: subprocess.Popen) -> None:
    p.kill()
    p.wait()


def test_a_second_run_into_a_held_folder_is_refused_before_any_work(tmp_path):
    out = tmp_path / "out"
    holder = _holder(out)
    try:
        cmd = [sys.executable, "-m", "opdsynth_cli.main", "render", "--objects", "demo", "--out", str(out)]
        r = subprocess.run(cmd, capture_output=True, text=True, timeout=120)
        assert r.returncode == 2, r.stderr
        lines = r.stderr.strip().splitlines()
        want = f"error: {out} is in use by another opdsynth run (pid {holder.pid} on host {socket.gethostname()})"
        assert len(lines) == 1 and lines[0].startswith(want), lines
        assert sorted(p.name for p in out.iterdir()) == [".locks"]  # no demo asset was made, nothing rendered
        with pytest.raises(OutputInUse, match=f"pid {holder.pid}"):  # a slice of it too
            with hold_output(out, (0, 2)):
                pass
    finally:
        _stop(holder)


def test_slices_run_side_by_side_and_refuse_a_whole_run(tmp_path):
    out = tmp_path / "out"
    first = _holder(out, "0/2")
    try:
        with hold_output(out, (1, 2)):  # the other slice: beside it
            with pytest.raises(OutputInUse, match=rf"pid {first.pid} on host .* \(--shard 0/2\)"):
                with hold_output(out):
                    pass
        with pytest.raises(OutputInUse, match=f"pid {first.pid}"):  # the same slice: refused
            with hold_output(out, (0, 2)):
                pass
    finally:
        _stop(first)


def test_a_dead_holders_lock_does_not_block(tmp_path):
    out = tmp_path / "out"
    holder = _holder(out)
    holder.send_signal(signal.SIGKILL)  # no cleanup at all: the file stays, the kernel drops the lock
    holder.wait()
    assert f'"pid": {holder.pid}' in lock_path(out).read_text()
    t0 = time.monotonic()
    with hold_output(out):
        assert json.loads(lock_path(out).read_text())["pid"] == os.getpid()
    assert time.monotonic() - t0 < 5


def test_a_waiting_run_takes_the_folder_once_its_holder_ends(tmp_path, monkeypatch):
    from opdsynth.batch import lock

    out = tmp_path / "out"
    holder = _holder(out)
    naps = []

    def nap(seconds):  # the waiter found the folder held and sleeps: its holder ends now
        naps.append(seconds)
        _stop(holder)

    monkeypatch.setattr(lock.time, "sleep", nap)
    try:
        with hold_output(out, wait_s=600):
            assert json.loads(lock_path(out).read_text())["pid"] == os.getpid()
    finally:
        _stop(holder)
    assert naps and naps[0] <= lock.POLL_S  # it waited (at least one try failed), then took the folder


def test_a_wait_that_runs_out_is_refused_naming_the_holder(tmp_path, monkeypatch):
    from opdsynth.batch import lock

    out = tmp_path / "out"
    holder = _holder(out)
    naps = []
    monkeypatch.setattr(lock.time, "sleep", lambda s: naps.append(s))
    clock = iter(range(0, 10_000, 1))  # a second passes per look at the clock
    monkeypatch.setattr(lock.time, "monotonic", lambda: float(next(clock)))
    try:
        with pytest.raises(OutputInUse, match=f"pid {holder.pid}"):
            with hold_output(out, wait_s=3):
                pass
        with pytest.raises(OutputInUse, match=f"pid {holder.pid}"):  # a slice waits the same way
            with hold_output(out, (0, 2), wait_s=2):
                pass
    finally:
        _stop(holder)
    assert naps and all(s <= lock.POLL_S for s in naps)
    with pytest.raises(ValueError, match="wait_s -1"):
        with hold_output(out, wait_s=-1):
            pass


def test_render_wait_option_is_checked_and_recorded():
    from opdsynth.batch.config import RunConfig

    with pytest.raises(ValueError, match="wait -2"):
        RunConfig(out=Path("x"), wait_s=-2)
    cmd = ["render", "--objects", "demo", "--out", "unused", "--wait", "-2"]
    r = subprocess.run(
        [sys.executable, "-m", "opdsynth_cli.main", *cmd],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert r.returncode == 2 and "wait -2" in r.stderr and not Path("unused").exists(), r.stderr
