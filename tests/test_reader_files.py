"""The reader's files beyond the split files: prediction files (one set of checks, which `evaluate` and `preview`
both read through) and the typed `opdsynth.scene` block (scenes/check.py's and validate's view of a scene image)."""

from __future__ import annotations

import copy
import json

import numpy as np
import pytest
from fixtures_dataset import write_fixture_dataset

from opdsynth.dataset import reader
from opdsynth.dataset.validate import validate_dataset
from opdsynth.inspect import preview as pv
from opdsynth.learn.configs import EvaluateConfig
from opdsynth.learn.evaluate import run_evaluation
from opdsynth.learn.evaluation.baselines import gt_detections
from opdsynth.learn.evaluation.ground_truth import GroundTruth, check_predictions

GOOD = {
    "image_id": 1,
    "category_id": 2,
    "score": 0.9,
    "segmentation": {"size": [4, 4], "counts": "04L4"},
    "motion": {"type": "rotation", "axis": [0.0, 0.0, 1.0], "origin": [0.0, 0.0, 0.0]},
}


@pytest.mark.parametrize(
    "spoil, field",
    [
        (lambda r: r.pop("score"), "lacks ['score']"),
        (lambda r: r.update(image_id="1"), "image_id '1' is not an integer"),
        (lambda r: r.update(category_id=7), "category_id 7 not in (1, 2, 3)"),
        (lambda r: r.update(score=float("nan")), "score nan is not a finite number"),
        (lambda r: r.update(motion=[0, 0, 1]), "motion is list"),
        (lambda r: r["motion"].update(type="twist"), "motion.type must be one of ['rotation', 'translation']"),
        (lambda r: r["motion"].update(axis=[0.0, 1.0]), "motion.axis and motion.origin need 3 numbers"),
    ],
)
def test_a_bad_prediction_names_the_file_the_record_and_the_field(tmp_path, spoil, field):
    records = [copy.deepcopy(GOOD), copy.deepcopy(GOOD)]
    spoil(records[1])
    path = tmp_path / "preds.json"
    path.write_text(json.dumps(records))
    with pytest.raises(ValueError) as e:
        reader.load_predictions(path)
    assert str(e.value).startswith(f"prediction file {path}: prediction 1"), e.value
    assert field in str(e.value), e.value


def test_a_prediction_file_that_does_not_read_is_named(tmp_path):
    with pytest.raises(FileNotFoundError, match="prediction file not found: .*absent.json"):
        reader.load_predictions(tmp_path / "absent.json")
    path = tmp_path / "preds.json"
    path.write_text('[{"image_id": 1, "categ')
    with pytest.raises(ValueError, match="prediction file .*preds.json: corrupt JSON"):
        reader.load_predictions(path)
    path.write_text(json.dumps({"predictions": [GOOD]}))
    with pytest.raises(ValueError, match="preds.json: expected a JSON list of prediction records, got dict"):
        reader.load_predictions(path)
    path.write_text("[]")
    assert reader.load_predictions(path) == []


def test_evaluate_preview_and_the_in_memory_check_take_and_refuse_the_same_records(tmp_path):
    root = write_fixture_dataset(tmp_path / "data", size=64, views=1, models={"train": (101,), "test": (301, 302)})
    gt = GroundTruth.from_dir(root, "test")
    records = gt_detections(gt)
    path = tmp_path / "preds.json"
    path.write_text(json.dumps(records))

    assert reader.load_predictions(path) == records
    by_image = pv.predictions_by_image(path)
    assert [r for image_id in sorted(by_image) for r in by_image[image_id]] == records
    assert run_evaluation(EvaluateConfig(root, "test", predictions=path))["PDet"] == pytest.approx(100.0)

    records[3]["motion"]["type"] = "twist"
    path.write_text(json.dumps(records))
    with pytest.raises(ValueError) as from_reader:
        reader.load_predictions(path)
    with pytest.raises(ValueError) as from_evaluate:
        run_evaluation(EvaluateConfig(root, "test", predictions=path))
    with pytest.raises(ValueError) as from_preview:
        pv.make_preview(pv.PreviewConfig(root, tmp_path / "p.png", split="test", predictions=path))
    assert str(from_evaluate.value) == str(from_preview.value) == str(from_reader.value)
    assert "prediction 3: motion.type must be one of" in str(from_reader.value)
    with pytest.raises(ValueError, match="^prediction 3: motion.type must be one of"):
        check_predictions(records, gt)  # the model's and the baselines' records, not read from a file


