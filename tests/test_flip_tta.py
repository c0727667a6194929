"""The test-time flip (opdsynth/learn/tta.py): the mirror reading taken back to the image's frame is the image's
own where the model is right (the training flip `hflip_sample` undone: boxes, masks, axes, origins and the
pose), and the fusion of two readings: matching, scores, the pose and the object-frame axis."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from fixtures_dataset import write_fixture_dataset
from pycocotools import mask as mask_utils

from opdsynth.dataset.records import col_major, matrix4_from_col_major
from opdsynth.learn.data import OpdDataset, hflip_sample
from opdsynth.learn.evaluation.metrics import rotation_error_deg
from opdsynth.learn.predict import detections_to_records
from opdsynth.learn.tta import FlipFuseConfig, fuse_flip_records, fuse_flip_split, unflip_records


def _output(target: dict[str, torch.Tensor], scores: list[float] | None = None) -> dict[str, torch.Tensor]:
    """A model output that says exactly the target (a right model), to read with `detections_to_records`."""
    n = len(target["boxes"])
    type_scores = torch.nn.functional.one_hot(target["motion_type"], 2).float()
    return {
        "boxes": target["boxes"],
        "labels": target["labels"],
        "scores": torch.tensor(scores if scores is not None else [0.9] * n),
        "masks": target["masks"][:, None].float(),
        "motion_type": target["motion_type"],
        "motion_type_scores": type_scores,
        "motion_axis": target["motion_axis"],
        "motion_origin": target["motion_origin"],
        "extrinsic": target["extrinsic"],
    }


@pytest.fixture(scope="module")
def fixture_dataset(tmp_path_factory) -> OpdDataset:
    root = write_fixture_dataset(tmp_path_factory.mktemp("flip") / "data", size=64)
    return OpdDataset(root, "train", "rgbd")


def test_the_mirror_reading_unflipped_is_the_image_own(fixture_dataset):
    """A model right on the mirror image (the training flip's target) reads, taken back, what it reads on the
    image: the same boxes, masks, camera-frame axes and origins, and the same camera pose."""
    checked = 0
    for index in range(len(fixture_dataset)):
        image, target = fixture_dataset[index]
        if len(target["boxes"]) == 0:
            continue
        _, flipped = hflip_sample(image, target, mirror_motion=True, mirror_extrinsic=True)
        own = detections_to_records(_output(target), 1)
        back = unflip_records(detections_to_records(_output(flipped), 1), image.shape[-1])
        for a, b in zip(own, back, strict=True):
            assert np.allclose(a["bbox"], b["bbox"], atol=1e-4)
            assert (mask_utils.decode(a["segmentation"]) == mask_utils.decode(b["segmentation"])).all()
            assert np.allclose(a["motion"]["axis"], b["motion"]["axis"], atol=1e-6)
            assert np.allclose(a["motion"]["origin"], b["motion"]["origin"], atol=1e-6)
            assert np.allclose(a["extrinsic"], b["extrinsic"], atol=1e-6)
        # the mirror image's own pose is another one (a camera on the mirrored object), so the check can fail
        assert not np.allclose(detections_to_records(_output(flipped), 1)[0]["extrinsic"], own[0]["extrinsic"])
        checked += 1
    assert checked >= 2


def _record(image_id, category, bbox, score, axis_cam, extrinsic, kind="rotation", type_score=0.9):
    mask = np.zeros((64, 64), np.uint8)
    x, y, w, h = (int(v) for v in bbox)
    mask[y : y + h, x : x + w] = 1
    rle = mask_utils.encode(np.asfortranarray(mask))
    return {
        "image_id": image_id,
        "category_id": category,
        "bbox": list(map(float, bbox)),
        "score": score,
        "segmentation": {"size": [64, 64], "counts": rle["counts"].decode("ascii")},
        "motion": {"type": kind, "axis": list(axis_cam), "origin": [0.1, 0.2, -2.0], "type_score": type_score},
        "extrinsic": col_major(extrinsic),
    }


def _pose(yaw_deg: float) -> np.ndarray:
    c, s = math.cos(math.radians(yaw_deg)), math.sin(math.radians(yaw_deg))
    t = np.eye(4)
    t[:3, :3] = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])
    t[:3, 3] = [0.5, -1.0, 2.0]
    return t


def test_fusion_averages_the_two_readings_in_the_object_frame():
    pose_a, pose_b = _pose(10.0), _pose(-10.0)
    # the same object-frame axis read 20 degrees apart (about z), the second with the opposite sign (a line)
    axis_obj_a = np.array([math.cos(math.radians(10)), math.sin(math.radians(10)), 0.0])
    axis_obj_b = -np.array([math.cos(math.radians(-10)), math.sin(math.radians(-10)), 0.0])
    a = _record(1, 2, (10, 10, 20, 30), 0.8, pose_a[:3, :3].T @ axis_obj_a, pose_a)
    b = _record(1, 2, (11, 10, 20, 30), 0.8, pose_b[:3, :3].T @ axis_obj_b, pose_b, type_score=0.7)
    (fused,) = fuse_flip_records([a], [b], FlipFuseConfig(score="mean"))
    pose = matrix4_from_col_major(fused["extrinsic"])
    assert rotation_error_deg(pose[:3, :3], np.eye(3)) < 1e-6  # the rotation between +-10 degrees of yaw
    assert np.allclose(pose[:3, 3], [0.5, -1.0, 2.0])
    axis_obj = pose[:3, :3] @ np.asarray(fused["motion"]["axis"])
    assert np.allclose(axis_obj, [1.0, 0.0, 0.0], atol=1e-9)  # the bisector, the sign of the image's own
    assert fused["motion"]["type"] == "rotation" and fused["motion"]["type_score"] == pytest.approx(0.8)
    assert fused["score"] == pytest.approx(0.8)
    assert fused["bbox"] == a["bbox"] and fused["segmentation"] == a["segmentation"]


def test_fusion_matches_by_category_and_box_and_scores_the_unmatched_lower():
    pose = _pose(0.0)
    a1 = _record(1, 2, (10, 10, 20, 30), 0.9, [1, 0, 0], pose)
    a2 = _record(1, 1, (40, 40, 10, 10), 0.6, [0, 1, 0], pose, kind="translation")
    b_far = _record(1, 2, (40, 40, 10, 10), 0.9, [0, 0, 1], pose)  # a door where a2 is a drawer: no match
    b_door = _record(1, 2, (12, 10, 20, 30), 0.5, [1, 0, 0], pose)
    fused = fuse_flip_records([a1, a2], [b_far, b_door], FlipFuseConfig(score="mean"))
    assert fused[0]["score"] == pytest.approx(0.7)  # a1 with b_door
    assert fused[1]["score"] == pytest.approx(0.3)  # a2 alone: halved
    assert fused[1]["motion"]["type"] == "translation"
    kept = fuse_flip_records([a1, a2], [b_far, b_door], FlipFuseConfig(score="keep"))
    assert [r["score"] for r in kept] == [0.9, 0.6]
    scores_only = fuse_flip_records([a1], [b_door], FlipFuseConfig(score="mean", motion=False))
    assert scores_only[0]["motion"] == a1["motion"] and scores_only[0]["extrinsic"] == a1["extrinsic"]
    # a split: images fused apart, an image with no mirror reading keeps its motion and halves its scores
    other = _record(2, 2, (10, 10, 20, 30), 0.4, [1, 0, 0], pose)
    split = fuse_flip_split([a1, other], [b_door], FlipFuseConfig(score="mean"))
    assert [r["image_id"] for r in split] == [1, 2]
    assert split[0]["score"] == pytest.approx(0.7) and split[1]["score"] == pytest.approx(0.2)


def test_flip_settings_are_checked():
    with pytest.raises(ValueError, match="unknown flip score 'max'"):
        FlipFuseConfig(score="max")
    with pytest.raises(ValueError, match="match_iou"):
        FlipFuseConfig(match_iou=0.0)


def test_validation_reads_each_image_once(tmp_path, monkeypatch):
    """The stage-1 best is chosen on the valid split read without the flip, whatever the checkpoint's
    `test_flip` (a test-time setting, not read in training): the records the validation scores are the single
    reading's, which differ from the flipped reading's."""
    import dataclasses

    import opdsynth.learn.run_io as run_io
    from opdsynth.learn.model.opdrcnn import OpdRcnnConfig, build_opdrcnn
    from opdsynth.learn.predict import predict_dataset

    root = write_fixture_dataset(tmp_path / "data", size=64, views=2, models={"train": (101,), "valid": (201,)})
    config = OpdRcnnConfig(
        model="opdrcnn-o", input="rgbd", backbone="resnet18", fpn_channels=16, mask_head_channels=(16,),
        representation_size=32, box_batch_size_per_image=16, score_thresh=0.0, test_flip=True,
    )  # fmt: skip
    torch.manual_seed(0)
    flipping = build_opdrcnn(config).eval()
    plain = build_opdrcnn(dataclasses.replace(config, test_flip=False)).eval()
    plain.load_state_dict(flipping.state_dict())
    scored = []
    real_evaluate = run_io.evaluate_predictions
    monkeypatch.setattr(
        run_io, "evaluate_predictions", lambda gt, p, c: scored.append(p) or real_evaluate(gt, p, c)
    )
    valid = run_io.ValidSubset(root, "rgbd", 0, 100, torch.device("cpu"), num_workers=0)
    valid(flipping)
    dataset = OpdDataset(root, "valid", "rgbd")
    read_once = predict_dataset(plain, dataset, num_workers=0)
    read_flipped = predict_dataset(flipping, dataset, num_workers=0)
    assert read_once and scored == [read_once]
    assert [r["score"] for r in read_flipped] != [r["score"] for r in read_once]
