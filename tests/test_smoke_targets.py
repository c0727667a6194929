"""Every `make` target and script that the README and docs name runs here, with tiny settings where a run can be
tiny and as a dry run (or `--help`) where it cannot, so that none of them rots unnoticed.

The make targets run with `-o setup`: their own recipe only, not the (network) install of `make setup`, which has
a dry run of its own. The tiny settings are the Makefile's variables (DEMO_ARGS, OVERFIT_*, BENCH_*_ARGS).
"""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys
from pathlib import Path

import pytest
from fixtures_dataset import write_fixture_dataset

REPO = Path(__file__).resolve().parents[1]
DOCS = [REPO / "README.md", *sorted((REPO / "docs").glob("*.md"))]
TINY_DEMO = "--demo-count 2 --size 128 --views 1 --random-states 1 --backgrounds-per-image 0 --workers 0"
TINY_DEMO_SCENES = "--size 128 --views 1 --workers 0"

# what each named target or script gets here; a new one named in the docs must be added (test below)
SMOKED = {
    "make setup": "dry run (installs packages)",
    "make test": "dry run (it is this suite)",
    "make lint": "run",
    "make demo": "tiny run",
    "make overfit": "tiny run",
    "make bench": "tiny run",
    "make bench-train-steps": "tiny run",
    "make bench-transfer": "dry run; transfer.py --help and --data-only (transfer.py is being changed)",
    "benchmarks/bench_render.py": "tiny run (make bench)",
    "benchmarks/bench_train.py": "tiny run (make bench, make bench-train-steps)",
    "benchmarks/bench_merge.py": "tiny run (make bench)",
    "benchmarks/overfit.py": "tiny run (make overfit)",
    "benchmarks/transfer.py": "--help and a tiny --data-only run",
    "benchmarks/recipe_trial.py": "tiny run",
    "benchmarks/bench_scenes.py": "tiny run",
    "scripts/setup_system.sh": "syntax check (installs system packages)",
    "scripts/check_motion_proofs.py": "run on the tiny demo",
    "scripts/tree_hash.py": "run on a copy of the tiny demo",
    "benchmarks/scene_quality.py": "counts the tiny demo's scenes",
    "benchmarks/bench_looks.py": "tiny run: one sample, one view, 64 px",
    "make gpu-check": "dry run --device cpu --tiny (tests/test_gpu_check.py)",
    "scripts/gpu_check.sh": "dry run --device cpu --tiny (tests/test_gpu_check.py)",
    "scripts/gpu_check.py": "dry run --device cpu --tiny (tests/test_gpu_check.py)",
    "make gpu-bundle": "built for this Python, the dry run installs from it (tests/test_gpu_check.py)",
    "scripts/gpu_bundle.py": "built for this Python, the dry run installs from it (tests/test_gpu_check.py)",
}


def named_in_docs() -> set[str]:
    names = set()
    for doc in DOCS:
        text = doc.read_text()
        names |= {f"make {t}" for t in re.findall(r"`make ([a-z][\w-]*)", text)}
        names |= {f"make {t}" for t in re.findall(r"^make ([a-z][\w-]*)", text, re.M)}
        names |= set(re.findall(r"\b((?:benchmarks|scripts)/[\w-]+\.(?:py|sh))\b", text))
    return names


def makefile_targets() -> set[str]:
    text = (REPO / "Makefile").read_text()
    return set(re.findall(r"^([A-Za-z][\w-]*)\s*:(?!=)", text, re.M))


def run(cmd: list, timeout: float, **kwargs) -> subprocess.CompletedProcess:
    env = {k: v for k, v in os.environ.items() if k not in ("MAKEFLAGS", "MAKELEVEL", "MFLAGS")}
    p = subprocess.run(
        [str(c) for c in cmd], cwd=REPO, capture_output=True, text=True, timeout=timeout, env=env, **kwargs
    )
    p.output = p.stdout + p.stderr
    return p


def make(*args, timeout: float = 600) -> subprocess.CompletedProcess:
    return run(["make", "--no-print-directory", "-o", "setup", *args], timeout)


def test_every_make_target_the_docs_name_exists_in_the_makefile():
    named = {n.split()[1] for n in named_in_docs() if n.startswith("make ")}
    assert named, "no `make <target>` found in the README"
    assert named <= makefile_targets(), (
        f"named in the docs, missing from the Makefile: {named - makefile_targets()}"
    )


def test_every_target_and_script_the_docs_name_has_a_smoke_test():
    named = named_in_docs()
    assert named - set(SMOKED) == set(), "named in the docs, not smoke-tested here: add them to SMOKED and a test"
    for script in (n for n in SMOKED if "/" in n):
        assert (REPO / script).is_file(), script


