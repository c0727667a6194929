"""Every `make` target and script that the README and the guide (docs/, every page) name runs here, with tiny
settings where a run can be tiny and as a dry run (or `--help`) where it cannot, so that none of them rots
unnoticed. Every `opdsynth` command in their code blocks parses with the CLI as it is (its command and options
exist, its values convert), each command is in OPDSYNTH_RUN with the test that runs it tiny, and the README's main
job runs here as written, with tiny settings added.

The make targets run with `-o setup`: their own recipe only, not the (network) install of `make setup`, which has
a dry run of its own. The tiny settings are the Makefile's variables (DEMO_ARGS, OVERFIT_*, BENCH_*_ARGS).
"""

from __future__ import annotations

import json
import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import cv2
import pytest
from fixtures_dataset import write_fixture_dataset

REPO = Path(__file__).resolve().parents[1]
DOCS = [REPO / "README.md", *sorted((REPO / "docs").rglob("*.md"))]
TINY_DEMO = "--demo-count 2 --size 128 --views 1 --random-states 1 --backgrounds-per-image 0 --workers 0"
TINY_DEMO_SCENES = "--size 128 --views 1 --workers 0"
pytestmark = pytest.mark.slow  # every make target and docs command, run tiny: each starts the CLI or make

# what each named target or script gets here; a new one named in the docs must be added (test below)
SMOKED = {
    "make setup": "dry run (installs packages)",
    "make test": "dry run (it is this suite)",
    "make test-fast": "dry run, and a tiny run of one test (benchmarks/bench_suite.py's test)",
    "make lint": "run",
    "make demo": "tiny run",
    "make docs": "run (tests/test_docs.py)",
    "scripts/docs_hooks.py": "run by make docs (tests/test_docs.py)",
    "make overfit": "tiny run",
    "make bench": "tiny run",
    "make bench-train-steps": "tiny run",
    "make bench-transfer": "dry run; transfer.py --help and --data-only (transfer.py is being changed)",
    "benchmarks/bench_render.py": "tiny run (make bench)",
    "benchmarks/bench_train.py": "tiny run (make bench, make bench-train-steps)",
    "benchmarks/bench_merge.py": "tiny run (make bench)",
    "benchmarks/overfit.py": "tiny run (make overfit)",
    "benchmarks/transfer.py": "--help and a tiny --data-only run",
    "benchmarks/transfer_scenes.py": "tiny run (tests/test_transfer_scenes.py)",
    "benchmarks/recipe_trial.py": "tiny run",
    "benchmarks/bench_suite.py": "tiny run: make test-fast of one test, in one process",
    "benchmarks/trials_table.py": "run on the tiny recipe trial's trial.json",
    "benchmarks/motion_readout.py": "run on the tiny recipe trial's run",
    "benchmarks/detection_readout.py": "run on the tiny recipe trial's run",
    "benchmarks/nms_trial.py": "run on the tiny recipe trial's run",
    "benchmarks/pose_refine_trial.py": "run on the tiny recipe trial's run",
    "benchmarks/complete_labels.py": "tiny run on the tiny scenes study (tests/test_transfer_scenes.py)",
    "benchmarks/bench_scenes.py": "tiny run (make bench)",
    "benchmarks/cpu_profile.py": "tiny run (make bench, bench_render.py --cpu-only)",
    "benchmarks/same_pixels.py": "run on the fixture dataset and a changed copy",
    "benchmarks/png_encoders.py": "tiny run on the fixture dataset",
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


@pytest.mark.slow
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
@pytest.mark.slow
@pytest.mark.timeout(360)
def test_make_demo(demo):
    report = json.loads((demo / "report.json").read_text())
    assert report["tasks"]["rendered"] == 2 and report["images"] > 0
    assert len(list((demo / "train").glob("*.png"))) == report["images_per_split"]["train"]
    scenes = json.loads((demo.with_name("demo_scenes") / "report.json").read_text())  # DEMO_SCENES_OUT
    assert scenes["kind"] == "scene" and scenes["tasks"]["rendered"] == 3 and scenes["images"] > 0


@pytest.mark.render
@pytest.mark.slow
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
@pytest.mark.slow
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
@pytest.mark.slow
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
    shard.write_text(json.dumps({**record, "content_hash": "another"}))
    data = digest("--data-only")
    assert digest() != first and digest("--ignore-content-hash") == ignoring
    shard.unlink()  # the shards are bookkeeping to --data-only
    assert digest("--data-only") == data != digest()
    png = next((copy / "train").glob("*.png"))
    png.write_bytes(png.read_bytes() + b"\0")
    assert digest("--ignore-content-hash") != ignoring and digest("--data-only") != data


@pytest.mark.render
@pytest.mark.slow
@pytest.mark.timeout(360)
def test_check_motion_proofs_script(demo):
    p = run([sys.executable, "scripts/check_motion_proofs.py", demo], 300)
    assert p.returncode == 0, p.output
    passed = re.search(r"(\d+) parts of (\d+) models passed", p.output)
    assert passed and int(passed[1]) >= 1, p.output
    usage = run([sys.executable, "scripts/check_motion_proofs.py"], 60)
    assert usage.returncode == 2 and "check_motion_proofs.py DATASET" in usage.output


@pytest.mark.render
@pytest.mark.slow
@pytest.mark.timeout(600)
def test_make_bench_train_steps(demo, tmp_path):
    run_dir = tmp_path / "steps"
    args = f"--demo-steps 2 --demo-limit-s 3600 --demo-out {run_dir}"
    p = make("bench-train-steps", f"DEMO_OUT={demo}", f"BENCH_TRAIN_STEPS_ARGS={args}", timeout=580)
    assert p.returncode == 0, p.output
    assert re.search(r"^exit 0; \d+ s wall \(3600 s allowed\); 2 progress lines in ", p.stdout, re.M), p.output
    assert (run_dir / "checkpoint.pt").is_file()


@pytest.mark.render
@pytest.mark.slow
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
@pytest.mark.slow
@pytest.mark.timeout(900)
def test_make_bench(require_renderer, samples_root, tmp_path):
    """The benchmarks of `make bench`, each with its smallest settings: the render benchmark's headline (the seven
    samples end to end, one trial), randomised looks against none (64 px, one view), CPU per image (one object
    of partnet_mobility_more, 64 px, one view), one tiny scene for the rate and for the looks and 3 for the
    memory run, one training step of each model at 64 px, 0.3% of the merge. bench_render.py's modes are
    checked on the JSON they write."""
    merge_json, render_json = tmp_path / "bench_merge.json", tmp_path / "bench_render.json"
    scenes_json = tmp_path / "bench_scenes.json"
    more = samples_root.parent / "partnet_mobility_more"
    tiny = "--trials 1 --views 1 --random-states 0 --size 64"
    p = make(
        "bench",
        f"BENCH_RENDER_ARGS=--seven-samples-only --trials 1 --samples {samples_root} --out {render_json}",
        f"BENCH_RANDOMIZE_ARGS={tiny} --first-frame-trials 1 --samples {samples_root} --out {render_json}",
        f"BENCH_CPU_ARGS={tiny} --objects 1 --data-root {more} --out {render_json}",
        f"BENCH_SCENES_ARGS=--scenes 1 --size 64 --views 1 --rss-scenes 3 --rss-size 32 --randomize-scenes 1"
        f" --data-root {samples_root} --out {scenes_json}",
        "BENCH_TRAIN_ARGS=--backbone resnet18 --size 64 --batch-size 1 --steps 1 --warmup 0 --predict-repeats 1"
        " --representation-size 64 --box-batch-size-per-image 16 --fpn-channels 32 --mask-head-channels 32"
        " --device cpu",
        "BENCH_BACKBONES_ARGS=--size 64 --batch-size 1 --steps 1 --warmup 0 --device cpu",
        f"BENCH_MERGE_ARGS=--scale 0.003 --repeat 1 --out {merge_json}",
        timeout=880,
    )
    assert p.returncode == 0, p.output
    assert re.search(r"^  mobilenet_v2 +\d+\.\d+ s/step", p.stdout, re.M), p.output
    assert re.search(r"^  resnet18 +\d+\.\d+ s/step", p.stdout, re.M), p.output
    seven = json.loads((tmp_path / "bench_seven_samples.json").read_text())
    assert seven["mode"] == "seven_samples" and len(seven["trials"]) == 1, seven
    t = seven["median"]
    assert (
        t["images"] > 0
        and t["cpu_ms_per_image"] > 0
        and t["vs_target"] == t["images_per_s"] / t["target_images_per_s"]
    )
    randomize = json.loads((tmp_path / "bench_randomize.json").read_text())
    assert randomize["interleaved"]["full_vs_none_images_per_s"] > 0
    assert [len(randomize["runs"]["runs"][k]) for k in ("none", "full")] == [1, 1]
    assert randomize["environment_switch"]["model_id"] == 7179
    cpu = json.loads((tmp_path / "bench_cpu.json").read_text())
    assert cpu["objects"] == 1 and cpu["paper_settings"] is False and cpu["target_cpu_ms_per_image"] == 8.0
    run = cpu["median"]
    assert run["images"] == cpu["profile"]["images"] > 0  # the CLI run and the profiled worker rendered alike
    assert cpu["cpu_ms_per_image"] == 1000 * run["cpu_s"] / run["images"]
    twice = cpu["twice_median"]  # each object again under another id: twice the images, the once-part paid once
    assert twice["images"] == 2 * run["images"] and len(cpu["twice_runs"]) == len(cpu["runs"])
    per_image = 1000 * (twice["cpu_s"] - run["cpu_s"]) / run["images"]
    assert cpu["per_further_image_cpu_ms"] == pytest.approx(per_image)
    assert cpu["per_run_cpu_s"] == pytest.approx(run["cpu_s"] - per_image * run["images"] / 1000)
    assert cpu["paper_cpu_ms_per_image"] == pytest.approx(per_image + 1000 * cpu["per_run_cpu_s"] / 151_375)
    steps = cpu["profile"]["steps_cpu_ms_per_image"]
    assert steps["rasterise"] > 0 and steps["png_rgb"] > 0 and steps["png_depth"] > 0
    assert (
        abs(sum(steps.values()) - cpu["profile"]["cpu_ms_per_image"]) < 1e-6 * cpu["profile"]["cpu_ms_per_image"]
    )
    assert (
        cpu["profile"]["png_bytes"]["colour_files"] == cpu["profile"]["png_bytes"]["depth_files"] == run["images"]
    )
    # bench_scenes.py: targets are reported, never an exit status (a run this tiny cannot meet them)
    for measure in ("rate", "randomize"):
        assert re.search(rf"^{measure}: target (met|NOT met)$", p.stdout, re.M), p.output
    scenes = json.loads(scenes_json.read_text())
    # one view of the all-closed state and of each drawn state kept (SceneConfig.states, default 3)
    assert 2 <= scenes["rate"]["images"] <= 4 and scenes["memory"]["scenes"] == 3, scenes
    rz = scenes["randomize"]["sums"]  # the same scene with each preset: the same images
    assert rz["none"]["images"] == rz["full"]["images"] >= 2 and scenes["randomize"]["target_ratio"] == 0.85, rz
    assert "predict:" in p.stdout and "images/s" in p.stdout
    assert "heads: representation 64, 16 RoIs/image, FPN 32, mask 32" in p.stdout, p.output  # both models'
    merged = json.loads(merge_json.read_text())
    assert merged["ok"] is True, merged


def test_bench_train_refuses_head_sizes_where_the_path_does_not_read_them():
    for mode in (["--backbones", "resnet18"], ["--demo", "out/x"]):
        p = run([sys.executable, "benchmarks/bench_train.py", *mode, "--fpn-channels", "8"], 120)
        words = "--fpn-channels: only the Mask R-CNN comparison reads them"
        assert p.returncode == 2 and words in p.stderr, p.output
    # every other flag a mode does not read, refused before any work
    for mode, flags, words in (
        (["--demo", "out/x"], ["--size", "64", "--amp"], "--size, --amp: not read by --demo"),
        (["--backbones", "resnet18"], ["--predict-repeats", "2"], "--predict-repeats: not read by --backbones"),
        ([], ["--demo-steps", "3"], "--demo-steps: not read by the Mask R-CNN comparison"),
    ):
        p = run([sys.executable, "benchmarks/bench_train.py", *mode, *flags], 120)
        assert p.returncode == 2 and words in p.stderr, p.output


def test_bench_render_refuses_a_flag_its_mode_does_not_read():
    bench = [sys.executable, "benchmarks/bench_render.py"]
    for args, words in (
        (
            ["--cpu-only", "--samples", "x"],
            "--samples: not read by the cpu mode (it reads --cpu-only, --data-root,",
        ),
        (["--views=2"], "--views: not read by the full mode"),
        (["--cpu-only", "--randomize-only"], "choose one mode, not randomize and cpu"),
    ):
        p = run([*bench, *args], 120)
        lines = p.stderr.splitlines()
        assert p.returncode == 2 and len(lines) == 1 and lines[0].startswith("error: "), p.output
        assert words in lines[0], p.output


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
    sums = json.loads((tmp_path / "bench_randomize_breakdown.json").read_text())["sums"]
    assert sorted(sums) == sorted(("none", "full", "light", "materials", "environment", "depth", "camera")), sums
    assert sums["none"]["vs_none_cpu_per_image"] == 1.0 and all(v["images"] > 0 for v in sums.values())


def test_make_bench_transfer_dry_run_and_help():
    """transfer.py is being changed (its charts): its dry run and --help here, and its --data-only run below."""
    p = make("-n", "bench-transfer", timeout=60)
    assert p.returncode == 0 and "benchmarks/transfer.py --out out/transfer" in p.output, p.output
    p = run([sys.executable, "benchmarks/transfer.py", "--help"], 120)
    assert p.returncode == 0 and "--preset" in p.output and "--data-only" in p.output, p.output


@pytest.mark.render
@pytest.mark.slow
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


@pytest.mark.slow
@pytest.mark.timeout(600)
def test_recipe_trial_script(tmp_path):
    """One recipe on the tests' fixture dataset: two training steps, two test images."""
    data = write_fixture_dataset(tmp_path / "data", size=64, views=2, models={"train": (101,), "test": (301,)})
    run_dir = tmp_path / "trial"
    # the trial trains at the data's size: another size asked for is refused before any work
    p = run([sys.executable, "benchmarks/recipe_trial.py", data, run_dir, "--set", "size=128"], 120)
    assert p.returncode == 2 and f"--set size=128: {data} is rendered at 64 px" in p.stderr, p.output
    assert not run_dir.exists()
    p = run(
        [sys.executable, "benchmarks/recipe_trial.py", data, run_dir, "--set", "steps=2", "--set", "fpn_channels=16",
         "--set", "axis_loss=line", "--test-images", "2"], 580,
    )  # fmt: skip
    assert p.returncode == 0, p.output
    assert re.search(r"^trial on data test \(2 of \d+ images\): PDet \d+\.\d.*MostFreq \+MA", p.stdout, re.M), (
        p.output
    )
    trial = json.loads((run_dir / "trial.json").read_text())
    (evaluation,) = trial["evaluations"].values()
    assert (
        evaluation["images"] == 2 and trial["settings"]["steps"] == 2 and trial["settings"]["axis_loss"] == "line"
    )
    assert trial["settings"]["backbone"] == "mobilenet_v2" and trial["train_seconds"] > 0
    assert trial["settings"]["size"] == 64  # the data's, not the Settings' default (128)
    # a render field (the trial trains on the data it is given) and another script's option are refused
    p = run([sys.executable, "benchmarks/recipe_trial.py", data, run_dir, "--set", "randomize=full",
             "--set", "own_test_images=5"], 120)  # fmt: skip
    assert p.returncode == 2, p.output
    assert "--set randomize=...: not read (a field of transfer.py's renders)" in p.stderr, p.output
    assert "--set own_test_images=...: not read (give --test-images)" in p.stderr, p.output
    # the trial's run is read at its settings' test time: the preset's flip, refinement and snap
    kept = json.loads((run_dir / "predictions_data.json").read_text())["key"]
    assert "flip" in kept["test_time"] and kept["test_time"]["pose_refine"] == "depth", kept
    # and `--set test_flip=False` reads the kept run (not trained again) without the flip
    p = run(
        [sys.executable, "benchmarks/recipe_trial.py", data, run_dir, "--set", "steps=2", "--set", "fpn_channels=16",
         "--set", "axis_loss=line", "--test-images", "2", "--set", "test_flip=False"], 300,
    )  # fmt: skip
    assert p.returncode == 0, p.output
    kept = json.loads((run_dir / "predictions_data.json").read_text())["key"]
    assert "flip" not in kept["test_time"] and kept["test_time"]["pose_refine"] == "depth", kept
    assert "[trial] trained already" in p.stdout, p.output  # the kept run
    p = run([sys.executable, "benchmarks/trials_table.py", run_dir / "trial.json"], 120)
    assert p.returncode == 0, p.output
    assert re.search(r"^\| trial \| data \| 2 \| 2 \| \d+\.\d \| [\d.-]+ / [\d.-]+ \|", p.stdout, re.M), p.output
    # a branch of the trial's run keeps its model: a --set of another width is refused before any work
    p = run([sys.executable, "benchmarks/recipe_trial.py", data, tmp_path / "branch", "--branch-from", run_dir,
             "--set", "fpn_channels=32", "--set", "extrinsic_beta=0.05"], 120)  # fmt: skip
    assert p.returncode == 2 and "--set with --branch-from: --resume" in p.stderr, p.output
    assert "keeps its checkpoint's model; asked for fpn_channels 32 (the checkpoint's: 16)" in p.stderr, p.output
    assert not (tmp_path / "branch").exists()
    # a branch that sets only a loss trains the copy's model (its fpn 16, not the preset's 64) and records it
    p = run([sys.executable, "benchmarks/recipe_trial.py", data, tmp_path / "branch", "--branch-from", run_dir,
             "--set", "steps=3", "--set", "extrinsic_beta=0.05", "--test-images", "2"], 300)  # fmt: skip
    assert p.returncode == 0, p.output
    branch = json.loads((tmp_path / "branch" / "trial.json").read_text())
    assert branch["settings"]["fpn_channels"] == 16 and branch["settings"]["extrinsic_beta"] == 0.05
    import torch

    ckpt = torch.load(tmp_path / "branch" / "checkpoint.pt", map_location="cpu", weights_only=True)
    assert (
        ckpt["step"] == 3 and ckpt["model_config"]["fpn_channels"] == 16 and ckpt["config"]["fpn_channels"] == 16
    )
    # a folder that is there and not a copy of --branch-from is refused (it would resume its own checkpoint)
    p = run([sys.executable, "benchmarks/recipe_trial.py", data, run_dir, "--branch-from", tmp_path / "branch",
             "--set", "steps=4"], 120)  # fmt: skip
    assert p.returncode == 2 and f"{run_dir} is there and is not a copy of it" in p.stderr, p.output
    assert torch.load(run_dir / "checkpoint.pt", map_location="cpu", weights_only=True)["step"] == 2
    # motion_readout.py on the trial's run: the same detections read out with each pose variant
    out = tmp_path / "readout.json"
    p = run([sys.executable, "benchmarks/motion_readout.py", run_dir, "--train-data", data, "--eval-data", data,
             "--out", out], 300)  # fmt: skip
    assert p.returncode == 0, p.output
    (rows,) = json.loads(out.read_text())["runs"].values()
    variants = ("as_written", "rotation", "snap", "rotation_snap", "gt_pose", "gt_pose_snap")
    variants += ("oracle", "oracle_gt_pose", "refined", "refined_snap")
    assert set(rows) == {f"model/{v}" for v in variants} | {
        f"MostFreq/{v}" for v in ("as_written", "rotation", "refined", "gt_pose")
    }
    assert len({r["PDet"] for r in rows.values()}) == 1  # the same detections in every row
    # the oracle with the GT pose: every matched detection has the right type, axis and origin
    oracle = rows["model/oracle_gt_pose"]
    assert oracle["PDet+MA"] == oracle["PDet+MAO"] == oracle["PDet"], oracle  # (a tiny run may find none: below)
    assert "| OpdRcnn-O | the GT pose (diagnostic) |" in out.with_suffix(".md").read_text()
    # the pose per run, as predicted and refined: medians of errors that are angles, shares in 0..100
    readout_json = json.loads(out.read_text())
    for kind in ("pose", "pose_refined"):
        (pose,) = readout_json[kind].values()
        assert pose["images"] > 0 and 0.0 <= pose["within_10_deg"] <= 100.0
        assert all(0.0 <= pose[k] <= 180.0 for k in ("rotation_deg", "azimuth_deg", "elevation_deg", "roll_deg"))
    assert ", refined by the depth |" in out.with_suffix(".md").read_text()
    # per test object: every (object, category) with GT parts, the same matches in every row, shares in 0..100
    (objects,) = json.loads(out.read_text())["by_object"].values()
    test = json.loads((data / "annotations" / "MotionNet_test.json").read_text())
    assert sum(c["gt"] for c in objects["model/as_written"].values()) == len(test["annotations"])
    assert len({json.dumps({k: c["matched"] for k, c in v.items()}) for v in objects.values()}) == 1
    cells = [c for v in objects.values() for c in v.values()]
    assert all((c["type_axis_ok"] is None) == (c["matched"] == 0) for c in cells)
    assert "Per test object and category" in out.with_suffix(".md").read_text()
    # the GT parts as detections: every part matched, every motion right
    sys.path.insert(0, str(REPO / "benchmarks"))
    import motion_readout

    from opdsynth.learn.evaluation.baselines import gt_detections
    from opdsynth.learn.evaluation.evaluator import EvalConfig
    from opdsynth.learn.evaluation.ground_truth import GroundTruth

    gt = GroundTruth.from_dir(data, "test")
    perfect = motion_readout.by_object(gt, gt_detections(gt), EvalConfig(coco_metrics=False))
    assert perfect and all(c["matched"] == c["gt"] > 0 and c["type_axis_ok"] == 100.0 for c in perfect.values())
    assert all(key.startswith("301/") for key in perfect), perfect  # grouped by the test object's model id
    # each GT part as a detection is matched to its own annotation; the oracle then gives it that part's motion
    # (its type too), mapped to the camera by the detection's pose (`oracle`) or by the GT pose
    dets = gt_detections(gt)
    matched = motion_readout.matched_annotations(dets, gt, EvalConfig(coco_metrics=False))
    assert sorted(matched) == list(range(len(dets))) and sorted(a["id"] for a in matched.values()) == sorted(
        a["id"] for a in test["annotations"]
    )
    import numpy as np

    from opdsynth.dataset.reader import extrinsic_matrix, motion_cam
    from opdsynth.dataset.records import col_major

    roll = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])  # the pose turned 90 degrees in roll
    turned = []
    for d in dets:
        pose = extrinsic_matrix(gt.coco.imgs[d["image_id"]])
        pose[:3, :3] = pose[:3, :3] @ roll
        flipped = "translation" if d["motion"]["type"] == "rotation" else "rotation"
        turned.append(dict(d, extrinsic=col_major(pose), motion=dict(d["motion"], type=flipped, axis=[1.0, 0, 0])))
    for variant in ("oracle", "oracle_gt_pose"):
        read = motion_readout.readout(turned, gt, variant, matched)
        for i, r in enumerate(read):
            axis_gt = np.asarray(motion_cam(matched[i]["motion"])[0])
            expected = roll.T @ axis_gt if variant == "oracle" else axis_gt
            assert r["motion"]["type"] == matched[i]["motion"]["type"]
            assert np.allclose(r["motion"]["axis"], expected / np.linalg.norm(expected), atol=1e-6), (variant, i)
        shares = [
            c["type_axis_ok"] for c in motion_readout.by_object(gt, read, EvalConfig(coco_metrics=False)).values()
        ]
        assert (min(shares) < 100.0) if variant == "oracle" else shares == [100.0] * len(shares), (variant, shares)
    with pytest.raises(ValueError, match="matched annotations"):
        motion_readout.readout(turned, gt, "oracle")
    assert (run_dir / "predictions_data.json").is_file()  # kept: a second readout predicts nothing
    # detection_readout.py on the same run: every detection scoring >= 0 has one kind, recall by size
    out = tmp_path / "detections.json"
    p = run([sys.executable, "benchmarks/detection_readout.py", run_dir, "--eval-data", data, "--score", "0",
             "--out", out], 300)  # fmt: skip
    assert p.returncode == 0, p.output
    (read,) = json.loads(out.read_text())["runs"].values()
    kept = json.loads((run_dir / "predictions_data.json").read_text())["predictions"]
    assert sum(read["detections"].values()) == len(kept) and read["gt_parts"] == len(test["annotations"])
    assert sum(b["parts"] for b in read["recall_by_size_px"].values()) == len(test["annotations"])
    assert "| part | wrong_category | duplicate | fragment | background |" in out.with_suffix(".md").read_text()
    # by object: every test object, its parts, and (single objects) its images, PDet and kinds per image
    models = {im["opdsynth"]["model_id"] for im in test["images"]}
    assert set(read["by_object"]) == {str(m) for m in models}
    assert sum(o["gt_parts"] for o in read["by_object"].values()) == len(test["annotations"])
    assert sum(o["images"] for o in read["by_object"].values()) == len(test["images"])
    for model_id, o in read["by_object"].items():  # --score 0: each of the object's detections has one kind
        mine = [d for d in kept if str(gt.coco.imgs[d["image_id"]]["opdsynth"]["model_id"]) == model_id]
        assert sum(o["per_image"].values()) * o["images"] == pytest.approx(len(mine))
        assert o["PDet"] is None or 0.0 <= o["PDet"] <= 100.0
    assert "| object | category | images | GT parts | PDet |" in out.with_suffix(".md").read_text()
    # a test-time NMS IoU: at the checkpoint's own (the preset's) the predictions kept above; at 0.05 no two
    # detections of one category in an image overlap by more; a prediction file does not read the option (refused)
    import detection_readout

    own = str(torch.load(run_dir / "checkpoint.pt", map_location="cpu", weights_only=True)["model_config"]["nms_thresh"])  # fmt: skip
    for iou in (own, "0.05"):
        p = run([sys.executable, "-m", "opdsynth_cli.main", "predict", "--checkpoint", run_dir, "--data", data,
                 "--nms-iou", iou, "--out", tmp_path / f"nms{iou}.json"], 300)  # fmt: skip
        assert p.returncode == 0, p.output
    assert json.loads((tmp_path / f"nms{own}.json").read_text()) == kept
    tight = json.loads((tmp_path / "nms0.05.json").read_text())
    assert tight, "no detection at all: the NMS check would be empty"
    for image_id, dets in detection_readout.by_image(tight).items():
        for c in {d["category_id"] for d in dets}:
            same = [d["bbox"] for d in dets if d["category_id"] == c]
            iou_matrix = detection_readout.box_iou(same, same)
            assert (iou_matrix[~np.eye(len(same), dtype=bool)] <= 0.05 + 1e-6).all(), (image_id, c)
    p = run([sys.executable, "-m", "opdsynth_cli.main", "evaluate", "--data", data, "--predictions",
             tmp_path / "nms0.05.json", "--nms-iou", "0.3"], 120)  # fmt: skip
    assert p.returncode == 2 and "--nms-iou" in p.stderr, p.output
    p = run([sys.executable, "-m", "opdsynth_cli.main", "predict", "--checkpoint", run_dir, "--data", data,
             "--nms-iou", "0", "--out", tmp_path / "x.json"], 120)  # fmt: skip
    assert p.returncode == 2 and "nms_thresh (--nms-iou) must be in (0, 1], got 0" in p.stderr, p.output
    # pose_refine_trial.py: every variant on the selection and evaluation sets, the grid point chosen by +MA, with
    # and without the test-time flip (the mirror reading kept beside the run)
    out = tmp_path / "pose_refine.json"
    p = run([sys.executable, "benchmarks/pose_refine_trial.py", run_dir, "--train-data", data, "--select-data", data,
             "--eval", data, "--gate", "15,30", "--prior", "0.1", "--flip", "keep,mean", "--out", out], 300)  # fmt: skip
    assert p.returncode == 0, p.output
    trial = json.loads(out.read_text())
    (scored,) = trial["by_run"].values()
    assert set(scored) == {"select", f"eval {data.name}"}
    grid = {f"refined, snapped: gate {g}, prior 0.1" for g in (15, 30)}
    flipped = {f"flip ({s}), {n}" for n in grid for s in ("keep", "mean", "mean, scores only")}
    plain = {"as written", "snapped", "refined (default)", "flip (keep), snapped"}
    assert set(scored["select"]) == plain | {"flip (mean), snapped"} | grid | flipped
    assert trial["chosen"] in grid | flipped
    same = [r["PDet"] for n, r in scored["select"].items() if n in plain | grid or n.startswith("flip (keep)")]
    assert len(set(same)) == 1  # the same detections and scores in every variant that keeps the image's scores
    assert (run_dir / f"predictions_{data.name}_mirror.json").is_file()
    assert f"**{trial['chosen']}**" in out.with_suffix(".md").read_text()
    # nms_trial.py: each IoU's scores on the selection split, the IoU chosen by its mean PDet
    out = tmp_path / "nms.json"
    p = run([sys.executable, "benchmarks/nms_trial.py", run_dir, "--select-data", data, "--select-split", "test",
             "--iou", f"{own},0.05", "--out", out], 300)  # fmt: skip
    assert p.returncode == 0, p.output
    trial = json.loads(out.read_text())
    (per_iou,) = trial["runs"].values()
    assert per_iou[own]["data test"]["detections"] == len(kept)
    assert per_iou["0.05"]["data test"]["detections"] == len(tight)
    best = max(("0.05", own), key=lambda i: (per_iou[i]["data test"]["PDet"], -float(i)))
    assert (
        trial["chosen_iou"] == float(best)
        and f"| {float(best):g} (chosen) |" in out.with_suffix(".md").read_text()
    )
    p = run([sys.executable, "benchmarks/nms_trial.py", run_dir, "--select-data", data, "--iou", "0.5,1.5",
             "--out", out], 60)  # fmt: skip
    assert p.returncode == 2 and "each must be in (0, 1]" in p.stderr, p.output
    p = run([sys.executable, "benchmarks/nms_trial.py", run_dir, "--select-data", data, "--select-split", "test",
             "--select-images", "1", "--iou", "0.5", "--out", out], 300)  # fmt: skip
    assert p.returncode == 0, p.output
    (per_iou,) = json.loads(out.read_text())["runs"].values()
    assert per_iou["0.5"]["data test"]["images"] == 1  # a seeded subset of the selection split

    scene = {  # two objects in one room image: a part of each, one found
        "images": [{"id": 1, "label": "Scene", "opdsynth": {"scene_id": 7}}],
        "annotations": [
            {"image_id": 1, "bbox": [0, 0, 10, 10], "category_id": 1, "model_id": 11},
            {"image_id": 1, "bbox": [40, 40, 10, 10], "category_id": 2, "model_id": 22},
        ],
    }
    got = detection_readout.by_object(scene, [{"image_id": 1, "bbox": [0, 0, 10, 9], "category_id": 1, "score": 0.9}], 0.5)  # fmt: skip
    assert got == {
        "11": {"label": None, "gt_parts": 1, "recall": 100.0},
        "22": {"label": None, "gt_parts": 1, "recall": 0.0},
    }

    parts = [{"bbox": [0, 0, 10, 10], "category_id": 1}, {"bbox": [20, 20, 10, 10], "category_id": 2}]
    dets = [
        {"bbox": [0, 0, 10, 10], "category_id": 1, "score": 0.9},  # the first part
        {"bbox": [1, 0, 10, 10], "category_id": 1, "score": 0.8},  # the first part again
        {"bbox": [20, 20, 10, 10], "category_id": 1, "score": 0.7},  # the second, as the wrong category
        {"bbox": [0, 0, 4, 4], "category_id": 1, "score": 0.6},  # a piece of the first
        {"bbox": [50, 50, 5, 5], "category_id": 3, "score": 0.95},  # nothing
    ]
    assert detection_readout.classify(parts, dets) == [
        "part",
        "duplicate",
        "wrong_category",
        "fragment",
        "background",
    ]
    assert detection_readout.classify([], dets[:1]) == ["background"]


