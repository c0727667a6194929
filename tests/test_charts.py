"""Charts go through matplotlib (issue 16): the shared helper, the transfer benchmark's learning curve and
`opdsynth stats`' composition chart, as PNG, SVG and PDF by the output suffix. matplotlib signs what it
writes: PNG's Software text, SVG's and PDF's creator metadata."""

from __future__ import annotations

import csv
import math
import subprocess
import sys
from pathlib import Path

import pytest
from fixtures_dataset import write_fixture_dataset
from PIL import Image
from typer.testing import CliRunner

from opdsynth.inspect.charts import figure, line_chart, save_figure
from opdsynth.inspect.stats import write_stats

try:
    from opdsynth_cli.main import app
except ImportError:  # not installed yet: the same modules from the source tree
    from cli.main import app

REPO = Path(__file__).resolve().parents[1]
SVG_SIGNATURE = "<dc:title>Matplotlib v"  # matplotlib 3.11 writes no "Created with matplotlib" comment


def _drawn_by_matplotlib(path: Path) -> bool:
    if path.suffix == ".png":
        return Image.open(path).info.get("Software", "").startswith("Matplotlib")
    if path.suffix == ".svg":
        return SVG_SIGNATURE in path.read_text()
    data = path.read_bytes()
    return data.startswith(b"%PDF") and b"Matplotlib" in data


def test_a_chart_is_written_by_its_suffix_undated(tmp_path):
    for suffix in (".png", ".svg", ".pdf"):
        for name in ("a", "b"):
            with figure(400, 300) as fig:
                line_chart(
                    fig.subplots(), {"x": [(0, 1.0), (1, 2.0)]}, "title", "step", "loss", {"x": (200, 0, 0)}
                )
                save_figure(fig, tmp_path / f"{name}{suffix}")
        assert _drawn_by_matplotlib(tmp_path / f"a{suffix}")
        # no date in the file: the same chart gives the same bytes
        assert (tmp_path / f"a{suffix}").read_bytes() == (tmp_path / f"b{suffix}").read_bytes(), suffix
    assert Image.open(tmp_path / "a.png").size == (400, 300)
    with figure(100, 100) as fig, pytest.raises(ValueError, match=r"unknown format '\.gif'; valid: \.png, \.svg"):
        save_figure(fig, tmp_path / "c.gif")


def test_import_opdsynth_does_not_import_matplotlib():
    code = (
        "import sys, opdsynth, opdsynth.inspect.charts, opdsynth.inspect.stats; print('matplotlib' in sys.modules)"
    )
    run = subprocess.run([sys.executable, "-c", code], cwd=REPO, capture_output=True, text=True, check=True)
    assert run.stdout.strip() == "False"


def _fake_runs(out: Path) -> None:
    """log.csv and valid.csv of the three training sets, as train() writes them (the columns charted)."""
    for k, name in enumerate(("real", "own", "both")):
        run = out / "runs" / name
        run.mkdir(parents=True)
        with (run / "log.csv").open("w", newline="") as f:
            writer = csv.writer(f)
            writer.writerow(["step", "stage", "lr", "seconds", "data_seconds", "loss"])
            writer.writerows([s, 1, 0.001, 0.5, 0.01, 3 * math.exp(-s / 40) + k] for s in range(1, 101))
        with (run / "valid.csv").open("w", newline="") as f:
            writer = csv.writer(f)
            writer.writerow(["step", "stage", "purpose", "PDet"])
            writer.writerows([s, 1, "curve", 10 * k + s / 10] for s in (25, 50, 100))


@pytest.mark.slow
def test_transfer_learning_curve_through_matplotlib(tmp_path):
    out = tmp_path / "transfer"
    _fake_runs(out)
    cmd = [sys.executable, str(REPO / "benchmarks" / "transfer.py"), "--out", str(out), "--curve-only"]
    for fmt in ("png", "svg", "pdf"):
        run = subprocess.run([*cmd, "--curve-format", fmt], cwd=REPO, capture_output=True, text=True, check=False)
        assert run.returncode == 0, run.stdout + run.stderr
        assert _drawn_by_matplotlib(out / f"learning_curve.{fmt}"), fmt
    assert Image.open(out / "learning_curve.png").size == (1200, 440)
    assert {p.name for p in out.iterdir()} == {
        "runs",
        "learning_curve.png",
        "learning_curve.svg",
        "learning_curve.pdf",
    }
    missing = subprocess.run(
        [*cmd[:3], str(tmp_path / "none"), "--curve-only"], cwd=REPO, capture_output=True, text=True, check=False
    )
    assert missing.returncode != 0 and "no runs under" in missing.stderr


def test_stats_chart_through_matplotlib(tmp_path):
    data = write_fixture_dataset(tmp_path / "data", size=64, views=2)
    result = CliRunner().invoke(app, ["stats", str(data), "--out-dir", str(tmp_path / "stats")])
    assert result.exit_code == 0, result.output
    png = tmp_path / "stats" / "compositions.png"
    assert _drawn_by_matplotlib(png)
    # one composition row, one legend row (a category and the three part types)
    assert Image.open(png).size == (900, 90 + 28 + 22)
    for fmt in ("svg", "pdf"):
        _, paths = write_stats(data, tmp_path / "stats", chart_format=fmt)
        assert paths["chart"].name == f"compositions.{fmt}" and _drawn_by_matplotlib(paths["chart"])
    with pytest.raises(ValueError, match="unknown chart format 'gif'; valid: png, svg, pdf"):
        write_stats(data, tmp_path / "stats", chart_format="gif")
