"""How long the test suite takes: `make test-fast` and `make test` (or any make target), timed one after the other.

    python benchmarks/bench_suite.py                       # both targets, results to benchmarks/results/
    python benchmarks/bench_suite.py --targets test-fast   # one
    python benchmarks/bench_suite.py --targets test-fast --test-args "tests/test_docs.py" --out /tmp/s  # tiny

Targets (issue 30): `make test-fast` under 4 minutes and `make test` under 15 minutes on the 2-core machine. Each
row has the wall time, the CPU time of everything the target ran (user + system, from the kernel's accounting of
this script's children), the pytest summary line, the workers (`TEST_WORKERS`), and the load average before and
after: a number taken while other work shared the cores says so. Writes `suite_times.{json,md}` under --out.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import re
import resource
import subprocess
import sys
import time
from datetime import datetime, timezone
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
TARGETS_S = {"test-fast": 4 * 60, "test": 15 * 60}  # the targets, in seconds
SUMMARY = re.compile(r"^=*\s*(\d+ (?:passed|failed).*? in [\d.]+s.*?)\s*=*$", re.M)


def _children_cpu_s() -> float:
    r = resource.getrusage(resource.RUSAGE_CHILDREN)
    return r.ru_utime + r.ru_stime


def time_target(target: str, test_args: str, workers: str | None) -> dict:
    """Run `make <target>` (setup skipped: `-o setup`, it is not the suite's time) and measure it."""
    cmd = ["make", "--no-print-directory", "-o", "setup", target]
    if test_args:
        cmd.append(f"TEST_ARGS={test_args}")
    if workers is not None:
        cmd.append(f"TEST_WORKERS={workers}")
    env = {k: v for k, v in os.environ.items() if k not in ("MAKEFLAGS", "MAKELEVEL", "MFLAGS")}
    load_before = os.getloadavg()
    cpu0, t0 = _children_cpu_s(), time.perf_counter()
    p = subprocess.run(cmd, cwd=REPO, capture_output=True, text=True, env=env)
    wall_s, cpu_s = time.perf_counter() - t0, _children_cpu_s() - cpu0
    out = p.stdout + p.stderr
    found = SUMMARY.findall(out)
    workers_used = re.search(r"pytest .*?-n (\d+)", out)
    return {
        "target": target,
        "command": " ".join(cmd),
        "returncode": p.returncode,
        "wall_s": round(wall_s, 1),
        "cpu_s": round(cpu_s, 1),
        "pytest_summary": found[-1] if found else None,
        "workers": int(workers_used.group(1)) if workers_used else None,
        "load_before": [round(v, 2) for v in load_before],
        "load_after": [round(v, 2) for v in os.getloadavg()],
        "target_s": TARGETS_S.get(target),
        "tail": None if p.returncode == 0 else out[-3000:],
    }


def _commit() -> str | None:
    p = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=REPO, capture_output=True, text=True)
    if p.returncode != 0:
        return None
    dirty = subprocess.run(["git", "status", "--porcelain"], cwd=REPO, capture_output=True, text=True).stdout
    return p.stdout.strip() + ("+changes" if dirty.strip() else "")


def table(rows: list[dict]) -> str:
    lines = [
        "| target | wall | CPU (user + sys) | workers | pytest | target | load before / after (1 min) |",
        "| --- | ---: | ---: | ---: | --- | ---: | --- |",
    ]
    for r in rows:
        goal = "" if r["target_s"] is None else f"{r['target_s'] / 60:.0f} min"
        lines.append(
            f"| `make {r['target']}` | {r['wall_s'] / 60:.1f} min | {r['cpu_s'] / 60:.1f} min | {r['workers']} | "
            f"{r['pytest_summary'] or 'exit ' + str(r['returncode'])} | {goal} | "
            f"{r['load_before'][0]} / {r['load_after'][0]} |"
        )
    return "\n".join(lines)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--targets", default="test-fast,test", help="make targets, comma-separated, run in order")
    ap.add_argument("--test-args", default="", help="TEST_ARGS for the targets (a tiny run: a test file)")
    ap.add_argument("--workers", default=None, help="TEST_WORKERS (default: the Makefile's)")
    ap.add_argument("--out", type=Path, default=REPO / "benchmarks" / "results")
    a = ap.parse_args()
    rows = []
    for target in [t for t in a.targets.split(",") if t]:
        print(f"bench_suite: make {target} ...", file=sys.stderr, flush=True)
        rows.append(time_target(target, a.test_args, a.workers))
        r = rows[-1]
        print(f"  {r['wall_s']:.0f} s wall, {r['cpu_s']:.0f} s CPU: {r['pytest_summary']}", file=sys.stderr)
    body = {
        "date": datetime.now(timezone.utc).strftime("%Y-%m-%d %H:%M UTC"),
        "commit": _commit(),
        "machine": {"cores": len(os.sched_getaffinity(0)), "platform": platform.platform()},
        "rows": rows,
    }
    a.out.mkdir(parents=True, exist_ok=True)
    (a.out / "suite_times.json").write_text(json.dumps(body, indent=1) + "\n")
    head = f"`python benchmarks/bench_suite.py`, {body['date']}, commit {body['commit']}, {body['machine']['cores']} cores"
    (a.out / "suite_times.md").write_text(f"{head}\n\n{table(rows)}\n")
    print(table(rows))
    if any(r["returncode"] != 0 for r in rows):
        raise SystemExit(1)


if __name__ == "__main__":
    main()