def test_same_pixels_script(tmp_path):
    """benchmarks/same_pixels.py (docs/scaling.md): a copy whose PNGs are re-encoded otherwise is the same; one
    pixel or one annotation byte changed is not (exit 1)."""
    a = write_fixture_dataset(tmp_path / "a", size=32, views=1, models={"train": (101,), "test": (301,)})
    b = tmp_path / "b"
    shutil.copytree(a, b)
    png = next((b / "train").glob("*.png"))
    img = cv2.imread(str(png), cv2.IMREAD_UNCHANGED)
    cv2.imwrite(str(png), img, [cv2.IMWRITE_PNG_COMPRESSION, 9])  # other bytes, the same pixels
    out = tmp_path / "same.json"
    p = run([sys.executable, "benchmarks/same_pixels.py", a, b, "--json", out], 120)
    assert p.returncode == 0 and p.stdout.startswith("same pixels and annotations"), p.output
    res = json.loads(out.read_text())
    assert res["same"] and res["pngs"] > 0 and res["png_bytes_before"] != res["png_bytes_after"], res
    img[0, 0] = img[0, 0] ^ 1
    cv2.imwrite(str(png), img)
    ann = next((b / "annotations").glob("*.json"))
    ann.write_text(ann.read_text() + " ")
    p = run([sys.executable, "benchmarks/same_pixels.py", a, b, "--json", out], 120)
    res = json.loads(out.read_text())
    assert p.returncode == 1 and res["pixels_differ"] == [str(png.relative_to(b))], p.output
    assert res["json_differ"] == [str(ann.relative_to(b))], res


