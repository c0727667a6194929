"""Pins of the OPD metrics: the evaluator on the fixture's test split, and its small functions."""

from __future__ import annotations

import contextlib
import copy
import io

import numpy as np
import pytest
from fixtures_dataset import write_fixture_dataset
from pycocotools.cocoeval import COCOeval

from opdsynth.learn.evaluation.baselines import gt_detections, run_baseline
from opdsynth.learn.evaluation.evaluator import MOTION_METRICS, PART_METRICS, GroundTruth, evaluate_predictions
from opdsynth.learn.evaluation.metrics import average_precision, axis_error_deg, greedy_match, origin_error

ALL_METRICS = PART_METRICS + MOTION_METRICS


@pytest.fixture(scope="module")
def data_dir(tmp_path_factory):
    return write_fixture_dataset(tmp_path_factory.mktemp("fixture"), size=64, views=3)


@pytest.fixture(scope="module")
def gt(data_dir):
    return GroundTruth.from_dir(data_dir, "test")


def _rotate(v: np.ndarray, degrees: float) -> np.ndarray:
    """Turn v by `degrees` about an axis perpendicular to it (Rodrigues)."""
    v = np.asarray(v, dtype=np.float64)
    k = np.cross(v, [1.0, 0.0, 0.0] if abs(v[0]) < 0.9 else [0.0, 1.0, 0.0])
    k /= np.linalg.norm(k)
    t = np.radians(degrees)
    return v * np.cos(t) + np.cross(k, v) * np.sin(t) + k * np.dot(k, v) * (1 - np.cos(t))


def test_ground_truth_as_predictions_scores_100(gt):
    result = evaluate_predictions(gt, gt_detections(gt))
    for name in ALL_METRICS:
        assert result[name] == pytest.approx(100.0)
    assert result["coco"]["segm"]["AP50"] == pytest.approx(100.0)
    assert result["coco"]["bbox"]["AP"] == pytest.approx(100.0)
    assert result["errors"]["axis_deg_mean"] == pytest.approx(0.0, abs=1e-6)
    assert result["counts"]["matched"] == result["counts"]["gt_parts"] == 9


def test_gt_rle_segmentation_scores_100(tmp_path):
    root = write_fixture_dataset(tmp_path, size=64, views=2, models={"test": (301,)}, rle=True)
    gt = GroundTruth.from_dir(root, "test")
    assert all(isinstance(a["segmentation"], dict) for a in gt.coco.anns.values())
    assert evaluate_predictions(gt, gt_detections(gt))["PDet+MAO"] == pytest.approx(100.0)


def test_axes_turned_by_15_degrees_fail_the_axis_criterion(gt):
    preds = gt_detections(gt)
    for p in preds:
        p["motion"]["axis"] = _rotate(p["motion"]["axis"], 15.0).tolist()
    result = evaluate_predictions(gt, preds)
    for name in ("PDet", "PDet+M", "MDet"):
        assert result[name] == pytest.approx(100.0)
    for name in ("PDet+MA", "PDet+MAO", "MDet+MA", "MDet+MAO"):
        assert result[name] == pytest.approx(0.0)
    assert result["errors"]["axis_deg_mean"] == pytest.approx(15.0, abs=1e-6)


def test_turned_axis_sign_does_not_matter(gt):
    preds = gt_detections(gt)
    for p in preds:
        p["motion"]["axis"] = (-_rotate(p["motion"]["axis"], 9.0)).tolist()
    assert evaluate_predictions(gt, preds)["PDet+MAO"] == pytest.approx(100.0)


def test_revolute_origins_off_the_axis_line_fail_only_rotations(gt):
    preds = gt_detections(gt)
    for p in preds:
        axis, origin = np.asarray(p["motion"]["axis"]), np.asarray(p["motion"]["origin"])
        off = np.cross(axis, [0.0, 0.0, 1.0] if abs(axis[2]) < 0.9 else [1.0, 0.0, 0.0])
        off /= np.linalg.norm(off)
        diag = gt.diagonal(p["image_id"])
        # 0.3 diagonal off the line, plus a slide along it (which alone changes nothing)
        p["motion"]["origin"] = (origin + 0.3 * diag * off + 0.5 * axis).tolist()
    result = evaluate_predictions(gt, preds)
    assert result["PDet+MA"] == pytest.approx(100.0)
    assert result["per_category"]["drawer"]["PDet+MAO"] == pytest.approx(100.0)  # translations always match
    assert result["per_category"]["door"]["PDet+MAO"] == pytest.approx(0.0)
    assert result["per_category"]["lid"]["PDet+MAO"] == pytest.approx(0.0)
    assert result["PDet+MAO"] == pytest.approx(100.0 / 3)
    assert result["per_motion_type"]["rotation"]["MDet+MAO"] == pytest.approx(0.0)
    assert result["MDet+MAO"] == pytest.approx(50.0)
    assert result["errors"]["origin_mean"] == pytest.approx(0.3, abs=1e-6)


