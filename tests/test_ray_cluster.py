"""A real two-node Ray cluster on this machine (`ray start --head`, `ray start --address`, as the README shows):
render with `--executor ray --ray-address`, SIGKILL the second node (its raylet and every process under it) while
it renders, and the job still finishes, its lost task retried on the head node, with the same bytes as a local run.
The second node's workers hang once they have written an image (OPDSYNTH_FAULT_INJECT in that node's environment,
which its workers inherit; the head's workers have none), and say so in a mark file: the kill lands mid-object
without racing the render.

The raylet alone is not enough to lose a task: a worker whose raylet died finishes the object it holds and its
result still reaches the driver (seen here: 2 s after the kill); a machine that goes away takes its workers too."""

from __future__ import annotations

import json
import os
import secrets
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

import pytest
from test_scale import SMALL_ARGS, reference, small_root, tree_digest  # noqa: F401 - fixtures used by name

pytestmark = [pytest.mark.render, pytest.mark.slow]  # a real two-node cluster: minutes to start
STORE_BYTES = 100_000_000  # the tasks pass only small records: no need for Ray's default 30 % of memory per node


def _ray_cli() -> Path:
    """The `ray` of this environment; with CI=true a missing Ray fails the run (tests/conftest.py's rule)."""
    ray_bin = Path(sys.executable).with_name("ray")
    try:
        import ray  # noqa: F401
    except ImportError:
        ray_bin = None
    if ray_bin is None or not ray_bin.is_file():
        if os.environ.get("CI"):
            pytest.fail('CI=true and Ray is missing: `make setup` installs it (pip install "opdsynth[ray]")')
        pytest.skip("Ray is not installed")
    return ray_bin


def _free_ports(n: int) -> list[int]:
    socks = [socket.socket() for _ in range(n)]
    try:
        for s in socks:
            s.bind(("", 0))
        return [s.getsockname()[1] for s in socks]
    finally:
        for s in socks:
            s.close()


@dataclass(frozen=True)
class _Proc:
    pid: int
    ppid: int
    pgid: int
    state: str
    cmdline: str


def _processes() -> dict[int, _Proc]:
    out = {}
    for d in Path("/proc").iterdir():
        if not d.name.isdigit():
            continue
        try:
            stat = (d / "stat").read_text()
            cmdline = (d / "cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace").strip()
        except OSError:
            continue  # gone meanwhile
        fields = stat[stat.rfind(")") + 2 :].split()  # after "pid (comm) ": state ppid pgrp ...
        out[int(d.name)] = _Proc(int(d.name), int(fields[1]), int(fields[2]), fields[0], cmdline)
    return out


def _alive(pid: int) -> bool:
    p = _processes().get(pid)
    return p is not None and p.state != "Z"


def _raylet_of(temp_dir: Path) -> int:
    found = [
        p.pid
        for p in _processes().values()
        if p.cmdline.split(" ")[0].endswith("/raylet") and f"{temp_dir}/" in p.cmdline
    ]
    assert len(found) == 1, f"expected one raylet under {temp_dir}, found {found}"
    return found[0]


def _workers_of(raylet: int, task: str = "ray::run_task") -> set[int]:
    return {p.pid for p in _processes().values() if p.ppid == raylet and p.cmdline.startswith(task)}


def _kill_cluster(root: Path, starter_pids: list[int]) -> None:
    """SIGKILL every process of this test's cluster, by id: those naming its temp dir, those in the process groups
    of its `ray start` commands, and their children (Ray workers get process groups of their own). Not `ray stop`,
    which stops every Ray process of the machine, other people's included."""
    for _ in range(3):
        procs = _processes()
        ours = {p.pid for p in procs.values() if str(root) in p.cmdline or p.pgid in starter_pids}
        while True:
            more = {p.pid for p in procs.values() if p.ppid in ours} - ours
            if not more:
                break
            ours |= more
        ours = {pid for pid in ours if procs[pid].state != "Z"}
        if not ours:
            return
        for pid in ours:
            try:
                os.kill(pid, signal.SIGKILL)
            except ProcessLookupError:
                pass
        time.sleep(1)


def _kill_node(raylet: int, temp_dir: Path) -> None:
    """SIGKILL a node as a machine loss would: its raylet, then everything under it and naming its temp dir."""
    procs = _processes()
    rest = {p.pid for p in procs.values() if p.ppid == raylet or f"{temp_dir}/" in p.cmdline} - {raylet}
    for pid in (raylet, *rest):
        try:
            os.kill(pid, signal.SIGKILL)
        except ProcessLookupError:
            pass


@dataclass(frozen=True)
class Cluster:
    address: str
    env: dict
    head_dir: Path
    node_dir: Path
    mark: Path  # where the second node's workers say that they hang mid-object