def _scene_block() -> dict:
    box = [[0.0, 0.0, 0.0], [1.0, 1.0, 1.0]]
    pose = [float(v) for v in np.eye(4).reshape(-1)]
    pose[12:15] = [1.0, 2.0, 0.0]  # column-major: the translation is the last column
    return {
        "scene_id": 1000000,
        "split": "train",
        "room": {"layout": "corner", "size_m": [4.0, 3.0], "walls": [{"name": "y0", "normal": [0, 1], "box": box}]},
        "supports": [{"name": "support1", "box": box}],
        "draws": {"states_drawn": 1, "state_redraws": 0},
        "objects": [
            {
                "instance": 1, "model_id": 7179, "category": "StorageFurniture", "scale": 1.2, "pose_room": pose,
                "wall": "y0", "support": None, "box_room": box, "diagonal": 1.5, "state_kind": "closed",
                "parts": [], "qpos": {"joint_0": 0.25},
            }
        ],
    }  # fmt: skip


def test_the_scene_block_reads_into_typed_records():
    scene = reader.scene_of({"file_name": "1000000-0-0.png", "opdsynth": {"scene": _scene_block()}})
    assert reader.scene_of({"file_name": "7179-0-0-0.png", "opdsynth": {}}) is None
    (obj,) = scene.objects
    assert (scene.scene_id, scene.split, scene.room.size_m, scene.distractors) == (
        1000000,
        "train",
        (4.0, 3.0),
        (),
    )
    assert scene.room.walls[0].normal_room == (0.0, 1.0) and scene.supports[0].box_room[1] == (1.0, 1.0, 1.0)
    assert (obj.model_id, obj.support, obj.diagonal_m, obj.qpos) == (7179, None, 1.5, (("joint_0", 0.25),))
    np.testing.assert_array_equal(obj.T_room_obj()[:3, 3], [1.0, 2.0, 0.0])
    assert dict(scene.draws) == {"states_drawn": 1, "state_redraws": 0}


@pytest.mark.parametrize(
    "spoil, message",
    [
        (lambda s: s["objects"][0].pop("pose_room"), "opdsynth.scene.objects[0]: no 'pose_room'"),
        (
            lambda s: s["objects"][0].update(instance=True),
            "opdsynth.scene.objects[0].instance = True: expected an",
        ),
        (lambda s: s["room"]["walls"][0].update(box=[[0, 0]]), "opdsynth.scene.room.walls[0].box = [[0, 0]]"),
        (lambda s: s["objects"][0]["qpos"].update(joint_0="open"), "objects[0].qpos['joint_0'] = 'open'"),
    ],
)
def test_a_bad_scene_block_names_the_image_and_the_field(tmp_path, spoil, message):
    block = _scene_block()
    spoil(block)
    image = {"file_name": "1000000-0-0.png", "opdsynth": {"scene": block}}
    with pytest.raises(ValueError) as e:
        reader.scene_of(image)
    assert str(e.value).startswith("image '1000000-0-0.png': ") and message in str(e.value), e.value

    root = write_fixture_dataset(tmp_path / "data", size=32, views=1, models={"train": (101,), "test": (301,)})
    path = reader.annotation_path(root, "train")
    coco = json.loads(path.read_text())
    coco["images"][0]["opdsynth"]["scene"] = block
    path.write_text(json.dumps(coco))
    ok, problems = validate_dataset(root)
    assert not ok and any(message in p and p.startswith(str(path)) for p in problems), problems