def test_wrong_motion_type_lowers_plus_m_by_the_hand_computed_amount(gt):
    preds = gt_detections(gt)
    doors = [p for p in preds if p["category_id"] == 2]
    wrong = doors[0]
    wrong["motion"]["type"] = "translation"
    wrong["score"] = 0.5  # ranked last among the doors: TP, TP, FP
    result = evaluate_predictions(gt, preds)
    # doors: recall 1/3, 2/3 at precision 1, so 67 of the 101 recall points (0.00 .. 0.66) score 1
    door_ap = 67 / 101
    assert result["PDet"] == pytest.approx(100.0)
    assert result["per_category"]["door"]["PDet+M"] == pytest.approx(100 * door_ap)
    assert result["PDet+M"] == pytest.approx(100 * (1 + door_ap + 1) / 3)
    # motion-averaged: rotation loses one of 6 GT (recall 5/6 -> 84 points), translation gets one FP ranked last
    assert result["per_motion_type"]["rotation"]["MDet"] == pytest.approx(100 * 84 / 101)
    assert result["per_motion_type"]["translation"]["MDet"] == pytest.approx(100.0)
    assert result["MDet"] == pytest.approx(100 * (84 / 101 + 1) / 2)


def test_pdet_equals_pycocotools_segm_ap50(gt):
    rng = np.random.default_rng(3)
    preds = gt_detections(gt)
    extra = copy.deepcopy(preds[:4])
    for p in extra:  # duplicates compete with the originals: false positives once the GT is taken
        p["category_id"] = int(rng.integers(1, 4))
    preds = [p for i, p in enumerate(preds) if i != 5] + extra
    for p in preds:
        p["score"] = float(rng.uniform(0.1, 1.0))
    result = evaluate_predictions(gt, preds)
    with contextlib.redirect_stdout(io.StringIO()):
        ev = COCOeval(gt.coco, gt.coco.loadRes(copy.deepcopy(preds)), "segm")
        ev.evaluate()
        ev.accumulate()
        ev.summarize()
    assert 0 < result["PDet"] < 100
    assert result["PDet"] == pytest.approx(100 * ev.stats[1])


def test_average_precision_by_hand():
    # precision 1, 1/2, 2/3 at recall 1/2, 1/2, 1: envelope 1 up to recall 0.5 (51 points), then 2/3 (50 points)
    ap = average_precision(np.array([0.9, 0.8, 0.7]), np.array([True, False, True]), num_gt=2)
    assert ap == pytest.approx((51 * 1.0 + 50 * 2 / 3) / 101)
    assert average_precision(np.array([0.5]), np.array([True]), num_gt=2) == pytest.approx(51 / 101)
    assert np.isnan(average_precision(np.array([0.5]), np.array([False]), num_gt=0))
    assert average_precision(np.zeros(0), np.zeros(0, bool), num_gt=3) == 0.0


def test_greedy_match_takes_best_unmatched_gt():
    ious = np.array([[0.6, 0.9], [0.7, 0.8], [0.55, 0.2]])
    assert greedy_match(ious).tolist() == [1, 0, -1]
    assert greedy_match(np.array([[0.5]])).tolist() == [0]  # >= threshold matches, as pycocotools
    assert greedy_match(np.zeros((2, 0))).tolist() == [-1, -1]