@pytest.fixture
def ray_cluster():
    ray_bin = str(_ray_cli())
    root = Path(tempfile.mkdtemp(prefix="rc", dir="/tmp"))  # short: Ray's Unix socket paths live below it
    token = root / "token"
    token.write_text(secrets.token_hex(32))  # Ray's token authentication, kept out of ~/.ray
    env = {k: v for k, v in os.environ.items() if not k.startswith("RAY_")}
    env.update(RAY_AUTH_TOKEN_PATH=str(token), RAY_USAGE_STATS_ENABLED="0")
    gcs, dashboard, head_agent, node_agent, client = _free_ports(5)
    common = ["--num-cpus", "1", "--object-store-memory", str(STORE_BYTES)]
    head = [ray_bin, "start", "--head", "--port", str(gcs), "--temp-dir", str(root / "h"), *common]
    head += ["--include-dashboard", "false", "--dashboard-port", str(dashboard)]
    head += ["--dashboard-agent-listen-port", str(head_agent), "--ray-client-server-port", str(client)]
    node = [ray_bin, "start", "--address", f"127.0.0.1:{gcs}", "--temp-dir", str(root / "w"), *common]
    node += ["--dashboard-agent-listen-port", str(node_agent)]
    node_env = {**env, "OPDSYNTH_FAULT_INJECT": "hang-after-images:*:1", "OPDSYNTH_FAULT_MARK": str(root / "mark")}
    starters: list[int] = []
    try:
        for cmd, cmd_env in ((head, env), (node, node_env)):
            p = subprocess.Popen(
                cmd,
                env=cmd_env,
                stdout=subprocess.PIPE,
                stderr=subprocess.STDOUT,
                text=True,
                start_new_session=True,
            )
            starters.append(p.pid)
            out, _ = p.communicate(timeout=180)
            assert p.returncode == 0, f"{' '.join(cmd)}\n{out}"
        yield Cluster(f"127.0.0.1:{gcs}", env, root / "h", root / "w", root / "mark")
    finally:
        _kill_cluster(root, starters)
        shutil.rmtree(root, ignore_errors=True)


def test_cluster_survives_losing_a_node(reference, small_root, ray_cluster, tmp_path):  # noqa: F811 - fixtures
    head_raylet, node_raylet = _raylet_of(ray_cluster.head_dir), _raylet_of(ray_cluster.node_dir)
    out = tmp_path / "cluster"
    cmd = [sys.executable, "-m", "opdsynth_cli.main", "render", "--data-root", str(small_root), "--objects", "all"]
    cmd += ["--out", str(out), "--executor", "ray", "--ray-address", ray_cluster.address, *SMALL_ARGS]
    log = tmp_path / "render.log"
    with open(log, "w") as f:
        render = subprocess.Popen(
            cmd, env=ray_cluster.env, stdout=f, stderr=subprocess.STDOUT, start_new_session=True
        )
    try:
        # wait until a worker of the second node hangs mid-object (its mark file; a fresh worker: seconds of
        # lavapipe start-up ahead)
        deadline = time.monotonic() + 150
        head_workers: set[int] = set()
        while not (ray_cluster.mark.is_dir() and any(ray_cluster.mark.iterdir())):
            assert render.poll() is None, f"the render ended before the second node got a task:\n{log.read_text()}"
            assert time.monotonic() < deadline, f"no task reached the second node:\n{log.read_text()}"
            head_workers |= _workers_of(head_raylet, "ray::")
            time.sleep(0.1)
        victims = {int(p.name.rsplit(".", 1)[1]) for p in ray_cluster.mark.iterdir()}
        assert victims <= _workers_of(node_raylet), (victims, _workers_of(node_raylet))
        assert render.poll() is None
        _kill_node(node_raylet, ray_cluster.node_dir)
        deadline = time.monotonic() + 240
        while render.poll() is None:
            assert time.monotonic() < deadline, (
                f"the render did not finish after the node loss:\n{log.read_text()}"
            )
            head_workers |= _workers_of(head_raylet, "ray::")
            time.sleep(0.2)
        assert render.returncode == 0, log.read_text()
    finally:
        if render.poll() is None:
            os.killpg(render.pid, signal.SIGKILL)
            render.wait()
    assert not _alive(node_raylet) and not any(_alive(pid) for pid in victims)
    assert tree_digest(out) == tree_digest(reference)  # nothing lost, same bytes as the local run
    report = json.loads((out / "report.json").read_text())
    per_object = report["per_task"]
    assert len(per_object) == 3 and all(r["ok"] for r in per_object), per_object
    pids = {r["pid"] for r in per_object}
    # the object the killed node was rendering came back from a head-node worker, not from the dead one
    assert not pids & victims, (pids, victims)
    assert pids <= head_workers, (pids, head_workers)
    # report.json names the Ray node: all three objects, the retried one included, on the head node
    nodes = {r["node"] for r in per_object}
    assert len(nodes) == 1 and nodes.pop().count("/") == 1, per_object
    assert report["images"] == json.loads((reference / "report.json").read_text())["images"]
