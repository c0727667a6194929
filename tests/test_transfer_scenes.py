"""benchmarks/transfer_scenes.py end to end at tiny settings: twelve own objects in six rooms (plain and --randomize
full) and alone, the seven samples in three rooms and alone, all at 64 px; four 2-step trainings on the same
number of images (OPDMulti's arm fine-tuned from the single-object run's weights), twelve evaluations, the tables
and the unseen look's images."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest
from complete_labels_checks import assert_complete_labels_restore_nothing
from PIL import Image
from unseen_look_checks import assert_same_labels_other_pixels

REPO = Path(__file__).resolve().parents[1]


@pytest.mark.render
@pytest.mark.slow
@pytest.mark.timeout(900)
def test_transfer_scenes_end_to_end(require_renderer, samples_root, tmp_path):
    out = tmp_path / "study"
    tiny = {
        "--size": 64, "--own-count": 12, "--own-scenes": 6, "--real-scenes": 3, "--scene-views": 1,
        "--scene-states": 1, "--distractors": 1, "--own-distractors": 2, "--own-object-views": 1, "--own-object-states": 1,
        "--own-object-backgrounds": 0, "--real-object-views": 1, "--real-object-states": 1,
        "--real-object-backgrounds": 0, "--steps": 2,
    }  # fmt: skip
    cmd = [sys.executable, str(REPO / "benchmarks" / "transfer_scenes.py"), "--out", str(out)]
    cmd += ["--real-root", str(samples_root), "--device", "cpu", "--render-workers", "0"]  # tiny: no pool
    cmd += [str(a) for kv in tiny.items() for a in kv]
    for kv in ("representation_size=64", "box_batch_size_per_image=16", "select_images=3", "select_every=1",
               "select_max=2", "warmup_steps=1", "fpn_channels=16"):  # fmt: skip
        cmd += ["--train", kv]
    run = subprocess.run(cmd, cwd=REPO, capture_output=True, text=True, check=False)
    assert run.returncode == 0, run.stdout[-3000:] + run.stderr[-3000:]
    results = json.loads((out / "results.json").read_text())
    for data in ("own_scenes", "own_scenes_full", "own_objects_all", "real_scenes", "real_objects"):
        report = json.loads((out / f"data_{data}" / "report.json").read_text())
        assert report["timings"]["workers"] == 0, data  # --render-workers reached each render
        if "scenes" in data:  # --own-distractors for the own (training) rooms, --distractors for the real ones
            assert report["config"]["job"]["config"]["distractors"] == (1 if data == "real_scenes" else 2), data
    arms = ("own_scenes", "own_objects", "own_scenes_full", "objects_then_scenes")
    evals = ("real_scenes", "real_scenes_unseen_look", "real_objects")
    assert results["train_sets"] == list(arms)
    assert results["settings"]["steps"] == 2 and results["settings"]["train_minutes"] is None
    assert results["settings"]["representation_size"] == 64 and results["study_settings"]["size"] == 64
    # the same number of training images for every arm, and every real image is a test image
    n = results["train_images"]
    assert n > 0 and all(results["counts"][a]["train"]["images"] == n for a in arms[:3])
    import torch

    start = torch.load(out / "runs" / "own_objects" / "checkpoint.pt", map_location="cpu", weights_only=True)
    tuned = torch.load(
        out / "runs" / "objects_then_scenes" / "checkpoint.pt", map_location="cpu", weights_only=True
    )
    assert tuned["config"]["pretrained"] == str(out / "runs" / "own_objects" / "checkpoint.pt")
    assert (
        tuned["config"]["data_dir"] == str(out / "data_own_scenes") or "own_scenes" in tuned["config"]["data_dir"]
    )
    assert tuned["channel_mean"] == start["channel_mean"]  # the normalisation it started from
    frozen = "backbone.body.0.0.weight"  # frozen stem: still the start's weights
    assert torch.equal(tuned["model"][frozen], start["model"][frozen])
    for name in evals:
        c = results["counts"][name]
        assert c["test"]["images"] > 0 and c["train"]["images"] == c["valid"]["images"] == 0
    assert results["counts"]["real_scenes"] == results["counts"]["real_scenes_unseen_look"]
    for arm in arms:
        assert (out / "runs" / arm / "log.csv").read_text().count("\n") == 3  # header and two steps
        assert set(results["evaluations"][arm]) == set(evals)
        for ev in results["evaluations"][arm].values():
            assert ev["steps_trained"] == 2 and set(ev["rows"]) == {"OpdRcnn-O", "MostFreq", "RandMot"}
            assert all(0.0 <= (row["PDet"] or 0.0) <= 100.0 for row in ev["rows"].values())
    # the unseen look: the same files and labels, other pixels (written files, not links to the plain ones)
    assert_same_labels_other_pixels(out / "data_real_scenes", out / "data_real_scenes_unseen_look")
    # the tables: 12 model rows, then 36 with the baselines; the unseen look's ranges are stated
    text = (out / "transfer_scenes.md").read_text()
    assert text.count("| OpdRcnn-O |") == 24 and text.count("| MostFreq |") == 12
    assert all(f"| {arm} (2) | {name} (" in text for arm in arms for name in evals)
    assert "exposure_ev_range (-2.2, 1.8)" in text and "U(-20, 20)" in text
    # benchmarks/complete_labels.py on this study: the samples have no fixed drawer or door, so nothing is restored,
    # the rooms render as the study's and the run scores the same on both sets
    study_flags = [str(a) for k in ("--size", "--real-scenes", "--scene-views", "--scene-states", "--distractors") for a in (k, tiny[k])]  # fmt: skip
    assert_complete_labels_restore_nothing(out / "runs" / "own_scenes", out, tmp_path / "labels", "real_scenes", *study_flags)  # fmt: skip
    assert Image.open(out / "learning_curve.png").size == (1200, 440)
    assert Image.open(out / "unseen_look_preview.png").size[1] == 2 * 2 * 64
    # OPDMulti's arm from transfer.py's own-arm weights (RUNS/own): the study's own_objects arm not trained
    weights = tmp_path / "transfer_runs"
    weights.mkdir()
    (weights / "own").symlink_to(out / "runs" / "own_objects")
    cmd_ft = [*cmd, "--arms", "objects_then_scenes", "--objects-weights", str(weights), "--fine-tune-steps", "3"]
    cmd_ft += ["--eval-sets", "real_scenes"]  # the other two sets rendered (kept), not evaluated
    run = subprocess.run(cmd_ft, cwd=REPO, capture_output=True, text=True, check=False)
    assert run.returncode == 0, run.stdout[-3000:] + run.stderr[-3000:]
    results = json.loads((out / "results.json").read_text())
    assert results["train_sets"] == ["objects_then_scenes"]
    given = str(weights.resolve() / "own" / "checkpoint.pt")
    assert results["fine_tuned_from"] == {"objects_then_scenes": given}
    tuned = torch.load(
        out / "runs" / "objects_then_scenes" / "checkpoint.pt", map_location="cpu", weights_only=True
    )
    assert tuned["config"]["pretrained"] == given and tuned["step"] == 3
    assert set(results["evaluations"]["objects_then_scenes"]) == {"real_scenes"}
    assert results["evaluations"]["objects_then_scenes"]["real_scenes"]["steps_trained"] == 3
    assert "| objects_then_scenes (3) | real_scenes (" in (out / "transfer_scenes.md").read_text()
    # a kept run is read at the study's test-time settings, not its checkpoint's: the preset's flip, then none
    kept = out / "runs" / "own_scenes" / "predictions_data_real_scenes.json"
    assert "flip" in json.loads(kept.read_text())["key"]["test_time"]
    assert "with pose_refine depth, axis_snap True, test_flip True." in text
    cmd_raw = [*cmd, "--arms", "own_scenes", "--eval-sets", "real_scenes", "--train", "test_flip=False"]
    run = subprocess.run(cmd_raw, cwd=REPO, capture_output=True, text=True, check=False)
    assert run.returncode == 0, run.stdout[-3000:] + run.stderr[-3000:]
    assert (out / "runs" / "own_scenes" / "log.csv").read_text().count("\n") == 3  # not trained again
    key = json.loads(kept.read_text())["key"]["test_time"]
    assert "flip" not in key and key["pose_refine"] == "depth", key
    assert json.loads((out / "results.json").read_text())["test_time"]["test_flip"] is False


def _study(*flags: str) -> subprocess.CompletedProcess:
    cmd = [sys.executable, str(REPO / "benchmarks" / "transfer_scenes.py"), *flags]
    return subprocess.run(cmd, cwd=REPO, capture_output=True, text=True, check=False)


def test_the_fine_tuning_flags_are_refused_where_no_arm_reads_them(tmp_path):
    run = _study("--out", str(tmp_path / "s"), "--arms", "own_scenes", "--objects-weights", str(tmp_path))
    assert run.returncode == 2 and "read by objects_then_scenes only" in run.stderr, run.stderr
    run = _study("--out", str(tmp_path / "s"), "--arms", "own_scenes", "--fine-tune-steps", "5")
    assert run.returncode == 2 and "read by objects_then_scenes only" in run.stderr, run.stderr
    run = _study("--out", str(tmp_path / "s"), "--arms", "objects_then_scenes", "--objects-weights", str(tmp_path))
    assert run.returncode == 2 and f"seed 0's start {tmp_path.resolve() / 'own' / 'checkpoint.pt'}" in run.stderr
    run = _study(
        "--out", str(tmp_path / "s"), "--arms", "own_objects,objects_then_scenes", "--fine-tune-steps", "1"
    )
    assert run.returncode == 2 and "--fine-tune-steps 1: must be at least the stages (2)" in run.stderr
    run = _study("--out", str(tmp_path / "s"), "--eval-sets", "real_scenes,real_rooms")
    assert run.returncode == 2 and "--eval-sets 'real_scenes,real_rooms': choose from real_scenes," in run.stderr
    run = _study("--out", str(tmp_path / "s"), "--arms", "objects_then_scenes")
    assert run.returncode == 2 and "must be trained too (or give --objects-weights)" in run.stderr
    # --train of a field the study does not read from it: the renders', or one the study has its own option for
    run = _study(
        "--out", str(tmp_path / "s"), "--train", "randomize=full", "--train", "steps=3", "--train", "lr=0.001"
    )
    assert run.returncode == 2, run.stderr
    assert (
        "--train randomize=...: not read (a field of transfer.py's renders); --train steps=...: not read (give --steps)"
        in run.stderr
    )
    assert "lr=" not in run.stderr  # a training field is read
    assert not (tmp_path / "s").exists()  # refused before anything is written