def test_png_encoders_script(tmp_path):
    """benchmarks/png_encoders.py (docs/scaling.md) on the fixture dataset: every importable candidate is timed,
    opdsynth's writer and OpenCV decode to the same pixels."""
    data = write_fixture_dataset(tmp_path / "d", size=32, views=1, models={"train": (101,), "test": (301,)})
    out = tmp_path / "enc.json"
    p = run([sys.executable, "benchmarks/png_encoders.py", data, "--images", "2", "--json", out], 300)
    assert p.returncode == 0, p.output
    rows = json.loads(out.read_text())["rows"]
    for name in ("opdsynth writer, zlib-ng 1, none", "opdsynth writer, zlib-ng 1, up", "cv2 level 1, up"):
        for kind in ("colour", "depth"):
            assert rows[name][kind]["same_pixels"] and rows[name][kind]["kib"] > 0, (name, kind, rows[name])


# ---- the `opdsynth` commands of the README and the guide ---------------------------------------------------------

# Commands of the docs' code blocks that cannot run on one machine in a test, and the test that runs them instead.
RUN_ELSEWHERE = {
    "--ray-address": "tests/test_ray_cluster.py::test_cluster_survives_losing_a_node (a two-node cluster here)",
}
# Placeholders of the docs' commands -> what the tiny runs read: the seven samples stand for a PartNet-Mobility folder
# (`{data}`); the other paths are relative, inside the run's own folder.
PLACEHOLDERS = {
    "~/data/partnet-mobility": "{data}",
    "/shared/pm": "{data}",
    "REAL30": "{data}",
    "/shared/out": "out/shared",
    "${SLURM_ARRAY_TASK_ID}": "0",
}
# appended to each command (the last of a repeated option wins): the smallest run that still does the job
TINY = {
    "render": ["--size", "64", "--views", "1", "--workers", "0"],
    "render_objects": ["--random-states", "0", "--backgrounds-per-image", "0"],
    "render_scenes": ["--scenes", "1", "--scene-states", "1", "--distractors", "1"],
    "train": [
        "--steps",
        "2",
        "--batch-size",
        "1",
        "--select-images",
        "2",
        "--num-workers",
        "0",
        "--device",
        "cpu",
    ],
    "predict": ["--device", "cpu"],
    "predict_split": ["--num-workers", "0", "--batch-size", "1"],
}


