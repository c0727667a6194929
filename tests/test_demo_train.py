"""The README's flow on the CPU: render the embedded demo, train a few steps on it, evaluate, predict."""

from __future__ import annotations

import json

import pytest
from typer.testing import CliRunner

from opdsynth_cli.main import app

pytestmark = pytest.mark.render


def _ok(args):
    r = CliRunner().invoke(app, [str(a) for a in args], env={"COLUMNS": "200"})
    assert r.exit_code == 0, r.output + repr(r.exception)
    return r


@pytest.mark.slow
def test_render_demo_then_train_and_evaluate(require_renderer, tmp_path):
    data = tmp_path / "demo"
    r = _ok(
        [
            "render",
            "--objects",
            "demo",
            "--out",
            data,
            "--workers",
            "0",
            "--views",
            "1",
            "--random-states",
            "1",
            "--backgrounds-per-image",
            "1",
        ]
    )
    assert "render summary" in r.output and "11 objects rendered" in r.output
    counts = json.loads((data / "report.json").read_text())["images_per_split"]
    assert all(counts[s] > 0 for s in ("train", "valid", "test")), counts
    run = tmp_path / "run"
    _ok(
        [
            "train",
            "--data",
            data,
            "--out",
            run,
            "--model",
            "opdrcnn-o",
            "--input",
            "rgbd",
            "--backbone",
            "resnet18",
            "--steps",
            "4",
            "--batch-size",
            "2",
            "--stages",
            "2",
            "--device",
            "cpu",
        ]
    )
    assert (run / "checkpoint.pt").is_file() and (run / "log.csv").is_file()
    out = tmp_path / "metrics.json"
    r = _ok(["evaluate", "--data", data, "--split", "test", "--checkpoint", run / "checkpoint.pt", "--out", out])
    metrics = json.loads(out.read_text())
    for key in ("PDet", "PDet+M", "PDet+MA", "PDet+MAO", "MDet", "MDet+MA", "MDet+MAO"):
        assert 0.0 <= metrics[key] <= 100.0
    assert "PDet" in r.output
    preds = tmp_path / "preds.json"
    _ok(["predict", "--data", data, "--split", "test", "--checkpoint", run / "checkpoint.pt", "--out", preds])
    assert isinstance(json.loads(preds.read_text()), list)
    # ground truth written as predictions scores 100 on the rendered data: format and evaluator agree
    from pycocotools import mask as mask_utils

    coco = json.loads((data / "annotations" / "MotionNet_test.json").read_text())
    gt_preds = []
    for a in coco["annotations"]:
        rle = mask_utils.merge(mask_utils.frPyObjects(a["segmentation"], a["height"], a["width"]))
        rle["counts"] = rle["counts"].decode()
        m = a["motion"]
        gt_preds.append(
            {
                "image_id": a["image_id"],
                "category_id": a["category_id"],
                "bbox": a["bbox"],
                "score": 1.0,
                "segmentation": rle,
                "motion": {"type": m["type"], "axis": m["current_axis"], "origin": m["current_origin"]},
            }
        )
    pf, of = tmp_path / "gt_preds.json", tmp_path / "gt_metrics.json"
    pf.write_text(json.dumps(gt_preds))
    _ok(["evaluate", "--data", data, "--split", "test", "--predictions", pf, "--out", of])
    perfect = json.loads(of.read_text())
    assert all(perfect[k] == pytest.approx(100.0) for k in ("PDet", "PDet+M", "PDet+MA", "PDet+MAO", "MDet")), (
        perfect
    )
