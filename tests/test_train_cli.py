"""`opdsynth train`, `evaluate` and `predict` end to end on the tiny fixture (CPU, resnet18, 64 px)."""

from __future__ import annotations

import csv
import dataclasses
import json
import math

import pytest
import torch
from fixtures_dataset import write_fixture_dataset
from PIL import Image
from typer.testing import CliRunner

from opdsynth.learn.train import (
    DETECTION_LOSSES,
    NonFiniteLossError,
    TrainConfig,
    TrainStatus,
    ValidationDone,
    lr_factor,
    train,
    validation_steps,
)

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


def _refused(data_dir, out, *options) -> str:
    """`opdsynth train --data data_dir --out out OPTIONS`, which must exit 2 (bad input); its output."""
    result = CliRunner().invoke(app, ["train", "--data", str(data_dir), "--out", str(out), *map(str, options)])
    assert result.exit_code == 2, result.output + repr(result.exception)
    return result.output


@pytest.mark.slow
def test_train_evaluate_predict(data_dir, tmp_path, monkeypatch):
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
    result = _invoke(["train", *common, "--steps", "2"])
    # CliRunner's stdout is no terminal: plain progress lines, the first and the last step
    lines = [line for line in result.output.splitlines() if line.startswith("train ")]
    assert [line.split(" | ")[0] for line in lines] == ["train 1/2 steps", "train 2/2 steps"], result.output
    assert "stage 2" in lines[-1] and "s/step" in lines[-1] and "ETA" in lines[-1]
    ckpt = torch.load(run / "checkpoint.pt", map_location="cpu", weights_only=True)
    # one stage-1 step is one candidate: taken without evaluating the valid split
    assert ckpt["step"] == 2 and ckpt["stage"] == 2 and ckpt["stage1_best"]["metric"].startswith("the only")
    assert not (run / "valid.csv").exists()
    assert len(ckpt["channel_mean"]) == 4 and ckpt["model_config"]["model"] == "opdrcnn-o"
    assert tuple(ckpt["model_config"]["anchor_sizes"]) == (16, 32, 64, 128, 192)  # OPD's
    assert (run / "stage1_best.pt").is_file()

    # a resumed run keeps its model: a model option typed with another value is refused, naming both values,
    # before any step (the checkpoint is untouched)
    before = (run / "checkpoint.pt").read_bytes()
    text = _refused(data_dir, run, "--model", "opdrcnn-o", "--input", "rgbd", "--backbone", "resnet18",
                    "--fpn-channels", "32", "--steps", "3", "--resume", run / "checkpoint.pt")  # fmt: skip
    assert "a resumed run keeps its checkpoint's model" in text and "fpn_channels 32" in text, text
    assert "the checkpoint's: 256" in text and "Traceback" not in text
    assert (run / "checkpoint.pt").read_bytes() == before
    # the same command and --resume goes on
    _invoke(["train", *common, "--steps", "3", "--resume", run / "checkpoint.pt"])
    with (run / "log.csv").open() as f:
        rows = list(csv.DictReader(f))
    assert [int(r["step"]) for r in rows] == [1, 2, 3] and [r["stage"] for r in rows] == ["1", "2", "2"]
    # and so does --resume with no model option at all: the data is read as the checkpoint's model reads it
    # (RGBD, OpdRcnn-O), not as the defaults would (RGB, OpdRcnn-C)
    _invoke(["train", "--data", data_dir, "--out", run, "--batch-size", "2", "--steps", "4", "--resume", run])
    ckpt = torch.load(run / "checkpoint.pt", map_location="cpu", weights_only=True)
    assert ckpt["step"] == 4 and ckpt["config"]["input"] == "rgbd" and ckpt["config"]["model"] == "opdrcnn-o"
    assert ckpt["config"]["backbone"] == "resnet18" and len(ckpt["channel_mean"]) == 4
    assert {"loss_mask", "loss_motion_axis", "loss_motion_extrinsic"} <= set(rows[0])

    pred_file = tmp_path / "pred.json"
    _invoke(["predict", "--data", data_dir, "--split", "test", "--checkpoint", run, "--out", pred_file])
    preds = json.loads(pred_file.read_text())
    assert preds and {"image_id", "category_id", "bbox", "score", "segmentation", "motion"} <= set(preds[0])
    assert isinstance(preds[0]["segmentation"]["counts"], str) and len(preds[0]["extrinsic"]) == 16
    assert preds[0]["motion"]["type"] in ("rotation", "translation") and len(preds[0]["motion"]["axis"]) == 3
    # --axis-snap: the same detections, each axis along an object axis through its predicted pose
    snapped_file = tmp_path / "pred_snapped.json"
    _invoke(["predict", "--data", data_dir, "--split", "test", "--checkpoint", run, "--out", snapped_file,
             "--axis-snap"])  # fmt: skip
    snapped = json.loads(snapped_file.read_text())
    assert [p["bbox"] for p in snapped] == [p["bbox"] for p in preds]
    for p in snapped:
        rotation = torch.tensor(p["extrinsic"], dtype=torch.float64).reshape(4, 4).T[:3, :3]
        axis_obj = rotation @ torch.tensor(p["motion"]["axis"], dtype=torch.float64)
        axis_obj = axis_obj / axis_obj.norm()
        assert sorted(axis_obj.abs().tolist())[-1] > 1 - 1e-6, axis_obj  # a signed unit object axis
    # --pose-refine depth: each image's pose refined by its depth, then snapped: what the library's two steps give
    # on the raw predictions (every box read: the tiny model's scores are low)
    import opdsynth.learn.predict as predict_module
    from opdsynth.learn.pose_refine import PoseRefineConfig, refine_image_records, refine_split_records
    from opdsynth.learn.predict import snap_axes

    every_box = PoseRefineConfig(min_score=0.0)
    monkeypatch.setattr(
        predict_module, "refine_image_records", lambda r, d, k: refine_image_records(r, d, k, every_box)
    )
    refined_file = tmp_path / "pred_refined.json"
    _invoke(["predict", "--data", data_dir, "--split", "test", "--checkpoint", run, "--out", refined_file,
             "--pose-refine", "depth", "--axis-snap"])  # fmt: skip
    refined = json.loads(refined_file.read_text())
    expected = snap_axes(refine_split_records(preds, data_dir, "test", every_box))
    expected = json.loads(json.dumps(expected))
    differ = [(i, k) for i, (a, b) in enumerate(zip(expected, refined, strict=True)) for k in a if a[k] != b[k]]
    assert not differ, (differ[:5], [(expected[i][k], refined[i][k]) for i, k in differ[:2]])
    changed = [p for p, q in zip(refined, preds, strict=True) if p["extrinsic"] != q["extrinsic"]]
    assert changed, "no pose was refined"
    for p in changed:  # a refined pose's rotation block is a rotation (the regressed one is not)
        rotation = torch.tensor(p["extrinsic"], dtype=torch.float64).reshape(4, 4).T[:3, :3]
        assert torch.allclose(rotation.T @ rotation, torch.eye(3, dtype=torch.float64), atol=1e-9)
    # --test-flip: each image's reading fused with its mirror's, what the library's fusion gives on the raw
    # predictions and the mirror reading (`predict_dataset(mirror=True)`)
    from opdsynth.learn.data import OpdDataset
    from opdsynth.learn.model.opdrcnn import load_checkpoint_model
    from opdsynth.learn.predict import predict_dataset
    from opdsynth.learn.tta import fuse_flip_split

    flipped_file = tmp_path / "pred_flip.json"
    _invoke(["predict", "--data", data_dir, "--split", "test", "--checkpoint", run, "--out", flipped_file,
             "--test-flip"])  # fmt: skip
    flipped = json.loads(flipped_file.read_text())
    model, _ = load_checkpoint_model(run)
    mirror = predict_dataset(model, OpdDataset(data_dir, "test", model.config.input), num_workers=0, mirror=True)
    assert json.loads(json.dumps(fuse_flip_split(preds, mirror))) == flipped
    assert [p["bbox"] for p in flipped] == [p["bbox"] for p in preds]
    assert [p["score"] for p in flipped] != [p["score"] for p in preds]
    flip_file, flip_ckpt = tmp_path / "m_flip_file.json", tmp_path / "m_flip_ckpt.json"
    _invoke(["evaluate", "--data", data_dir, "--split", "test", "--predictions", flipped_file, "--out", flip_file])
    _invoke(["evaluate", "--data", data_dir, "--split", "test", "--checkpoint", run, "--out", flip_ckpt,
             "--test-flip"])  # fmt: skip
    assert json.loads(flip_file.read_text())["PDet"] == json.loads(flip_ckpt.read_text())["PDet"]
    # evaluate --checkpoint with the same options scores those predictions
    by_file, by_checkpoint = tmp_path / "m_file.json", tmp_path / "m_ckpt.json"
    _invoke(["evaluate", "--data", data_dir, "--split", "test", "--predictions", refined_file, "--out", by_file])
    _invoke(["evaluate", "--data", data_dir, "--split", "test", "--checkpoint", run, "--out", by_checkpoint,
             "--pose-refine", "depth", "--axis-snap"])  # fmt: skip
    keys = ("PDet", "PDet+MA", "PDet+MAO")
    scored = [json.loads(f.read_text()) for f in (by_file, by_checkpoint)]
    assert [{k: m[k] for k in keys} for m in scored][0] == [{k: m[k] for k in keys} for m in scored][1]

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
    # the stage-1 best is a weights-only checkpoint: evaluate reads it; --resume refuses it, saying what to do
    best = torch.load(run / "stage1_best.pt", map_location="cpu", weights_only=True)
    assert best["stage"] == 1 and best["step"] == 1 and "optimizer" not in best
    assert best["model_config"] == ckpt["model_config"]
    from_best = tmp_path / "metrics_best.json"
    _invoke(["evaluate", "--data", data_dir, "--checkpoint", run / "stage1_best.pt", "--out", from_best])
    assert METRIC_KEYS <= set(json.loads(from_best.read_text()))
    text = _refused(data_dir, run, "--steps", "5", "--resume", run / "stage1_best.pt")
    assert "holds weights only (the stage-1 best of step 1)" in text and "--pretrained" in text, text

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
    # the same image read with the checkpoint's test-time settings replaced, as a split is: drawn too
    flipped_png = tmp_path / "vis_flip.png"
    _invoke(["predict", data_dir / "test" / "301-0-0.png", "--depth", data_dir / "depth" / "301-0-0_d.png",
             "--checkpoint", run, "--out", flipped_png, "--score-threshold", "0", "--test-flip",
             "--pose-refine", "depth", "--axis-snap"])  # fmt: skip
    assert Image.open(flipped_png).size == (256, 256)
    from opdsynth.learn.configs import PredictImageConfig
    from opdsynth.learn.predict import predict_image

    one = PredictImageConfig(data_dir / "test" / "301-0-0.png", run, tmp_path / "lib.png",
                             depth=data_dir / "depth" / "301-0-0_d.png", device="cpu", score_threshold=0.0)  # fmt: skip
    as_written, snapped = predict_image(one), predict_image(dataclasses.replace(one, axis_snap=True))
    assert as_written and [p["bbox"] for p in snapped] == [p["bbox"] for p in as_written]

    def largest_object_component(p) -> float:
        rotation = torch.tensor(p["extrinsic"], dtype=torch.float64).reshape(4, 4).T[:3, :3]
        axis_obj = rotation @ torch.tensor(p["motion"]["axis"], dtype=torch.float64)
        return float((axis_obj / axis_obj.norm()).abs().max())

    assert all(largest_object_component(p) > 1 - 1e-6 for p in snapped)
    assert not all(largest_object_component(p) > 1 - 1e-6 for p in as_written)
    flipped = predict_image(dataclasses.replace(one, test_flip=True))
    assert [p["bbox"] for p in flipped] == [p["bbox"] for p in as_written]
    assert [p["score"] for p in flipped] != [p["score"] for p in as_written]