def test_make_setup_and_test_dry_runs():
    p = run(["make", "-n", "-B", "setup"], 60)  # -B: the install steps even when the venv is up to date
    assert p.returncode == 0, p.output
    assert "setup_system.sh" in p.output and "pip install" in p.output
    for target, words in (("test", "pytest"), ("test-fast", "not slow")):
        p = make("-n", target, timeout=60)
        assert p.returncode == 0 and words in p.output, p.output
    p = run(["bash", "-n", "scripts/setup_system.sh"], 60)
    assert p.returncode == 0, p.output


@pytest.mark.timeout(300)
def test_make_lint():
    p = make("lint", timeout=280)
    assert p.returncode == 0, p.output
    assert "ruff check" in p.output and "ruff format --check" in p.output


@pytest.fixture(scope="module")
def demo(tmp_path_factory, require_renderer) -> Path:
    """`make demo` with tiny settings: two objects, one view, one random state, 128 px, in-process."""
    out = tmp_path_factory.mktemp("demo") / "demo"
    p = make(
        "demo", f"DEMO_OUT={out}", f"DEMO_ARGS={TINY_DEMO}", f"DEMO_SCENE_ARGS={TINY_DEMO_SCENES}", timeout=300
    )
    assert p.returncode == 0, p.output
    assert "2 objects rendered, 0 already complete, 0 failed" in p.output, p.output
    assert "3 scenes rendered, 0 already complete, 0 failed" in p.output, p.output
    return out


@pytest.mark.render
@pytest.mark.timeout(360)
def test_make_demo(demo):
    report = json.loads((demo / "report.json").read_text())
    assert report["tasks"]["rendered"] == 2 and report["images"] > 0
    assert len(list((demo / "train").glob("*.png"))) == report["images_per_split"]["train"]
    scenes = json.loads((demo.with_name("demo_scenes") / "report.json").read_text())  # DEMO_SCENES_OUT
    assert scenes["kind"] == "scenes" and scenes["tasks"]["rendered"] == 3 and scenes["images"] > 0


@pytest.mark.render
@pytest.mark.timeout(360)
def test_bench_looks_tiny(require_renderer, samples_root, tmp_path):
    out = tmp_path / "looks.json"
    cmd = [
        "--samples",
        samples_root,
        "--objects",
        "7179",
        "--views",
        "1",
        "--random-states",
        "0",
        "--backgrounds-per-image",
        "1",
        "--size",
        "64",
    ]
    p = run([sys.executable, "benchmarks/bench_looks.py", *cmd, "--out", out], 300)
    assert p.returncode == 0, p.output
    result = json.loads(out.read_text())
    full = result["full"]["all"]
    assert full["images"] > 0 and full["mean_abs_change_levels"] > result["full_without_camera"]["all"]["mean_abs_change_levels"] >= 0  # fmt: skip
    assert set(result["targets"]) == {"mean_change_at_least_20", "spread_ratio_at_least_1.2"}


@pytest.mark.render
@pytest.mark.timeout(360)
def test_scene_quality_counts_the_demo_scenes(demo):
    scenes = demo.with_name("demo_scenes")  # DEMO_SCENES_OUT
    p = run([sys.executable, "benchmarks/scene_quality.py", "--out", scenes], 120)
    assert p.returncode == 0, p.output
    counted = json.loads(p.stdout)
    report = json.loads((scenes / "report.json").read_text())
    assert counted["images"] == report["images"] and counted["scenes"] == 3
    assert counted["annotated_parts"] == report["annotations"]
    assert counted["identical_copies"] == 0 and counted["drawn_state_images_without_opening"] == 0
    assert 0 < counted["open_share"] < 1


@pytest.mark.render
@pytest.mark.timeout(360)
def test_tree_hash_script_sees_every_byte_but_reports(demo, tmp_path):
    import shutil

    copy = tmp_path / "copy"
    shutil.copytree(demo, copy)

    def digest(*flags):
        p = run([sys.executable, "scripts/tree_hash.py", copy, *flags], 60)
        assert p.returncode == 0, p.output
        return p.stdout.split()[0]

    first, ignoring = digest(), digest("--ignore-content-hash")
    (copy / "report.json").write_text("{}")  # timings: left out
    assert digest() == first
    shard = next((copy / "shards").glob("*.json"))
    record = json.loads(shard.read_text())
    shard.write_text(json.dumps({**record, "config_hash": "another"}))
    assert digest() != first and digest("--ignore-content-hash") == ignoring
    png = next((copy / "train").glob("*.png"))
    png.write_bytes(png.read_bytes() + b"\0")
    assert digest("--ignore-content-hash") != ignoring