def docs_commands() -> dict[str, list[list[str]]]:
    """Every `opdsynth ...` line in the code blocks of the README and the guide, by page, in order (continuation
    lines joined, comments and a trailing `&` dropped), as argument lists without `opdsynth`."""
    import shlex

    pages = {}
    for doc in DOCS:
        commands, in_code, pending = [], False, ""
        for line in doc.read_text().splitlines():
            if line.startswith("```"):
                in_code = not in_code
                continue
            if not in_code:
                continue
            line = pending + line
            if line.rstrip().endswith("\\"):
                pending = line.rstrip()[:-1] + " "
                continue
            pending = ""
            if not line.startswith("opdsynth "):
                continue
            args = shlex.split(line, comments=True)
            if args and args[-1] == "&":
                args = args[:-1]
            if args and args[0] == "opdsynth":
                commands.append(args[1:])
        if commands:
            pages[str(doc.relative_to(REPO))] = commands
    return pages


def test_every_opdsynth_command_in_the_docs_parses():
    """Each command exists and takes the options and values the docs give it (click parses it as the shell would
    pass it), without running it."""
    import typer

    from opdsynth_cli.main import app

    root = typer.main.get_command(app)
    pages = docs_commands()
    assert {"README.md", "docs/how-to/partnet-mobility.md", "docs/how-to/training.md"} <= set(pages), pages
    bad = []
    for page, commands in pages.items():
        for args in commands:
            if args == ["--version"]:
                continue
            try:
                command = root.commands[args[0]]
                command.make_context(args[0], args[1:])
            except Exception as e:  # noqa: BLE001 - each bad command is listed with its reason
                bad.append(f"{page}: opdsynth {' '.join(args)}: {type(e).__name__}: {e}")
    assert not bad, "\n".join(bad)