def test_cli_errors_are_clear(data_dir, tmp_path):
    assert "valid models" in _refused(data_dir, tmp_path / "r", "--model", "opdrcnn-x", "--steps", 2)
    output = _refused(data_dir, tmp_path / "r", "--backbone", "resnet18", "--pretrained", "coco", "--steps", 2)
    assert "resnet50 only" in output
    assert "none.pth" in _refused(data_dir, tmp_path / "r", "--pretrained", tmp_path / "none.pth", "--steps", 2)


def test_predict_image_refuses_a_depth_an_rgb_model_does_not_read(data_dir, tmp_path, monkeypatch):
    import opdsynth.learn.predict as predict_module
    from opdsynth.learn.configs import PredictImageConfig
    from opdsynth.learn.model.opdrcnn import OpdRcnn, OpdRcnnConfig

    model = OpdRcnn(OpdRcnnConfig(backbone="resnet18", input="rgb", fpn_channels=16, score_thresh=0.0)).eval()
    monkeypatch.setattr(predict_module, "load_checkpoint_model", lambda *args, **kwargs: (model, None))
    depth = data_dir / "depth" / "301-0-0_d.png"
    one = PredictImageConfig(data_dir / "test" / "301-0-0.png", tmp_path / "rgb.pt", tmp_path / "vis.png",
                             depth=depth, device="cpu", score_threshold=0.0)  # fmt: skip
    with pytest.raises(
        ValueError, match=f"--depth {depth}: not read by {tmp_path / 'rgb.pt'}, a model of input 'rgb'"
    ):
        predict_module.predict_image(one)
    assert not (tmp_path / "vis.png").exists()
    predict_module.predict_image(dataclasses.replace(one, depth=None))  # the image alone: drawn
    assert Image.open(tmp_path / "vis.png").size == (256, 256)


