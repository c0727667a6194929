"""One check of benchmarks/complete_labels.py on a tiny study, shared by both transfer benchmarks' end-to-end tests."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]


def assert_complete_labels_restore_nothing(run: Path, study: Path, labels: Path, plain: str, *flags: str) -> None:
    """`complete_labels.py RUN --study STUDY --out LABELS FLAGS` on a study of the seven samples, which have no fixed
    drawer or door: nothing is restored, the set `plain` (real or real_scenes) renders again with the same counts
    and the run scores the same on both."""
    cmd = [sys.executable, str(REPO / "benchmarks" / "complete_labels.py"), str(run), "--study", str(study),
           "--out", str(labels), "--render-workers", "0", *flags]  # fmt: skip
    done = subprocess.run(cmd, cwd=REPO, capture_output=True, text=True, check=False)
    assert done.returncode == 0, done.stdout[-3000:] + done.stderr[-3000:]
    got = json.loads((labels / "complete_labels.json").read_text())
    assert got["restored"] == {} and got["counts"][plain] == got["counts"][f"{plain}_complete"]
    (scores,) = got["runs"].values()
    assert scores[plain] == scores[f"{plain}_complete"]
    assert f"| {plain}_complete |" in (labels / "complete_labels.md").read_text()