@pytest.mark.render
@pytest.mark.timeout(360)
def test_check_motion_proofs_script(demo):
    p = run([sys.executable, "scripts/check_motion_proofs.py", demo], 300)
    assert p.returncode == 0, p.output
    passed = re.search(r"(\d+) parts of (\d+) models passed", p.output)
    assert passed and int(passed[1]) >= 1, p.output
    usage = run([sys.executable, "scripts/check_motion_proofs.py"], 60)
    assert usage.returncode == 2 and "check_motion_proofs.py DATASET" in usage.output


@pytest.mark.render
@pytest.mark.timeout(600)
def test_make_bench_train_steps(demo, tmp_path):
    run_dir = tmp_path / "steps"
    args = f"--demo-steps 2 --demo-limit-s 3600 --demo-out {run_dir}"
    p = make("bench-train-steps", f"DEMO_OUT={demo}", f"BENCH_TRAIN_STEPS_ARGS={args}", timeout=580)
    assert p.returncode == 0, p.output
    assert re.search(r"^exit 0; \d+ s wall \(3600 s allowed\); 2 progress lines in ", p.stdout, re.M), p.output
    assert (run_dir / "checkpoint.pt").is_file()


@pytest.mark.render
@pytest.mark.timeout(600)
def test_make_overfit(require_renderer, samples_root, tmp_path):
    out = tmp_path / "overfit"
    p = make("overfit", f"OVERFIT_OUT={out}", "OVERFIT_STEPS=2", "OVERFIT_TARGET=0", timeout=580)
    assert p.returncode == 0, p.output
    assert re.search(r"^PDet \d+\.\d  PDet\+M \d+\.\d", p.stdout, re.M), p.output  # the metrics line
    assert re.search(r"^\d+ s in all; PDet >= 0", p.stdout, re.M), p.output
    metrics = json.loads((out / "data" / "overfit_run" / "overfit_metrics.json").read_text())
    assert metrics["split"] == "train" and metrics["PDet"] is not None


@pytest.mark.render
@pytest.mark.timeout(900)
def test_make_bench(require_renderer, samples_root, tmp_path):
    """The benchmarks of `make bench`, each with its smallest settings: the render benchmark's headline (the seven
    samples end to end, one trial), randomised looks against none (64 px, one view), one tiny scene and 3 for
    the memory run, one training step of each model at 64 px, 0.3% of the merge."""
    merge_json = tmp_path / "bench_merge.json"
    p = make(
        "bench",
        "BENCH_RENDER_ARGS=--seven-samples-only --trials 1",
        f"BENCH_RANDOMIZE_ARGS=--trials 1 --views 1 --random-states 1 --size 64 --first-frame-trials 1"
        f" --out {tmp_path / 'bench_render.json'}",
        "BENCH_SCENES_ARGS=--scenes 1 --size 64 --views 1 --rss-scenes 3 --rss-size 32",
        "BENCH_TRAIN_ARGS=--backbone resnet18 --size 64 --batch-size 1 --steps 1 --warmup 0 --predict-repeats 1"
        " --device cpu",
        f"BENCH_MERGE_ARGS=--scale 0.003 --repeat 1 --out {merge_json}",
        timeout=880,
    )
    assert p.returncode == 0, p.output
    assert re.search(r"^median \d+\.\d\dx of the target$", p.stdout, re.M), p.output
    assert re.search(r"^  overhead: [+-]\d+\.\d% \(target <= \+20%\)$", p.stdout, re.M), p.output
    assert re.search(r"^interleaved object by object, full / none: \d+\.\d\d of the images/s", p.stdout, re.M)
    assert re.search(r"^opdsynth render --randomize full \(fresh process, 2 workers\): \d+ images", p.stdout, re.M)
    assert re.search(r"^target images/s >= 0\.9 x none: (met|NOT met) \(\d\.\d\d as opdsynth", p.stdout, re.M)
    assert re.search(r"^a change of environment map \(sample 7179\): -?\d+\.\d CPU ms", p.stdout, re.M), p.output
    assert (
        json.loads((tmp_path / "bench_randomize.json").read_text())["interleaved"]["full_vs_none_images_per_s"] > 0
    )
    assert '"rate"' in p.stdout and '"memory"' in p.stdout, p.output
    assert "predict:" in p.stdout and "images/s" in p.stdout
    merged = json.loads(merge_json.read_text())
    assert merged["ok"] is True, merged