def test_a_typed_option_the_run_would_not_read_is_refused(data_dir, tmp_path):
    out = _refused(data_dir, tmp_path / "r", "--model", "opdrcnn-c", "--mirror-extrinsic", "--steps", 2)
    assert "--mirror-extrinsic True is not read by model 'opdrcnn-c', which has no extrinsic head" in out, out
    out = _refused(data_dir, tmp_path / "r", "--stages", 1, "--select-max", 3, "--steps", 2)
    assert "--select-max 3 is not read with one stage and no --valid-curve" in out, out
    assert not (tmp_path / "r" / "checkpoint.pt").exists()  # before any work
    from opdsynth.learn.presets import apply_preset
    from opdsynth.learn.train import refuse_unread_asked

    base = TrainConfig(data_dir=data_dir, out_dir=tmp_path / "r", model="opdrcnn-o")
    with pytest.raises(ValueError, match="--mirror-extrinsic True is not read without augmentation"):
        refuse_unread_asked(dataclasses.replace(base, augment=False, mirror_extrinsic=True), {"mirror_extrinsic"})
    with pytest.raises(ValueError, match="--extrinsic-in-stage1 True is not read with one stage"):
        refuse_unread_asked(dataclasses.replace(base, stages=1, extrinsic_in_stage1=True), {"extrinsic_in_stage1"})
    # what the run reads, a value left at its default, and a preset's value (not typed) pass
    refuse_unread_asked(
        dataclasses.replace(base, mirror_extrinsic=True, extrinsic_weight=3.0), {"mirror_extrinsic"}
    )
    refuse_unread_asked(dataclasses.replace(base, model="opdrcnn-c", stages=1), {"extrinsic_weight", "select_max"})
    preset_c = apply_preset(dataclasses.replace(base, model="opdrcnn-c"), "cpu", {"model"})
    assert preset_c.mirror_extrinsic is True
    refuse_unread_asked(preset_c, {"model"})
    refuse_unread_asked(dataclasses.replace(base, stages=1, valid_curve=True, select_max=3), {"select_max"})