def _tiny(args: list[str], data: Path, here: Path) -> list[str] | None:
    """The command with its placeholders replaced and tiny settings added; None when another test runs it."""
    if any(flag in args for flag in RUN_ELSEWHERE):
        return None
    out = []
    for a in args:
        for text, value in PLACEHOLDERS.items():
            a = a.replace(text, value.format(data=data))
        out.append(a)
    if any("<image>" in a for a in out):  # the first test image of the dataset that the command names
        pattern = next(a for a in out if "<image>" in a and "/test/" in a)
        stem = sorted((here / pattern.split("<image>")[0]).glob("*.png"))[0].stem
        out = [a.replace("<image>", stem) for a in out]
    command = out[0]
    if command == "render":
        out += TINY["render"] + TINY["render_scenes" if "--scenes" in out else "render_objects"]
    elif command in ("train", "predict"):
        out += TINY[command] + (TINY["predict_split"] if command == "predict" and "--data" in out else [])
    return out


@pytest.fixture(scope="module")
def docs_demo(tmp_path_factory, require_renderer) -> Path:
    """`out/demo` for the pages that start from `make demo`'s render: the 11 objects, tiny."""
    out = tmp_path_factory.mktemp("docs_demo") / "demo"
    tiny = [
        "--size",
        "64",
        "--views",
        "1",
        "--random-states",
        "0",
        "--backgrounds-per-image",
        "0",
        "--workers",
        "0",
    ]
    p = run([Path(sys.executable).parent / "opdsynth", "render", "--objects", "demo", "--out", out, *tiny], 300)
    assert p.returncode == 0, p.output
    return out


