"""Renderer and merge processes SIGKILLed from outside, at random moments of a seeded schedule.

The render runs in this process (run_dataset, two workers) while a thread kills its pool processes: some in the
first second of their life (starting, warming up), the others wherever they are (rendering, writing, sending a
result, idle). Each run must end within a bound, and every object that succeeded must be byte-identical to a
clean run. `retries` is raised for these runs (RunConfig.retries, default 1) so that an object outlives the
several deaths it may suffer; with the default an object killed twice is reported, which is the crash test's
business (test_scale.py). The streamed merge's processes are killed too: the merge fails, leaving the split
files as they were, and they die with their parent.
"""

from __future__ import annotations

import json
import os
import random
import shutil
import signal
import subprocess
import sys
import threading
import time
import uuid
from pathlib import Path

import pytest
from fixtures_procs import (
    MARK,
    TINY,
    age_s,
    clean_render,
    kill_child,
    linked_objects,
    marked,
    pool_children,
    wait_gone,
)
from test_scale import tree_digest

from opdsynth.batch.runner import ObjectsJob, RunConfig, run_dataset
from opdsynth.dataset.writer import merge_shards

pytestmark = [pytest.mark.render, pytest.mark.slow]  # a seeded stress run: minutes
OBJECTS = (20279, 7236, 47645)
SEED = 15
RUNS, MAX_RUNS, KILLS, KILLS_PER_RUN = 4, 10, 24, 9  # runs go on until KILLS landed
RETRIES = 30  # an object is attempted up to 31 times: far more deaths than one run's schedule can deal it
RUN_BOUND_S = 150.0  # a run of three tiny objects takes 10-30 s on two busy cores, kills included
YOUNG_S = 1.0


@pytest.fixture(scope="module")
def root(samples_root, tmp_path_factory) -> Path:
    return linked_objects(samples_root, OBJECTS, tmp_path_factory.mktemp("kill_root"))


@pytest.fixture(scope="module")
def reference(require_renderer, root, tmp_path_factory) -> Path:
    return clean_render(root, tmp_path_factory.mktemp("kill_ref"), TINY)


class Killer(threading.Thread):
    """Works through `plan`, (delay s, 'young' | 'any'): after each delay, SIGKILL a pool process of this one,
    for 'young' one that started less than YOUNG_S ago (waiting up to 5 s for one to appear)."""

    def __init__(self, plan: list[tuple[float, str]], rng: random.Random):
        super().__init__(daemon=True)
        self.plan, self.rng = plan, rng
        self.done = threading.Event()
        self.kills: list[tuple[str, float]] = []  # (kind, age of the process when killed)

    def run(self) -> None:
        me = os.getpid()
        for delay, kind in self.plan:
            if self.done.wait(delay):
                return
            deadline = time.monotonic() + 5
            while not self.done.is_set() and time.monotonic() < deadline:
                ages = {p: age_s(p) for p in pool_children(me)}
                fit = sorted(p for p, a in ages.items() if a is not None and (kind == "any" or a < YOUNG_S))
                if fit:
                    pid = self.rng.choice(fit)
                    if kill_child(pid, me):
                        self.kills.append((kind, ages[pid]))
                        break
                time.sleep(0.01)


def _object_files(root: Path, model_id: int) -> dict[str, bytes]:
    """An object's shard and every image and depth map it names."""
    shard_path = root / "shards" / f"{model_id}.json"
    shard = json.loads(shard_path.read_text())
    files = {shard_path.relative_to(root).as_posix(): shard_path.read_bytes()}
    for img in shard["images"]:
        for p in (root / shard["split"] / img["file_name"], root / "depth" / img["depth_file_name"]):
            files[p.relative_to(root).as_posix()] = p.read_bytes()
    return files


