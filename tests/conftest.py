"""Shared fixtures. Render tests need SAPIEN and a Vulkan device: skipped on a laptop without one,
but with CI=true a missing renderer fails the run instead (the mission renders in CI on the CPU)."""

from __future__ import annotations

import os
import signal
import sys
from pathlib import Path

import pytest

# A suite started in the background of a shell without job control (`cmd &` in a script) inherits SIGINT
# ignored, and so would every process it starts: Python then installs no Ctrl-C handler, and the tests that
# stop a render or a training run with SIGINT (test_signals.py, test_train_stop.py) would wait on a process
# that never hears it. A handler here is reset to the default on exec, so the children hear it again.
if signal.getsignal(signal.SIGINT) is signal.SIG_IGN:
    signal.signal(signal.SIGINT, signal.default_int_handler)


def share_the_cores(environ=os.environ, cpus: int | None = None) -> int | None:
    """Under `pytest -n N` (make test) each of the N workers gets cores / N threads of torch's (OpenMP) pool, it
    and every process it starts (OMP_NUM_THREADS is inherited): N workers each running a pool of all the cores
    spin on each other's cores (OpenMP threads busy-wait), which costs CPU time, not only wall time. A value the
    caller set is kept. Returns the threads set, None when nothing was set."""
    workers = int(environ.get("PYTEST_XDIST_WORKER_COUNT", "0") or 0)
    if workers < 2 or "OMP_NUM_THREADS" in environ:
        return None
    threads = max(1, (cpus or os.cpu_count() or 1) // workers)
    environ["OMP_NUM_THREADS"] = str(threads)
    return threads


if (_threads := share_the_cores()) is not None and "torch" in sys.modules:
    sys.modules["torch"].set_num_threads(_threads)  # imported already (a plugin): set its pool too

SAMPLES = Path(__file__).resolve().parents[2] / "shared" / "partnet_mobility_samples"
if not SAMPLES.is_dir():
    SAMPLES = Path(os.environ.get("OPDSYNTH_SAMPLES", "/work/shared/partnet_mobility_samples"))
SAMPLE_IDS = (40147, 45780, 7179, 47645, 20279, 7236, 11700)
MORE = SAMPLES.parent / "partnet_mobility_more"  # 23 more real objects, 8 of them with continuous joints

_RENDER_OK: tuple[bool, str] | None = None


def renderer_available() -> tuple[bool, str]:
    global _RENDER_OK
    if _RENDER_OK is None:
        from opdsynth.doctor import tiny_render

        _RENDER_OK = tiny_render()
    return _RENDER_OK


@pytest.fixture(scope="session")
def require_renderer():
    ok, why = renderer_available()
    if not ok:
        if os.environ.get("CI"):
            pytest.fail(f"CI=true and the renderer is unavailable: {why}. Run `make setup`.")
        pytest.skip(f"no renderer: {why}")


@pytest.fixture(scope="session")
def samples_root() -> Path:
    if not SAMPLES.is_dir():
        pytest.fail(f"the PartNet-Mobility samples are missing at {SAMPLES}")
    return SAMPLES


@pytest.fixture(scope="session")
def real_root(samples_root, tmp_path_factory) -> Path:
    """All 30 real objects (the samples and partnet_mobility_more) as symlinks in one data root."""
    if not MORE.is_dir():
        pytest.fail(f"the PartNet-Mobility objects of partnet_mobility_more are missing at {MORE}")
    root = tmp_path_factory.mktemp("real30")
    for folder in (*samples_root.iterdir(), *MORE.iterdir()):
        if folder.is_dir() and folder.name.isdigit():
            (root / folder.name).symlink_to(folder, target_is_directory=True)
    return root


def pytest_collection_modifyitems(config, items):
    """The modules that take minutes first, the rest after, each in its own order: with `-n N --dist loadscope`
    (make test) a worker takes a whole module, and the last modules handed out are then the short ones, so the
    workers end together instead of one running a long end-to-end module alone at the end. A module's weight:
    slow before not, render before not, then the longest timeout its tests declare (a test that needs longer than
    the default says so with @pytest.mark.timeout). The order changes nothing a test checks."""

    def weight(item) -> tuple[int, int, float]:
        marks = {m.name: m for m in item.iter_markers()}
        timeout = marks["timeout"].args[0] if "timeout" in marks and marks["timeout"].args else 0
        return (0 if "slow" in marks else 1, 0 if "render" in marks else 1, -float(timeout))

    first_seen: dict[str, int] = {}
    module_weight: dict[str, tuple] = {}
    for i, item in enumerate(items):
        module = item.nodeid.split("::")[0]
        first_seen.setdefault(module, i)
        module_weight[module] = min(module_weight.get(module, (1, 1, 0.0)), weight(item))
    items.sort(key=lambda it: (module_weight[m := it.nodeid.split("::")[0]], first_seen[m]))