@pytest.mark.slow
def test_anchor_sizes_option(data_dir, tmp_path):
    run = tmp_path / "c"
    common = ["train", "--data", str(data_dir), "--out", str(run), "--backbone", "resnet18", "--steps", "1"]
    _invoke([*common, "--stages", "1", "--anchor-sizes", "8,16,32,64,96"])
    ckpt = torch.load(run / "checkpoint.pt", map_location="cpu", weights_only=True)
    assert tuple(ckpt["model_config"]["anchor_sizes"]) == (8, 16, 32, 64, 96)
    output = _refused(data_dir, tmp_path / "a", "--anchor-sizes", "8,16,x", "--steps", 2)
    assert "--anchor-sizes: comma-separated integers, got '8,16,x'" in output
    output = _refused(data_dir, tmp_path / "b", "--anchor-sizes", "8,16", "--steps", 2)
    assert "one size per FPN level (5), got (8, 16)" in output
    # that run is OpdRcnn-C (the default model): it predicts no pose, so --axis-snap is refused, nothing written
    result = CliRunner().invoke(app, ["predict", "--data", str(data_dir), "--checkpoint", str(run), "--out",
                                      str(tmp_path / "snap.json"), "--axis-snap"])  # fmt: skip
    assert result.exit_code == 2 and "--axis-snap needs OpdRcnn-O" in result.output, result.output
    assert "is opdrcnn-c" in result.output and not (tmp_path / "snap.json").exists()


def test_optimizer_choice(data_dir, tmp_path):
    from opdsynth.learn.model.opdrcnn import OpdRcnn, OpdRcnnConfig
    from opdsynth.learn.train import _optimizer

    model = OpdRcnn(OpdRcnnConfig(backbone="resnet18"))
    for name, cls in (("sgd", torch.optim.SGD), ("adamw", torch.optim.AdamW)):
        config = TrainConfig(data_dir=data_dir, out_dir=tmp_path, optimizer=name, lr=0.003)
        optimizer, _ = _optimizer(model, config, 10)
        assert type(optimizer) is cls and optimizer.param_groups[0]["initial_lr"] == 0.003
    with pytest.raises(ValueError, match="unknown optimizer 'adam'; valid optimizers: sgd, adamw"):
        train(TrainConfig(data_dir=data_dir, out_dir=tmp_path / "r", optimizer="adam", steps=2))
    assert "unknown optimizer 'lion'" in _refused(data_dir, tmp_path / "c", "--optimizer", "lion", "--steps", 2)


def test_non_finite_loss_stops_the_run(data_dir, tmp_path, monkeypatch):
    from opdsynth.learn.model.opdrcnn import OpdRcnn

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


@pytest.mark.slow
def test_two_stages_without_a_valid_split_pick_the_lowest_detection_loss(tmp_path):
    data = write_fixture_dataset(tmp_path / "data", size=64, views=2, models={"train": (101,)})
    config = TrainConfig(
        data_dir=data,
        out_dir=tmp_path / "run",
        backbone="resnet18",
        steps=4,
        stages=2,
        select_every=1,
        select_max=2,
        representation_size=128,
        box_batch_size_per_image=32,
        num_workers=0,
    )
    result = train(config)
    with (tmp_path / "run" / "log.csv").open() as f:
        rows = list(csv.DictReader(f))
    assert [r["stage"] for r in rows] == ["1", "1", "2", "2"]
    det = [sum(float(r[k]) for k in DETECTION_LOSSES) for r in rows[:2]]
    expected_step = 2 if (det[0] + det[1]) / 2 < det[0] else 1  # the moving window of the detection loss
    assert result.stage1_best["metric"] == "-train det loss" and result.stage1_best["step"] == expected_step
    assert not (tmp_path / "run" / "valid.csv").exists()


@pytest.mark.parametrize("stages", [1, 2])
@pytest.mark.parametrize("valid_curve", [False, True])
@pytest.mark.parametrize("steps", [2, 10, 20, 99, 1000, 7777, 200_000])
def test_validation_is_capped_spaced_and_ends_stage_one(stages, valid_curve, steps):
    config = TrainConfig(
        data_dir=".",
        out_dir=".",
        steps=steps,
        stages=stages,
        valid_curve=valid_curve,
        select_max=10,
        select_every=100,
    )
    points = validation_steps(config)
    first_stage = steps // 2 if stages == 2 else steps
    assert len(points) <= 10
    assert [s for s, _, _ in points] == sorted({s for s, _, _ in points})
    for stage in (1, 2):
        at = [s for s, st, _ in points if st == stage]
        assert all(b - a >= 100 for a, b in zip(at, at[1:], strict=False)), at
    if stages == 2:
        select = [s for s, _, p in points if p == "select"]
        assert select and select[-1] == first_stage and all(s <= first_stage for s in select)
        assert all(p == "curve" for s, _, p in points if s > first_stage)
    else:
        assert all(p == "curve" for _, _, p in points) and bool(points) == valid_curve
    if steps >= 2000 and (stages == 2 or valid_curve):
        assert len(points) == 10  # long runs use the whole budget
    if valid_curve:
        assert points[-1][0] == steps