@pytest.mark.render
@pytest.mark.timeout(900)
@pytest.mark.parametrize("page", sorted(docs_commands()))
def test_every_opdsynth_command_in_the_docs_runs_tiny(page, docs_demo, samples_root, tmp_path):
    """The page's commands in order, in a folder of their own (its relative paths land there; `out/demo` is the
    demo's tiny render), each with tiny settings added; each must exit 0."""
    here = tmp_path / "here"
    (here / "out").mkdir(parents=True)
    (here / "out" / "demo").symlink_to(docs_demo)
    opdsynth = Path(sys.executable).parent / "opdsynth"
    ran = 0
    for args in docs_commands()[page]:
        tiny = _tiny(args, samples_root, here)
        if tiny is None:
            continue
        p = subprocess.run(
            [str(opdsynth), *tiny], cwd=here, capture_output=True, text=True, timeout=600,
            env={**os.environ, "COLUMNS": "200"},
        )  # fmt: skip
        assert p.returncode == 0, f"opdsynth {' '.join(tiny)}\n{p.stdout[-3000:]}\n{p.stderr[-3000:]}"
        ran += 1
    assert ran, page


@pytest.mark.timeout(300)
def test_bench_suite_times_a_target_and_writes_its_row(tmp_path):
    one = "tests/test_docs.py::test_one_version_everywhere"
    cmd = [sys.executable, "benchmarks/bench_suite.py", "--targets", "test-fast", "--test-args", one]
    p = run([*cmd, "--workers", "0", "--out", tmp_path], 280)
    assert p.returncode == 0, p.output
    body = json.loads((tmp_path / "suite_times.json").read_text())
    (row,) = body["rows"]
    assert row["returncode"] == 0 and row["workers"] == 0 and row["target_s"] == 240, row
    assert row["pytest_summary"].startswith("1 passed"), row
    assert 0 < row["wall_s"] and 0 < row["cpu_s"], row  # the CPU of make and the pytest it started
    assert "| `make test-fast` |" in (tmp_path / "suite_times.md").read_text()