def test_axis_and_origin_errors():
    assert axis_error_deg([[0, 0, 2.0]], [[0, 0, -1.0]]) == pytest.approx([0.0])
    assert axis_error_deg([[1.0, 0, 0]], [[0, 1.0, 0]]) == pytest.approx([90.0])
    assert axis_error_deg([[1.0, 1.0, 0]], [[1.0, 0, 0]]) == pytest.approx([45.0])
    d = origin_error([[0.0, 3.0, 4.0]], [[0.0, 0.0, 0.0]], [[1.0, 0, 0]], 10.0)
    assert d == pytest.approx([0.5])
    assert origin_error([[7.0, 0, 0]], [[0.0, 0, 0]], [[2.0, 0, 0]], 1.0) == pytest.approx([0.0])
    with pytest.raises(ValueError, match="shape"):
        axis_error_deg(np.zeros((2, 3)), np.zeros((2, 2)))


def test_baselines_keep_detections_and_replace_motion(data_dir, gt):
    train = GroundTruth.from_dir(data_dir, "train")
    dets = gt_detections(gt)
    most = run_baseline("mostfreq", dets, gt, train)
    assert [p["category_id"] for p in most] == [p["category_id"] for p in dets]
    assert [p["motion"]["type"] for p in most] == [p["motion"]["type"] for p in dets]  # one type per category
    result = evaluate_predictions(gt, most)
    assert result["PDet"] == pytest.approx(100.0) and result["PDet+MA"] == pytest.approx(100.0)
    rand = evaluate_predictions(gt, run_baseline("randmot", dets, gt, None, seed=1))
    assert rand["PDet"] < 100.0
    with pytest.raises(ValueError, match="valid baselines"):
        run_baseline("nope", dets, gt, train)


def test_nearest_rotation_is_a_proper_rotation_and_the_pose_error_its_angle():
    from opdsynth.learn.evaluation.metrics import nearest_rotation, rotation_error_deg

    t = np.radians(30.0)
    rz = np.array([[np.cos(t), -np.sin(t), 0.0], [np.sin(t), np.cos(t), 0.0], [0.0, 0.0, 1.0]])
    assert np.allclose(nearest_rotation(rz), rz)
    assert np.allclose(nearest_rotation(2.5 * rz), rz)  # a scaled rotation: the scale goes
    # a block of det < 0 (a mirrored pose): the nearest proper rotation, never a reflection
    mirrored = rz @ np.diag([1.0, 1.0, -0.9])
    r = nearest_rotation(mirrored)
    assert np.isclose(np.linalg.det(r), 1.0) and np.allclose(r.T @ r, np.eye(3)) and np.allclose(r, rz)
    assert np.isclose(rotation_error_deg(rz, np.eye(3)), 30.0)
    assert np.isclose(rotation_error_deg(3.0 * rz, rz), 0.0, atol=1e-6)
    with pytest.raises(ValueError, match=r"shape \(3, 3\), got \(2, 2\)"):
        nearest_rotation(np.eye(2))


def test_axis_snapping_goes_through_the_predicted_pose_and_keeps_the_rest():
    from opdsynth.learn.predict import snap_axes, snap_to_object_axis

    assert snap_to_object_axis([0.1, -0.9, 0.2]).tolist() == [0.0, -1.0, 0.0]
    t = np.radians(40.0)
    r_world_cam = np.array([[np.cos(t), 0.0, np.sin(t)], [0.0, 1.0, 0.0], [-np.sin(t), 0.0, np.cos(t)]])
    pose = np.eye(4)
    pose[:3, :3], pose[:3, 3] = r_world_cam, [0.5, -1.0, 2.0]
    # a camera-frame axis 6 degrees off the object's z axis
    off = np.array([np.sin(np.radians(6.0)), 0.0, np.cos(np.radians(6.0))])
    record = {"image_id": 3, "score": 0.9, "extrinsic": pose.T.reshape(16).tolist(),
              "motion": {"type": "rotation", "axis": (r_world_cam.T @ off).tolist(), "origin": [1.0, 2.0, 3.0]}}  # fmt: skip
    (snapped,) = snap_axes([record])
    assert np.allclose(r_world_cam @ np.asarray(snapped["motion"]["axis"]), [0.0, 0.0, 1.0])
    assert snapped["motion"]["origin"] == [1.0, 2.0, 3.0] and snapped["score"] == 0.9
    assert record["motion"]["axis"] != snapped["motion"]["axis"]  # the input record is left as it was
    with pytest.raises(ValueError, match="image 4 has no 'extrinsic'"):
        snap_axes([{"image_id": 4, "motion": {"axis": [0.0, 0.0, 1.0]}}])