@pytest.mark.slow
def test_validation_evaluates_the_seeded_subset_at_most_select_max_times(tmp_path):
    data = write_fixture_dataset(
        tmp_path / "data", size=64, views=3, models={"train": (101,), "valid": (201, 202)}
    )
    events = []
    config = TrainConfig(
        data_dir=data,
        out_dir=tmp_path / "run",
        backbone="resnet18",
        steps=6,
        stages=2,
        select_every=1,
        select_max=2,
        select_images=4,
        representation_size=128,
        box_batch_size_per_image=32,
        num_workers=0,
    )
    result = train(config, progress=events.append)
    done = [e for e in events if isinstance(e, ValidationDone)]
    # 3 stage-1 steps, at most 2 validations: after step 2 and at the end of stage 1
    assert [e.step for e in done] == [2, 3] and all(e.purpose == "select" and e.images == 4 for e in done)
    with (tmp_path / "run" / "valid.csv").open() as f:
        rows = list(csv.DictReader(f))
    assert [int(r["step"]) for r in rows] == [2, 3] and all(float(r["seconds"]) > 0 for r in rows)
    assert result.stage1_best["metric"] == "valid PDet" and result.stage1_best["step"] in (2, 3)
    best_rows = [int(r["step"]) for r in rows if r["best"] == "1"]
    assert best_rows[-1] == result.stage1_best["step"]
    # the same seed picks the same subset; it is a proper subset of the 6 valid images
    from opdsynth.learn.run_io import ValidSubset

    a, b = (ValidSubset(data, "rgb", config.seed, 4, torch.device("cpu")) for _ in range(2))
    assert a.indices == b.indices and len(a.indices) == 4 and len(a.dataset) == 6
    assert sorted(a.gt.image_ids) == sorted(a.dataset.image_ids[i] for i in a.indices)


def test_plain_progress_lines_every_n_steps_or_seconds(monkeypatch):
    import io

    from rich.console import Console

    try:
        from opdsynth_cli.train_cmds import Reporter
    except ImportError:
        from cli.train_cmds import Reporter

    buffer = io.StringIO()
    clock = iter(float(t) for t in range(1000))
    monkeypatch.setattr("time.monotonic", lambda: next(clock))
    with Reporter("train", "step", every=10, seconds=1e9, out=Console(file=buffer, width=300)) as r:
        assert not r.terminal
        for step in range(1, 26):
            r.update(step, 25, "stage 1", "loss 1.000")
    lines = buffer.getvalue().splitlines()
    assert [line.split(" | ")[0] for line in lines] == [f"train {n}/25 steps" for n in (1, 11, 21, 25)]
    assert lines[1].endswith("1.00 s/step | elapsed 0:00:10 ETA 0:00:14")
    buffer.seek(0)
    buffer.truncate()
    with Reporter("predict", "image", every=1000, seconds=3.0, out=Console(file=buffer, width=300)) as r:
        for done in range(2, 21, 2):
            r.update(done, 20)
    assert [line.split(" | ")[0] for line in buffer.getvalue().splitlines()] == [
        f"predict {n}/20 images" for n in (2, 8, 14, 20)
    ]


@pytest.mark.slow
def test_mixed_precision_loader_workers_and_a_learning_curve(data_dir, tmp_path):
    """The CUDA path's autocast (here bfloat16 on the CPU), a worker process, and validation in a
    one-stage run: float32 losses, a log row per step with its data wait, a valid.csv row per point."""
    config = TrainConfig(
        data_dir=data_dir,
        out_dir=tmp_path / "run",
        model="opdrcnn-o",
        input="rgbd",
        backbone="resnet18",
        steps=2,
        stages=1,
        amp=True,
        num_workers=1,
        valid_curve=True,
        select_every=1,
        representation_size=128,
        box_batch_size_per_image=32,
    )
    result = train(config)
    assert all(math.isfinite(v) for v in result.final_losses.values())
    with (tmp_path / "run" / "log.csv").open() as f:
        assert [float(r["data_seconds"]) >= 0 for r in csv.DictReader(f)] == [True, True]
    with (tmp_path / "run" / "valid.csv").open() as f:
        rows = list(csv.DictReader(f))
    assert [(r["step"], r["purpose"]) for r in rows] == [("1", "curve"), ("2", "curve")]
    assert result.stage1_best is None


