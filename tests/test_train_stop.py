"""`opdsynth train` stopped from outside (issue 15): a data loader worker killed with SIGKILL, or Ctrl-C (SIGINT
to the process group, as a terminal sends it). Each ends the run with one plain line on stderr that names
the kept checkpoint and `--resume`, no traceback and no hang; the checkpoint it names loads."""

from __future__ import annotations

import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import torch
from fixtures_dataset import write_fixture_dataset

REPO = Path(__file__).resolve().parents[1]
try:
    import opdsynth_cli  # noqa: F401

    CLI = "opdsynth_cli.main"
except ImportError:  # not installed yet: the same modules from the source tree
    CLI = "cli.main"


@pytest.fixture(scope="module")
def data_dir(tmp_path_factory):
    return write_fixture_dataset(tmp_path_factory.mktemp("stop"), size=64, views=2, models={"train": (101,)})


def _start(data_dir: Path, run: Path) -> tuple[subprocess.Popen, Path, Path]:
    """A long, tiny one-stage run with one loader worker and a checkpoint every step, in its own session."""
    stdout, stderr = run.parent / f"{run.name}.out", run.parent / f"{run.name}.err"
    cmd = [sys.executable, "-m", CLI, "train", "--data", data_dir, "--out", run, "--steps", 1000]
    cmd += ["--stages", 1, "--backbone", "resnet18", "--fpn-channels", 32, "--mask-head-channels", "32,32"]
    cmd += ["--representation-size", 64, "--box-batch-size", 16, "--num-workers", 1, "--checkpoint-every", 1]
    cmd += ["--device", "cpu", "--log-every", 1]
    with stdout.open("w") as out, stderr.open("w") as err:
        proc = subprocess.Popen(
            [str(c) for c in cmd], cwd=REPO, stdout=out, stderr=err, start_new_session=True, text=True
        )
    return proc, stdout, stderr


def _children(pid: int) -> list[int]:
    found = []
    for task in Path(f"/proc/{pid}/task").iterdir():
        try:
            found += [int(c) for c in (task / "children").read_text().split()]
        except OSError:
            continue
    return found


def _wait_for_steps(proc: subprocess.Popen, run: Path, steps: int, seconds: float = 240.0) -> None:
    """Until log.csv has `steps` rows (so a checkpoint was written); the run must still be going."""
    deadline = time.monotonic() + seconds
    log = run / "log.csv"
    while time.monotonic() < deadline:
        assert proc.poll() is None, f"train ended early with {proc.returncode}"
        if log.is_file() and log.read_text().count("\n") > steps:
            return
        time.sleep(0.2)
    pytest.fail(f"no {steps} steps in {seconds:.0f} s")


def _end(proc: subprocess.Popen, stdout: Path, stderr: Path) -> tuple[int, str, str]:
    try:
        code = proc.wait(timeout=120)
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, signal.SIGKILL)
        pytest.fail("train hung after the signal")
    return code, stdout.read_text(), stderr.read_text()


def _kept_checkpoint(line: str, run: Path) -> int:
    match = re.search(
        r"the last checkpoint \(step (\d+)\) is kept: (\S+); rerun with --resume (\S+) to continue", line
    )
    assert match, line
    assert Path(match[2]) == run / "checkpoint.pt" and match[2] == match[3]
    ckpt = torch.load(run / "checkpoint.pt", map_location="cpu", weights_only=True)
    assert ckpt["step"] == int(match[1]) >= 1
    return int(match[1])


@pytest.mark.slow
@pytest.mark.timeout(400)
def test_a_killed_loader_worker_ends_the_run_with_one_line(data_dir, tmp_path):
    run = tmp_path / "run"
    proc, stdout, stderr = _start(data_dir, run)
    try:
        _wait_for_steps(proc, run, 2)
        workers = _children(proc.pid)
        assert workers, "no loader worker process"
        os.kill(workers[0], signal.SIGKILL)
        code, out, err = _end(proc, stdout, stderr)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
    assert code == 1, out[-2000:] + err
    assert "Traceback" not in out + err
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    assert lines[0].startswith("error: stopped after step ")
    # torch words it as the signal that killed the worker, or (when the loader sees the pipe close first) as a
    # worker that exited unexpectedly; either names its pid
    worded = (f"DataLoader worker (pid {workers[0]}) is killed by signal", f"DataLoader worker (pid(s) {workers[0]}) exited unexpectedly")  # fmt: skip
    assert any(w in lines[0] for w in worded), lines[0]
    _kept_checkpoint(lines[0], run)


@pytest.mark.slow
@pytest.mark.timeout(400)
def test_ctrl_c_keeps_the_checkpoint_and_exits_130(data_dir, tmp_path):
    run = tmp_path / "run"
    proc, stdout, stderr = _start(data_dir, run)
    try:
        _wait_for_steps(proc, run, 2)
        os.killpg(proc.pid, signal.SIGINT)  # the main process and its loader worker, as a terminal does
        code, out, err = _end(proc, stdout, stderr)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
    assert code == 130, out[-2000:] + err
    assert "Traceback" not in out + err
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("interrupted: stopped after step "), err
    assert "(Ctrl-C)" in lines[0]
    _kept_checkpoint(lines[0], run)


class _Worker:
    def __init__(self, pid: int, exitcode: int | None) -> None:
        self.pid, self.exitcode = pid, exitcode

    def join(self, timeout: float) -> None:
        pass


class _Batches:
    def __init__(self, *workers: _Worker) -> None:
        self._workers = list(workers)


def test_a_broken_handover_from_a_dead_worker_is_named_as_torch_names_a_dead_worker():
    from opdsynth.learn.train import _WORKER_DIED, _dead_worker_error

    died = _dead_worker_error(_Batches(_Worker(11, None), _Worker(12, -9)), ConnectionResetError("reset by peer"))
    assert isinstance(died, RuntimeError) and str(died).startswith(_WORKER_DIED)
    assert "(pid(s) 12) exited unexpectedly (reset by peer)" in str(died)
    # torch's own line is kept, and an error with every worker alive (a bad image) stays the error it is
    assert (
        _dead_worker_error(_Batches(_Worker(12, -9)), RuntimeError("DataLoader worker (pid 12) is killed")) is None
    )
    assert _dead_worker_error(_Batches(_Worker(11, None)), FileNotFoundError("x.png")) is None
    assert _dead_worker_error(object(), EOFError()) is None  # num_workers 0: no worker processes
