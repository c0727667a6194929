"""`opdsynth train`, `evaluate` and `predict` end to end on the tiny fixture (CPU, resnet18, 64 px)."""

from __future__ import annotations

import csv
import json

import pytest
import torch
from fixtures_dataset import write_fixture_dataset
from PIL import Image
from typer.testing import CliRunner

from opdsynth.train import NonFiniteLossError, TrainConfig, lr_factor, train

try:
    from opdsynth_cli.main import app
except ImportError:  # not installed yet: the same modules from the source tree
    from cli.main import app

METRIC_KEYS = {"PDet", "PDet+M", "PDet+MA", "PDet+MAO", "MDet", "MDet+MA", "MDet+MAO"}


@pytest.fixture(scope="module")
def data_dir(tmp_path_factory):
    return write_fixture_dataset(
        tmp_path_factory.mktemp("fixture"),
        size=64,
        views=2,
        models={"train": (101,), "valid": (201,), "test": (301,)},
    )


def _invoke(args: list[str]):
    result = CliRunner().invoke(app, [str(a) for a in args])
    assert result.exit_code == 0, result.output + repr(result.exception)
    return result


def test_train_evaluate_predict(data_dir, tmp_path):
    run = tmp_path / "run"
    common = [
        "--data",
        data_dir,
        "--out",
        run,
        "--model",
        "opdrcnn-o",
        "--input",
        "rgbd",
        "--backbone",
        "resnet18",
        "--batch-size",
        "2",
        "--stages",
        "2",
    ]
    _invoke(["train", *common, "--steps", "2"])
    ckpt = torch.load(run / "checkpoint.pt", map_location="cpu", weights_only=True)
    assert ckpt["step"] == 2 and ckpt["stage"] == 2 and ckpt["stage1_best"]["metric"] == "valid PDet"
    assert len(ckpt["channel_mean"]) == 4 and ckpt["model_config"]["model"] == "opdrcnn-o"
    assert (run / "stage1_best.pt").is_file()

    _invoke(["train", *common, "--steps", "3", "--resume", run / "checkpoint.pt"])
    with (run / "log.csv").open() as f:
        rows = list(csv.DictReader(f))
    assert [int(r["step"]) for r in rows] == [1, 2, 3] and [r["stage"] for r in rows] == ["1", "2", "2"]
    assert {"loss_mask", "loss_motion_axis", "loss_motion_extrinsic"} <= set(rows[0])

    pred_file = tmp_path / "pred.json"
    _invoke(["predict", "--data", data_dir, "--split", "test", "--checkpoint", run, "--out", pred_file])
    preds = json.loads(pred_file.read_text())
    assert preds and {"image_id", "category_id", "bbox", "score", "segmentation", "motion"} <= set(preds[0])
    assert isinstance(preds[0]["segmentation"]["counts"], str) and len(preds[0]["extrinsic"]) == 16
    assert preds[0]["motion"]["type"] in ("rotation", "translation") and len(preds[0]["motion"]["axis"]) == 3

    metrics_file = tmp_path / "metrics.json"
    result = _invoke(
        ["evaluate", "--data", data_dir, "--split", "test", "--predictions", pred_file, "--out", metrics_file]
    )
    assert "PDet" in result.output
    metrics = json.loads(metrics_file.read_text())
    assert METRIC_KEYS <= set(metrics) and {"coco", "per_category", "errors"} <= set(metrics)

    from_ckpt = tmp_path / "metrics_ckpt.json"
    _invoke(["evaluate", "--data", data_dir, "--checkpoint", run / "checkpoint.pt", "--out", from_ckpt])
    assert json.loads(from_ckpt.read_text())["PDet"] == pytest.approx(metrics["PDet"])

    baseline = tmp_path / "mostfreq.json"
    _invoke(["evaluate", "--data", data_dir, "--baseline", "mostfreq", "--out", baseline])
    assert json.loads(baseline.read_text())["PDet"] == pytest.approx(100.0)

    png = tmp_path / "vis.png"
    _invoke(
        [
            "predict",
            data_dir / "test" / "301-0-0.png",
            "--depth",
            data_dir / "depth" / "301-0-0_d.png",
            "--checkpoint",
            run,
            "--out",
            png,
            "--score-threshold",
            "0",
        ]
    )
    assert Image.open(png).size == (256, 256)


def test_cli_errors_are_clear(data_dir, tmp_path):
    result = CliRunner().invoke(
        app,
        ["train", "--data", str(data_dir), "--out", str(tmp_path / "r"), "--model", "opdrcnn-x", "--steps", "2"],
    )
    assert result.exit_code == 1 and "valid models" in result.output
    result = CliRunner().invoke(
        app,
        [
            "train",
            "--data",
            str(data_dir),
            "--out",
            str(tmp_path / "r"),
            "--backbone",
            "resnet18",
            "--pretrained",
            "coco",
            "--steps",
            "2",
        ],
    )
    assert result.exit_code == 1 and "resnet50 only" in result.output
    result = CliRunner().invoke(
        app,
        [
            "train",
            "--data",
            str(data_dir),
            "--out",
            str(tmp_path / "r"),
            "--pretrained",
            str(tmp_path / "none.pth"),
            "--steps",
            "2",
        ],
    )
    assert result.exit_code == 1 and "none.pth" in result.output


def test_non_finite_loss_stops_the_run(data_dir, tmp_path, monkeypatch):
    from opdsynth.model.opdrcnn import OpdRcnn

    monkeypatch.setattr(
        OpdRcnn,
        "forward",
        lambda self, images, targets=None: {
            "loss_classifier": sum(p.sum() for p in self.parameters()) * 0.0 + 1.0,
            "loss_motion_axis": torch.tensor(float("nan")),
        },
    )
    config = TrainConfig(data_dir=data_dir, out_dir=tmp_path / "r", backbone="resnet18", steps=2, augment=False)
    with pytest.raises(NonFiniteLossError, match="step 1: loss_motion_axis = nan"):
        train(config)


def test_learning_rate_schedule():
    config = TrainConfig(data_dir=".", out_dir=".", warmup_steps=500)
    assert lr_factor(0, 1000, config) == pytest.approx(0.001)
    assert lr_factor(250, 1000, config) == pytest.approx(0.001 * 0.5 + 0.5)
    assert lr_factor(500, 1000, config) == 1.0
    assert lr_factor(600, 1000, config) == pytest.approx(0.1)
    assert lr_factor(800, 1000, config) == pytest.approx(0.01)
    assert lr_factor(5, 10, config) == pytest.approx(0.001 * 0.5 + 0.5)  # warm-up capped to the steps


def test_two_stages_without_a_valid_split_pick_the_lowest_detection_loss(tmp_path):
    data = write_fixture_dataset(tmp_path / "data", size=64, views=2, models={"train": (101,)})
    config = TrainConfig(
        data_dir=data,
        out_dir=tmp_path / "run",
        backbone="resnet18",
        steps=2,
        stages=2,
        representation_size=128,
        box_batch_size_per_image=32,
    )
    result = train(config)
    assert result.stage1_best["metric"] == "-train det loss" and result.stage1_best["step"] == 1
    with (tmp_path / "run" / "log.csv").open() as f:
        assert [r["stage"] for r in csv.DictReader(f)] == ["1", "2"]