def test_time_limit_stops_with_a_checkpoint_and_a_last_validation(data_dir, tmp_path):
    events = []
    config = TrainConfig(
        data_dir=data_dir,
        out_dir=tmp_path / "run",
        backbone="resnet18",
        steps=50,
        stages=2,
        max_seconds=0.0,
        valid_curve=True,
        representation_size=128,
        box_batch_size_per_image=32,
        num_workers=0,
    )
    result = train(config, progress=events.append)
    assert result.steps == 1
    ckpt = torch.load(tmp_path / "run" / "checkpoint.pt", map_location="cpu", weights_only=True)
    assert ckpt["step"] == 1 and ckpt["stage"] == 1
    assert [(e.step, e.purpose) for e in events if isinstance(e, ValidationDone)] == [(1, "curve")]
    assert any("time limit" in e.message for e in events if isinstance(e, TrainStatus))


# The log of a tiny deterministic run (CPU, seed 0): step, stage and the loss terms. Regenerate only for a
# deliberate change of the model, the data order or the schedule, and say so in the commit.
# Pinned on one machine; on an AMD EPYC machine the same run gave loss_classifier up to 0.54% apart (step 6) and
# every other term within 0.1%: CPU kernels differ in the last bits, which add up over steps. A change of the
# training code moves these by far more.
PINNED_REL = 1e-2
PINNED_LOSSES = {
    1: {"loss": 7.495175, "loss_mask": 4.577208, "loss_classifier": 1.246411, "loss_motion_axis": 1.724111},
    2: {"loss": 10.222882, "loss_mask": 7.446063, "loss_classifier": 1.239843, "loss_motion_axis": 2.221723},
    3: {"loss": 9.345423, "loss_mask": 6.505070, "loss_classifier": 1.260685, "loss_motion_axis": 2.551682},
    4: {"loss": 13.362423, "loss_mask": 6.657479, "loss_classifier": 1.238091, "loss_motion_axis": 1.659412},
    5: {"loss": 13.926755, "loss_mask": 7.254089, "loss_classifier": 1.260127, "loss_motion_axis": 1.867752},
    6: {"loss": 11.963029, "loss_mask": 6.066568, "loss_classifier": 1.213429, "loss_motion_axis": 0.900722},
}


@pytest.mark.slow
def test_a_tiny_run_is_deterministic_and_pinned(tmp_path):
    """What train() does, step by step: the stage plan, the schedule, detection-only stage 1, validation
    points and the best, checkpoints; the same config twice gives bit-identical weights and log."""
    data = write_fixture_dataset(
        tmp_path / "data", size=64, views=2, models={"train": (101,), "valid": (201,), "test": (301,)}
    )

    def run(name: str):
        config = TrainConfig(
            data_dir=data, out_dir=tmp_path / name, backbone="resnet18", steps=6, stages=2, select_every=1,
            select_max=3, select_images=2, valid_curve=True, checkpoint_every=2, num_workers=0,
            representation_size=128, box_batch_size_per_image=32, fpn_channels=64, mask_head_channels=(64, 64),
            warmup_steps=2,
        )  # fmt: skip
        result = train(config)
        with (tmp_path / name / "log.csv").open() as f:
            log = [{k: v for k, v in r.items() if "seconds" not in k} for r in csv.DictReader(f)]
        with (tmp_path / name / "valid.csv").open() as f:
            valid = [(int(r["step"]), r["stage"], r["purpose"], r["best"]) for r in csv.DictReader(f)]
        ckpt = torch.load(tmp_path / name / "checkpoint.pt", map_location="cpu", weights_only=True)
        return config, result, log, valid, ckpt

    config, result, log, valid, ckpt = run("a")
    assert [(int(r["step"]), r["stage"]) for r in log] == [
        (1, "1"),
        (2, "1"),
        (3, "1"),
        (4, "2"),
        (5, "2"),
        (6, "2"),
    ]
    for r in log:
        step = int(r["step"])
        expected_lr = config.lr * lr_factor((step - 1) % 3, 3, config)
        assert float(r["lr"]) == pytest.approx(expected_lr, rel=1e-12), step
        terms = {k: float(v) for k, v in r.items() if k.startswith("loss_")}
        counted = [v for k, v in terms.items() if r["stage"] == "2" or not k.startswith("loss_motion_")]
        assert float(r["loss"]) == pytest.approx(sum(counted), rel=1e-5), step  # stage 1: detection only
    off = [
        (int(r["step"]), k, float(r[k]), v)
        for r in log
        for k, v in PINNED_LOSSES[int(r["step"])].items()
        if float(r[k]) != pytest.approx(v, rel=PINNED_REL)
    ]
    assert not off, off  # (step, loss, this run, pinned)
    assert valid == [(2, "1", "select", "1"), (3, "1", "select", "0"), (6, "2", "curve", "0")]
    assert result.steps == 6 and result.stage1_best == {"score": 0.0, "step": 2, "metric": "valid PDet"}
    assert ckpt["step"] == 6 and ckpt["stage"] == 2 and ckpt["stage1_best"] == result.stage1_best
    assert set(ckpt) == {
        "model", "optimizer", "scheduler", "scaler", "step", "stage", "config", "model_config",
        "channel_mean", "channel_std", "stage1_best", "rng_state",
    }  # fmt: skip
    _, _, log_b, valid_b, ckpt_b = run("b")
    assert log_b == log and valid_b == valid
    assert ckpt_b["model"].keys() == ckpt["model"].keys()
    assert all(torch.equal(ckpt_b["model"][k], v) for k, v in ckpt["model"].items())
    assert torch.equal(ckpt_b["rng_state"], ckpt["rng_state"])