@pytest.mark.render
def test_bench_render_randomize_breakdown_tiny(require_renderer, samples_root, tmp_path):
    """`bench_render.py --randomize-breakdown` (docs/realism.md, Cost): each part of full alone against none."""
    out = tmp_path / "bench_render.json"
    cmd = [sys.executable, str(REPO / "benchmarks" / "bench_render.py"), "--randomize-breakdown", "--trials", "1"]
    cmd += [
        "--views",
        "1",
        "--random-states",
        "0",
        "--size",
        "32",
        "--samples",
        str(samples_root),
        "--out",
        str(out),
    ]
    p = subprocess.run(cmd, capture_output=True, text=True, timeout=600)
    assert p.returncode == 0, p.stderr[-3000:]
    for name in ("none", "full", "light", "materials", "environment", "depth"):
        assert re.search(rf"^interleaved, {name}: \d+ images, .* x none\)$", p.stdout, re.M), p.stdout
    sums = json.loads((tmp_path / "bench_randomize_breakdown.json").read_text())["sums"]
    assert sums["none"]["vs_none_cpu_per_image"] == 1.0 and all(v["images"] > 0 for v in sums.values())


def test_make_bench_transfer_dry_run_and_help():
    """transfer.py is being changed (its charts): its dry run and --help here, and its --data-only run below."""
    p = make("-n", "bench-transfer", timeout=60)
    assert p.returncode == 0 and "benchmarks/transfer.py --out out/transfer" in p.output, p.output
    p = run([sys.executable, "benchmarks/transfer.py", "--help"], 120)
    assert p.returncode == 0 and "--preset" in p.output and "--data-only" in p.output, p.output


@pytest.mark.render
@pytest.mark.timeout(600)
def test_transfer_data_only_with_its_own_tiny_settings(require_renderer, samples_root, tmp_path):
    """Steps 1-3 of the transfer benchmark (objects, relabel and render, the composed sets) on three real and three
    own objects, one view at 64 px, with the flags the script already has."""
    out = tmp_path / "transfer"
    sizes = ["--size", "64", "--real-views", "1", "--real-random-states", "0", "--real-backgrounds", "0"]
    sizes += ["--own-count", "3", "--own-views", "1", "--own-random-states", "0", "--own-backgrounds", "0"]
    cmd = [sys.executable, "benchmarks/transfer.py", "--out", out, "--real-root", samples_root]
    p = run([*cmd, "--real-objects", "7179,20279,7236", *sizes, "--data-only"], 580)
    assert p.returncode == 0, p.output
    assert re.search(r"^both: train \d+ objects / \d+ images", p.stdout, re.M), p.output
    for name in ("real", "own", "both"):
        train = json.loads((out / f"data_{name}" / "annotations" / "MotionNet_train.json").read_text())
        assert train["images"] and train["annotations"], name


@pytest.mark.timeout(600)
def test_recipe_trial_script(tmp_path):
    """One recipe on the tests' fixture dataset: two training steps, two test images."""
    data = write_fixture_dataset(tmp_path / "data", size=64, views=2, models={"train": (101,), "test": (301,)})
    run_dir = tmp_path / "trial"
    p = run(
        [sys.executable, "benchmarks/recipe_trial.py", data, run_dir, "--steps", "2", "--test-images", "2"], 580
    )
    assert p.returncode == 0, p.output
    assert re.search(r"^trial: test split \(2 of \d+ images\) PDet \d+\.\d", p.stdout, re.M), p.output
    trial = json.loads((run_dir / "trial.json").read_text())
    assert trial["images"] == 2 and trial["settings"]["steps"] == 2


@pytest.mark.render
@pytest.mark.timeout(300)
def test_bench_scenes_tiny_run(require_renderer, tmp_path):
    out = tmp_path / "bench_scenes.json"
    args = ["--scenes", "1", "--size", "64", "--views", "1", "--rss-scenes", "3", "--rss-size", "32", "--out", out]
    p = run([sys.executable, "benchmarks/bench_scenes.py", *args], 280)
    assert p.returncode == 0, (
        p.output
    )  # targets are reported, never an exit status (a run this tiny cannot meet them)
    assert re.search(r"^rate: target (met|NOT met)$", p.stdout, re.M), p.output
    result = json.loads(out.read_text())
    # one view of the all-closed state and of each drawn state kept (SceneConfig.states, default 3)
    assert 2 <= result["rate"]["images"] <= 4 and result["memory"]["scenes"] == 3, result
