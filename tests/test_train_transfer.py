"""benchmarks/transfer.py end to end at tiny settings: the seven samples and seven own objects rendered at
64 px, three 2-step trainings for each of two seeds (the cpu preset: ImageNet MobileNetV2), the table with its
spread over the seeds, the learning curve and `opdsynth predict` of a real test image."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest
from complete_labels_checks import assert_complete_labels_restore_nothing
from PIL import Image
from unseen_look_checks import assert_same_labels_other_pixels

pytestmark = pytest.mark.render
REPO = Path(__file__).resolve().parents[1]


@pytest.mark.slow
def test_transfer_benchmark_end_to_end(require_renderer, samples_root, tmp_path):
    out = tmp_path / "transfer"
    tiny = {
        "--size": 64, "--real-views": 1, "--real-random-states": 1, "--real-backgrounds": 0, "--own-count": 8,
        "--own-views": 1, "--own-random-states": 1, "--own-backgrounds": 0, "--steps": 2, "--batch-size": 2,
        "--warmup-steps": 1, "--representation-size": 64, "--box-batch-size-per-image": 16, "--select-images": 3,
        "--select-every": 1, "--select-max": 2,
    }  # fmt: skip
    cmd = [sys.executable, str(REPO / "benchmarks" / "transfer.py"), "--out", str(out)]
    cmd += ["--real-root", str(samples_root), "--device", "cpu", "--seeds", "0,1", "--fpn-channels", "16"]
    cmd += ["--render-workers", "0"]  # tiny renders: no pool of renderer processes
    cmd += [str(a) for kv in tiny.items() for a in kv]
    run = subprocess.run(cmd, cwd=REPO, capture_output=True, text=True, check=False)
    assert run.returncode == 0, run.stdout[-3000:] + run.stderr[-3000:]
    results = json.loads((out / "results.json").read_text())
    for name in ("real", "own"):  # --render-workers reached each render
        assert json.loads((out / f"data_{name}" / "report.json").read_text())["timings"]["workers"] == 0
    assert results["settings"]["steps"] == 2 and results["settings"]["size"] == 64
    # "both" holds exactly the train images of the two sets
    train = {k: results["counts"][k]["train"]["images"] for k in ("real", "own", "both")}
    assert train["both"] == train["real"] + train["own"] > 0
    assert results["seeds"] == [0, 1] and set(results["by_seed"]) == {"0", "1"}
    assert results["resumed_from"] == {}  # every run trained in one go
    assert results["settings"]["backbone"] == "mobilenet_v2" and results["settings"]["pretrained"] == "imagenet"
    for name in ("real", "own", "both"):
        for run_dir in (name, f"{name}_seed1"):
            assert (out / "runs" / run_dir / "log.csv").read_text().count("\n") == 3  # header and two steps
        assert list(results["evaluations"][name]) == ["real", "real_unseen_look", "own"]
        for eval_name in ("real", "real_unseen_look", "own"):
            ev = results["evaluations"][name][eval_name]
            if ev["images"] == 0:
                continue
            assert set(ev["rows"]) == {"OpdRcnn-O", "MostFreq", "RandMot"}
            assert all(0.0 <= (row["PDet"] or 0.0) <= 100.0 for row in ev["rows"].values())
            if ev["extrinsic"] is not None:  # OpdRcnn-O's camera pose, over the images with a detection
                e = ev["extrinsic"]
                assert 0 < e["images"] <= ev["images"] and 0.0 <= e["rotation_deg_median"] <= 180.0
                assert 0.0 <= e["rotation_within_10deg"] <= 1.0 and e["centre_m_median"] >= 0.0
            # MostFreq keeps the model's detections and categories: the same PDet
            assert ev["rows"]["MostFreq"]["PDet"] == pytest.approx(ev["rows"]["OpdRcnn-O"]["PDet"])
    table = (out / "transfer.md").read_text()
    assert table.count("| OpdRcnn-O |") >= 3 and "PDet" in table and "2 seeds" in table
    # each cell: mean ± sample sd (min-max) of the two seeds' values
    row = results["by_seed"]
    pdets = [row[k]["own"]["own"]["rows"]["OpdRcnn-O"]["PDet"] for k in ("0", "1")]
    assert None not in pdets  # the own test split has parts: PDet is a number
    mean = sum(pdets) / 2
    assert f"{mean:.1f} ± {abs(pdets[0] - pdets[1]) / 2**0.5:.1f} ({min(pdets):.1f}-{max(pdets):.1f})" in table
    curve = Image.open(out / "learning_curve.png")
    assert curve.size == (1200, 440) and curve.info["Software"].startswith("Matplotlib")
    assert all(Image.open(out / f"predict_{n}.png").size[0] >= 256 for n in ("real", "own", "both"))
    assert "| real (2) | real" in run.stdout
    # the unseen look: the real test split's files and labels, other pixels; its seed and ranges recorded
    assert_same_labels_other_pixels(out / "data_real", out / "data_real_unseen_look")
    assert results["unseen_look"]["seed"] == 7919 and results["unseen_look"]["hue_deg"] == 20.0
    assert "| real (2) | real_unseen_look (" in table
    assert Image.open(out / "unseen_look_preview.png").size[1] == 2 * 2 * 64
    assert (out / "runs" / "own_seed1" / "checkpoint.pt").is_file()
    # benchmarks/complete_labels.py on this folder: the samples have no fixed drawer or door, so nothing is
    # restored, the real objects render as data_real (its report's settings, no flag) and score the same
    assert_complete_labels_restore_nothing(out / "runs" / "own", out, tmp_path / "labels", "real")


@pytest.mark.slow
def test_a_stopped_training_run_resumes_from_its_checkpoint_and_a_finished_one_is_kept(tmp_path, capsys):
    """transfer.py's train_one (the benchmarks' runs take an hour each): a run stopped after its checkpoint at
    step 2 of 4 goes on from there when the benchmark is run again, a finished one is not trained again, and a
    run of another config starts over; evaluate_model predicts a run's checkpoint once."""
    import dataclasses

    import torch
    from fixtures_dataset import write_fixture_dataset

    from opdsynth.learn.configs import TrainConfig
    from opdsynth.learn.train import TrainProgress, train

    sys.path.insert(0, str(REPO / "benchmarks"))
    import transfer

    models = {"train": (101,), "valid": (201,), "test": (301,)}
    data = write_fixture_dataset(tmp_path / "data", size=64, views=2, models=models)
    config = TrainConfig(
        data_dir=data, out_dir=tmp_path / "run", backbone="resnet18", pretrained="none", steps=4, stages=1,
        select_every=100, select_images=1, checkpoint_every=2, num_workers=0, representation_size=64,
        box_batch_size_per_image=16, fpn_channels=16, mask_head_channels=(16,), warmup_steps=1,
    )  # fmt: skip

    def stop_at_step_3(event) -> None:
        if isinstance(event, TrainProgress) and event.step == 3:
            raise KeyboardInterrupt  # as Ctrl-C or a killed machine: the checkpoint of step 2 stays

    with pytest.raises(KeyboardInterrupt):
        train(config, progress=stop_at_step_3)
    assert transfer._run_state(tmp_path / "run", config) == ("partial", 2)
    capsys.readouterr()
    assert transfer.train_one("tiny", config) > 0
    out = capsys.readouterr().out
    assert "[tiny] resuming from its checkpoint at step 2 of 4" in out
    assert "[tiny] step 3/4 " in out  # the first step of this process is reported (its ETA counts from it)
    marker = json.loads((tmp_path / "run" / transfer.TRAINED).read_text())
    assert marker["steps"] == 4 and marker["resumed_from"] == 2
    assert transfer.resumed_steps([tmp_path / "run"]) == {"run": 2}  # results.json's resumed_from
    ckpt = torch.load(tmp_path / "run" / "checkpoint.pt", map_location="cpu", weights_only=True)
    assert ckpt["step"] == 4
    assert transfer._run_state(tmp_path / "run", config) == ("complete", 4)
    assert transfer.train_one("tiny", config) == 0.0 and "trained already" in capsys.readouterr().out
    (tmp_path / "run" / transfer.TRAINED).unlink()  # a run made before trained.json: complete when every step is
    assert transfer._run_state(tmp_path / "run", config) == ("complete", 4)
    other = dataclasses.replace(config, lr=config.lr / 2)
    assert transfer._run_state(tmp_path / "run", other) == ("none", 0)
    # a run of a version before a TrainConfig field existed: the same run at that field's default only
    older = dict(ckpt, config={k: v for k, v in ckpt["config"].items() if k != "extrinsic_rotation"})
    torch.save(older, tmp_path / "run" / "checkpoint.pt")
    assert transfer._run_state(tmp_path / "run", config) == ("complete", 4)
    assert transfer._run_state(
        tmp_path / "run", dataclasses.replace(config, extrinsic_rotation="gram_schmidt")
    ) == (
        "none",
        0,
    )
    # evaluate_model keeps the run's predictions beside its checkpoint and reuses them while the checkpoint is
    # the same; another checkpoint (a run trained again) is predicted again
    import opdsynth.learn.model.opdrcnn as opdrcnn_module
    import opdsynth.learn.predict as predict_module

    calls, builds = [], []
    real_predict, real_build = predict_module.predict_dataset, opdrcnn_module.model_from_checkpoint

    def counting_predict(*a, **k):
        calls.append(1)
        return real_predict(*a, **k)

    def counting_build(*a, **k):
        builds.append(1)
        return real_build(*a, **k)

    predict_module.predict_dataset = counting_predict
    opdrcnn_module.model_from_checkpoint = counting_build
    try:
        first = transfer.evaluate_model(tmp_path / "run", data, data, "cpu", 0)
        again = transfer.evaluate_model(tmp_path / "run", data, data, "cpu", 0)
        # reused: neither predicted nor even built again
        assert len(calls) == 1 and len(builds) == 1 and again["rows"] == first["rows"]
        assert json.loads((tmp_path / "run" / "predictions_data.json").read_text())["key"]["indices"] is None
        torch.save(ckpt, tmp_path / "run" / "checkpoint.pt")  # a new file: its time differs
        transfer.evaluate_model(tmp_path / "run", data, data, "cpu", 0)
        assert len(calls) == 2 and len(builds) == 2
    finally:
        predict_module.predict_dataset = real_predict
        opdrcnn_module.model_from_checkpoint = real_build
    # the learning curve's colours: one hue per set, its seeds lighter in turn, every run its own colour
    colours = transfer.run_colours(["own", "own_seed1", "own_seed2", "real", "real_seed1"])
    assert colours["own"] == transfer.COLOURS["own"] and len(set(colours.values())) == 5
    assert all(
        a <= b for a, b in zip(colours["own"], colours["own_seed1"], strict=True)
    )  # lighter, channel by channel
    assert all(a <= b for a, b in zip(colours["own_seed1"], colours["own_seed2"], strict=True))
    # the data a run trained on (train_data.json, written before it trains): the same settings on other data (another
    # look, other objects) are another run, trained from step 0, not resumed and not taken as done
    run_dir = tmp_path / "run"
    assert json.loads((run_dir / transfer.TRAIN_DATA).read_text()) == transfer.data_fingerprint(data)
    assert transfer._run_state(run_dir, config) == ("complete", 4)
    train_json = data / "annotations" / "MotionNet_train.json"
    coco = json.loads(train_json.read_text())
    coco["info"] = {**coco.get("info", {}), "description": "rendered again"}
    train_json.write_text(json.dumps(coco))
    assert transfer._run_state(run_dir, config) == ("none", 0)
    capsys.readouterr()
    assert transfer.train_one("tiny", config) > 0
    out = capsys.readouterr().out
    assert "resuming" not in out and "[tiny] step 1/4 " in out
    assert json.loads((run_dir / transfer.TRAINED).read_text())["resumed_from"] is None
    assert transfer._run_state(run_dir, config) == ("complete", 4)


def test_a_kept_folder_of_other_own_objects_is_refused(tmp_path, monkeypatch):
    """transfer.py and transfer_scenes.py reuse a kept --out's own objects only when they were made with the
    --own-count and --seed asked for; other ones are refused, never read in their place."""
    sys.path.insert(0, str(REPO / "benchmarks"))
    import transfer

    made = []
    monkeypatch.setattr(transfer, "opdsynth", lambda *args: made.append(args) or 0)
    root = tmp_path / "own_objects"
    root.mkdir()
    (root / "generated_truth.json").write_text(json.dumps({"seed": 0, "objects": [{}, {}, {}]}))
    assert transfer.make_own_objects(root, 3, 0) == root and made == []  # kept: not made again
    with pytest.raises(ValueError, match=r"holds 3 own objects of seed 0, asked for 5 of seed 0 \(--own-count"):
        transfer.make_own_objects(root, 5, 0)
    with pytest.raises(ValueError, match="holds 3 own objects of seed 0, asked for 3 of seed 1"):
        transfer.make_own_objects(root, 3, 1)
    transfer.make_own_objects(tmp_path / "new", 4, 2)  # none there: made
    assert made == [("make-objects", "--count", 4, "--seed", 2, "--out", tmp_path / "new")]