def test_a_resumed_config_takes_the_checkpoints_model_and_refuses_only_what_was_asked(tmp_path):
    import dataclasses

    from opdsynth.learn.model.opdrcnn import OpdRcnnConfig
    from opdsynth.learn.presets import apply_preset
    from opdsynth.learn.train import resumed_config

    # a checkpoint of `--preset cpu --fpn-channels 128`: trainable_layers None, built as 3
    run = apply_preset(
        TrainConfig(data_dir=tmp_path, out_dir=tmp_path, model="opdrcnn-o", input="rgbd"), "cpu", set()
    )
    run = dataclasses.replace(run, fpn_channels=128)
    built = OpdRcnnConfig(model="opdrcnn-o", input="rgbd", backbone="mobilenet_v2", fpn_channels=128,
                          trainable_layers=3, mask_head_channels=(64, 64), representation_size=256,
                          box_batch_size_per_image=64)  # fmt: skip
    ckpt = {"model_config": built.to_dict(), "config": {**dataclasses.asdict(run), "mask_head_channels": [64, 64]}}
    # `--preset cpu --resume R`: the preset's fpn 64 was not typed, so it is not refused: the checkpoint's 128
    again = apply_preset(TrainConfig(data_dir=tmp_path, out_dir=tmp_path, resume=tmp_path), "cpu", set())
    kept = resumed_config(again, ckpt, asked=set())
    assert (kept.fpn_channels, kept.model, kept.input, kept.trainable_layers) == (128, "opdrcnn-o", "rgbd", None)
    assert kept.mask_head_channels == (64, 64) and kept.steps == again.steps  # the schedule stays the command's
    # a typed value equal to what the model was built with is accepted (3: None resolved), another is refused
    typed = dataclasses.replace(again, trainable_layers=3)
    assert resumed_config(typed, ckpt, asked={"trainable_layers"}).trainable_layers is None
    with pytest.raises(ValueError, match=r"trainable_layers 5 \(the checkpoint's: 3\)"):
        resumed_config(dataclasses.replace(again, trainable_layers=5), ckpt, asked={"trainable_layers"})
    # a library caller that says nothing: the fields not at their default count as asked (the preset's 64 here)
    with pytest.raises(ValueError, match=r"fpn_channels 64 \(the checkpoint's: 128\)"):
        resumed_config(again, ckpt, asked=None)
    # what built the model wins over a recorded config that disagrees (an older resume that dropped options)
    stale = {**ckpt, "config": {**ckpt["config"], "model": "opdrcnn-c", "input": "rgb"}}
    assert (resumed_config(again, stale, asked=set()).model, resumed_config(again, stale, asked=set()).input) == (
        "opdrcnn-o",
        "rgbd",
    )


def test_input_scale_transform():
    """`input_scale` 2: the image, a target's boxes and masks enlarged together; predictions back at the image's
    own size (an untrained model's detections, boxes and masks of 48 x 64)."""
    from opdsynth.learn.model.opdrcnn import NoResizeTransform, OpdRcnn, OpdRcnnConfig

    transform = NoResizeTransform((0.0,) * 3, (1.0,) * 3, 2.0)
    image = torch.rand(3, 48, 64)
    masks = torch.zeros(1, 48, 64, dtype=torch.uint8)
    masks[0, 10:20, 30:40] = 1
    target = {"boxes": torch.tensor([[30.0, 10.0, 40.0, 20.0]]), "masks": masks}
    big, big_target = transform.resize(image, target)
    assert big.shape == (3, 96, 128)
    assert big_target["boxes"].tolist() == [[60.0, 20.0, 80.0, 40.0]]
    assert big_target["masks"].dtype == torch.uint8 and int(big_target["masks"].sum()) == 4 * int(masks.sum())
    assert target["boxes"].tolist() == [[30.0, 10.0, 40.0, 20.0]]  # the caller's target is not changed
    assert NoResizeTransform((0.0,) * 3, (1.0,) * 3).resize(image)[0] is image  # scale 1: OPD's native size
    with pytest.raises(ValueError, match="input_scale must be in 0.25..4, got 8"):
        OpdRcnnConfig(backbone="resnet18", input_scale=8)
    model = OpdRcnn(OpdRcnnConfig(backbone="resnet18", input="rgb", input_scale=2.0, score_thresh=0.0)).eval()
    with torch.no_grad():
        (out,) = model([image])
    assert len(out["boxes"]) > 0
    assert float(out["boxes"][:, 2].max()) <= 64 and float(out["boxes"][:, 3].max()) <= 48
    assert tuple(out["masks"].shape[-2:]) == (48, 64)