@pytest.mark.timeout(600)
def test_seeded_kills_of_renderer_processes_never_hang_and_never_change_a_byte(reference, root, tmp_path):
    rng = random.Random(SEED)
    kills: list[tuple[str, float]] = []
    run = 0
    while run < RUNS or (len(kills) < KILLS and run < MAX_RUNS):
        # the first kill lands in the prestarted workers' first second, then 'any' and 'young' alternate
        plan = [(rng.uniform(0.0, 0.4), "young")]
        plan += [(rng.uniform(0.1, 1.5), "young" if k % 2 == 0 else "any") for k in range(1, KILLS_PER_RUN)]
        killer = Killer(plan, random.Random(rng.random()))
        out = tmp_path / f"run{run}"
        cfg = RunConfig(out=out, job=ObjectsJob(TINY), data_root=root, objects="all", workers=2, retries=RETRIES)
        t0 = time.monotonic()
        killer.start()
        try:
            rep = run_dataset(cfg)
        finally:
            killer.done.set()
            killer.join()
        elapsed = time.monotonic() - t0
        kills += killer.kills
        print(f"run {run}: {elapsed:.1f} s, {len(killer.kills)} kills, {rep.failed}")
        assert elapsed < RUN_BOUND_S, f"run {run} took {elapsed:.0f} s with {len(killer.kills)} kills"
        assert not pool_children(os.getpid()), "the pool was closed"
        ok = [r.task_id for r in rep.results if r.ok]
        assert ok, [r.error for r in rep.results]
        assert all("died" in r.error for r in rep.results if not r.ok), [r.error for r in rep.results]
        for m in ok:
            assert _object_files(out, m) == _object_files(reference, m), f"run {run}: object {m} differs"
        if len(ok) == len(OBJECTS):
            assert tree_digest(out) == tree_digest(reference), f"run {run}: the dataset differs"
        run += 1
    young = [a for kind, a in kills if kind == "young"]
    print(f"{len(kills)} kills, {len(young)} of them in a process's first {YOUNG_S} s")
    assert len(kills) >= KILLS and len(young) >= 4, kills
    assert all(a < YOUNG_S + 0.1 for a in young), young


def _with_blocking_shard(reference: Path, out: Path) -> Path:
    """A copy of the reference dataset with one more 'shard' that is a FIFO: reading it blocks until killed.
    Sorted last, it is in the second merge process's slice, which is then surely mid-merge."""
    shutil.copytree(reference, out)
    fifo = out / "shards" / "99999.json"
    os.mkfifo(fifo)
    return fifo


def _wait_for(path: Path, timeout_s: float = 120) -> None:
    deadline = time.monotonic() + timeout_s
    while not path.exists():
        assert time.monotonic() < deadline, f"{path} never appeared"
        time.sleep(0.02)


@pytest.mark.timeout(300)
def test_a_killed_merge_process_fails_the_merge_and_leaves_the_split_files(reference, tmp_path):
    out = tmp_path / "merge"
    fifo = _with_blocking_shard(reference, out)
    before = tree_digest(out)
    spill_dir = out / f".merge.{os.getpid()}"

    def kill_when_spilling() -> None:
        _wait_for(spill_dir / "train.1")  # the second process has begun its slice: it is stuck on the FIFO
        time.sleep(0.2)
        for pid in pool_children(os.getpid()):
            kill_child(pid, os.getpid())

    killer = threading.Thread(target=kill_when_spilling, daemon=True)
    killer.start()
    with pytest.raises(RuntimeError, match=r"a merge process died \(exit code -9\) on shards .*opdsynth merge"):
        merge_shards(out, workers=2)
    killer.join()
    fifo.unlink()
    assert tree_digest(out) == before, "the split files are as they were"
    assert not spill_dir.exists() and not list((out / "annotations").glob(".*"))
    assert not pool_children(os.getpid())


@pytest.mark.timeout(300)
def test_merge_processes_die_with_their_parent(reference, tmp_path):
    out = tmp_path / "merge"
    _with_blocking_shard(reference, out)
    mark = uuid.uuid4().hex
    code = f"from opdsynth.dataset.writer import merge_shards; merge_shards({str(out)!r}, workers=2)"
    proc = subprocess.Popen([sys.executable, "-c", code], env={**os.environ, MARK: mark}, start_new_session=True)
    try:
        _wait_for(out / f".merge.{proc.pid}" / "train.1")
        assert len(marked(mark)) >= 2
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait(timeout=30)
        left = wait_gone(mark, 10)
        assert not left, f"merge processes outlived their parent: {left}"
    finally:
        for pid in marked(mark):
            os.kill(pid, signal.SIGKILL)