@pytest.mark.slow
def test_input_scale_option(data_dir, tmp_path):
    run = tmp_path / "s"
    _invoke(["train", "--data", data_dir, "--out", run, "--backbone", "resnet18", "--steps", 1, "--stages", 1,
             "--input-scale", 2])  # fmt: skip
    ckpt = torch.load(run / "checkpoint.pt", map_location="cpu", weights_only=True)
    assert ckpt["model_config"]["input_scale"] == 2.0
    _invoke(["predict", "--data", data_dir, "--checkpoint", run, "--out", tmp_path / "p.json"])
    records = json.loads((tmp_path / "p.json").read_text())
    assert records and {tuple(r["segmentation"]["size"]) for r in records} == {(64, 64)}
    assert "input_scale must be in 0.25..4, got 5" in _refused(data_dir, tmp_path / "r", "--input-scale", 5,
                                                               "--steps", 2)  # fmt: skip


def _sampled_near_misses(fraction: float, near: int) -> tuple[int, int, int]:
    """One image, one GT part at [0, 0, 10, 10], 4 proposals on it, `near` near misses (box IoU 0.1-0.5 with it)
    and 40 far from it, 16 RoIs sampled: (positives, near misses, far negatives) of the draw."""
    from torchvision.ops import box_iou

    from opdsynth.learn.model.opdrcnn import OpdRcnn, OpdRcnnConfig

    heads = OpdRcnn(
        OpdRcnnConfig(backbone="resnet18", input="rgb", box_batch_size_per_image=16, near_miss_fraction=fraction)
    ).roi_heads
    gt = torch.tensor([[0.0, 0.0, 10.0, 10.0]])
    on = torch.tensor([[0.0, 0.0, 10.0, 9.0]] * 4)
    pieces = torch.tensor([[0.0, 0.0, 4.0, 10.0]] * near)  # box IoU 0.4: a piece of the part
    far = torch.tensor([[50.0, 50.0, 60.0, 60.0]] * 40)
    target = {"boxes": gt, "labels": torch.tensor([1]), "masks": torch.zeros(1, 64, 64, dtype=torch.uint8)}
    torch.manual_seed(0)
    (props,), _, (labels,), _ = heads.select_training_samples([torch.cat([on, pieces, far])], [target])
    iou = box_iou(props, gt)[:, 0]
    positives = int((labels > 0).sum())
    negatives = labels == 0
    return positives, int((negatives & (iou >= 0.1)).sum()), int((negatives & (iou < 0.1)).sum())


def test_near_miss_sampling():
    """`near_miss_fraction`: that share of an image's sampled negatives are near misses; too few of them, the rest
    from the others; 0 is torchvision's uniform draw. The same counts as torchvision's in each case (4 positives of
    5 with the GT box itself, 12 negatives)."""
    assert _sampled_near_misses(1.0, 20) == (4, 12, 0)
    assert _sampled_near_misses(0.5, 20) == (4, 6, 6)
    assert _sampled_near_misses(1.0, 3) == (4, 3, 9)  # only 3 near misses: topped up with far ones
    pos, near, far = _sampled_near_misses(0.0, 20)
    assert (pos, near + far) == (4, 12)
    with pytest.raises(ValueError, match="near_miss_fraction must be in \\[0, 1\\], got 1.5"):
        _sampled_near_misses(1.5, 2)


@pytest.mark.slow
def test_near_misses_option(data_dir, tmp_path):
    run = tmp_path / "n"
    _invoke(["train", "--data", data_dir, "--out", run, "--backbone", "resnet18", "--steps", 1, "--stages", 1,
             "--near-misses", 0.5])  # fmt: skip
    ckpt = torch.load(run / "checkpoint.pt", map_location="cpu", weights_only=True)
    assert ckpt["model_config"]["near_miss_fraction"] == 0.5
    assert "near_miss_fraction must be in [0, 1], got 2" in _refused(data_dir, tmp_path / "r", "--near-misses", 2,
                                                                     "--steps", 2)  # fmt: skip


def test_nms_iou_option(data_dir, tmp_path):
    """--nms-iou is written into the checkpoint's model (what predict and the validation use); a resumed run takes
    the command's, as it takes a loss's; out of (0, 1] it is refused before training."""
    run = tmp_path / "n"
    _invoke(["train", "--data", data_dir, "--out", run, "--backbone", "resnet18", "--steps", 1, "--stages", 1,
             "--nms-iou", 0.4])  # fmt: skip
    ckpt = torch.load(run / "checkpoint.pt", map_location="cpu", weights_only=True)
    assert ckpt["model_config"]["nms_thresh"] == 0.4 and ckpt["config"]["nms_iou"] == 0.4
    from opdsynth.learn.model.opdrcnn import load_checkpoint_model

    assert load_checkpoint_model(run)[0].roi_heads.nms_thresh == 0.4
    assert load_checkpoint_model(run, nms_iou=0.3)[0].roi_heads.nms_thresh == 0.3  # predict --nms-iou
    _invoke(["train", "--data", data_dir, "--out", run, "--backbone", "resnet18", "--steps", 2, "--stages", 1,
             "--nms-iou", 0.3, "--resume", run])  # fmt: skip
    ckpt = torch.load(run / "checkpoint.pt", map_location="cpu", weights_only=True)
    assert ckpt["step"] == 2 and ckpt["model_config"]["nms_thresh"] == 0.3
    assert "nms_iou (--nms-iou) must be in (0, 1], got 0.0" in _refused(data_dir, tmp_path / "r", "--nms-iou", 0)
    assert not (tmp_path / "r" / "checkpoint.pt").exists()
