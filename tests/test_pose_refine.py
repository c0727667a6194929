"""OpdRcnn-O's test-time pose refinement from depth (opdsynth/learn/pose_refine.py) and where it is switched on:
the normals of a known plane, a perturbed pose brought back by the faces it sees, the motion kept in the object
frame, the refusals, and the `cpu` preset's test-time settings."""

from __future__ import annotations

import dataclasses
import json
import math
from pathlib import Path

import numpy as np
import pytest
from fixtures_dataset import write_fixture_dataset
from PIL import Image

from opdsynth.dataset.reader import depth_path, extrinsic_matrix, intrinsic_matrix
from opdsynth.dataset.records import col_major, matrix4_from_col_major
from opdsynth.learn.configs import TrainConfig
from opdsynth.learn.evaluation.metrics import rotation_error_deg
from opdsynth.learn.model.opdrcnn import OpdRcnnConfig
from opdsynth.learn.pose_refine import PoseRefineConfig, depth_normals, refine_image_records, refine_rotation
from opdsynth.learn.presets import apply_preset
from opdsynth.render.plan import intrinsic_K, sample_view


def _rotation_about(axis, deg: float) -> np.ndarray:
    a = np.asarray(axis, float) / np.linalg.norm(axis)
    k = np.array([[0, -a[2], a[1]], [a[2], 0, -a[0]], [-a[1], a[0], 0]])
    t = math.radians(deg)
    return np.eye(3) + math.sin(t) * k + (1 - math.cos(t)) * k @ k


def _box_depth(size: int, t_world_cam: np.ndarray, K: np.ndarray, lo, hi) -> np.ndarray:
    """Planar depth (m) of an axis-aligned box [lo, hi] seen by the camera, at pixel centres (ray casting)."""
    u, v = np.meshgrid(np.arange(size) + 0.5, np.arange(size) + 0.5)
    rays = (
        np.stack([(u - K[0, 2]) / K[0, 0], -(v - K[1, 2]) / K[1, 1], -np.ones_like(u)], -1) @ t_world_cam[:3, :3].T
    )
    eye = t_world_cam[:3, 3]
    best = np.full(u.shape, np.inf)
    for axis in range(3):
        for bound in (lo[axis], hi[axis]):
            with np.errstate(divide="ignore", invalid="ignore"):
                s = (bound - eye[axis]) / rays[..., axis]
            hit = eye + s[..., None] * rays
            others = [i for i in range(3) if i != axis]
            inside = (s > 0) & np.logical_and.reduce(
                [(hit[..., i] >= lo[i] - 1e-9) & (hit[..., i] <= hi[i] + 1e-9) for i in others]
            )
            best = np.where(inside & (s < best), s, best)
    return np.where(np.isfinite(best), best, 0.0)


def test_normals_of_a_plane_face_the_camera_and_edges_are_dropped():
    K = intrinsic_K(64, 50.0)
    view = sample_view(np.random.default_rng(1), 0, (0.0, 0.0, 0.0), 1.0)
    t = np.asarray(view.T_world_cam)
    depth = _box_depth(64, t, K, np.array([-0.5, -0.5, -0.5]), np.array([0.5, 0.5, 0.5]))
    normals, valid = depth_normals(depth, K)
    assert valid.sum() > 500
    # every valid normal is one of the box's visible face normals (object axes, in the camera frame)
    faces_cam = np.concatenate([t[:3, :3].T, -t[:3, :3].T], axis=1).T  # rows: +-x, +-y, +-z of the object
    off = np.degrees(np.arccos(np.clip(np.max(normals[valid] @ faces_cam.T, axis=1), -1, 1)))
    assert np.median(off) < 0.1 and off.max() < 8.0  # the crease check keeps mixed normals out
    loose, loose_valid = depth_normals(depth, K, crease_deg=180.0)  # without it, pixels on creases come in
    assert np.degrees(np.arccos(np.clip(np.max(loose[loose_valid] @ faces_cam.T, axis=1), -1, 1))).max() > 20.0
    # they face the camera: towards the origin from the back-projected point
    assert (normals[valid][:, 2] > -1.0).all() and ((normals[valid] @ faces_cam.T).max(1) > 0).all()
    assert not valid[depth == 0].any()  # no depth, no normal
    with pytest.raises(ValueError, match="one \\(H, W\\) image"):
        depth_normals(np.zeros((2, 8, 8)), K)


def test_a_perturbed_pose_is_brought_back_by_the_faces_it_sees():
    K = intrinsic_K(96, 50.0)
    rng = np.random.default_rng(7)
    lo, hi = np.array([-0.4, -0.6, -0.5]), np.array([0.4, 0.6, 0.5])
    seen_two = 0
    for index in range(6):
        view = sample_view(rng, index, (0.0, 0.0, 0.0), 1.2)
        t = np.asarray(view.T_world_cam)
        normals, valid = depth_normals(_box_depth(96, t, K, lo, hi), K)
        faces_cam = np.concatenate([t[:3, :3].T, -t[:3, :3].T], axis=1).T
        per_face = np.bincount((normals[valid] @ faces_cam.T).argmax(1), minlength=6)
        wrong = t[:3, :3] @ _rotation_about(rng.normal(size=3), 9.0)  # 9 degrees off about a random axis
        assert rotation_error_deg(wrong, t[:3, :3]) == pytest.approx(9.0, abs=1e-6)
        fixed = refine_rotation(wrong, normals[valid])
        if (per_face >= 100).sum() >= 2:  # two faces fix the rotation
            seen_two += 1
            assert rotation_error_deg(fixed, t[:3, :3]) < 1.5, (view.azimuth_deg, view.elevation_deg)
        else:  # one face: its normal comes back
            k = int(per_face.argmax())
            assert (
                np.degrees(
                    np.arccos(np.clip((fixed.T @ np.eye(3)[k % 3]) @ faces_cam[k] * (1 - 2 * (k >= 3)), -1, 1))
                )
                < 0.5
            )
    assert seen_two >= 3
    # only the front face seen: its normal fixes two degrees of freedom, the predicted pose the third
    front = np.tile(-t[:3, :3].T[:, 0], (50, 1))  # the object's -x axis in the camera frame
    turned = t[:3, :3] @ _rotation_about((0, 0, 1), 6.0)  # 6 degrees of azimuth off
    fixed = refine_rotation(turned, front)
    assert np.degrees(np.arccos(np.clip((fixed.T[:, 0] * t[:3, :3].T[:, 0]).sum(), -1, 1))) < 0.5
    # nothing near an object axis (a normal 45 degrees from all of them... within the gate of none): no refinement
    assert refine_rotation(t[:3, :3], np.tile(t[:3, :3].T @ np.array([1, 1, 1]) / math.sqrt(3), (10, 1))) is None
    assert refine_rotation(t[:3, :3], np.zeros((0, 3))) is None


def test_records_keep_their_object_frame_motion_and_the_fixture_pose_comes_back(tmp_path):
    root = write_fixture_dataset(tmp_path / "data", size=64, views=3, models={"test": (301,)})
    coco = json.loads((root / "annotations" / "MotionNet_test.json").read_text())
    image = coco["images"][1]
    t_gt = extrinsic_matrix(image)
    depth = np.asarray(Image.open(depth_path(root, image["depth_file_name"])), np.float64) / 1000.0
    K = intrinsic_matrix(image, *depth.shape)
    wrong = t_gt.copy()
    wrong[:3, :3] = t_gt[:3, :3] @ _rotation_about((0.3, 1.0, 0.2), 8.0)
    wrong[:3, :3] *= 1.1  # a regressed block need not be a rotation
    anns = [a for a in coco["annotations"] if a["image_id"] == image["id"]]
    records = [
        {
            "image_id": image["id"],
            "category_id": a["category_id"],
            "bbox": a["bbox"],
            "score": 0.9,
            "motion": {"type": "rotation", "axis": [0.0, 0.6, 0.8], "origin": [0.1, -0.2, -2.0]},
            "extrinsic": col_major(wrong),
        }
        for a in anns
    ]
    out = refine_image_records(records, depth, K)
    refined = matrix4_from_col_major(out[0]["extrinsic"], "x")
    # the fixture shows its front face only: the front axis comes back, the rest as far as the prior allows
    front_gt, front = t_gt[:3, :3].T[:, 0], refined[:3, :3].T[:, 0]
    assert np.degrees(np.arccos(np.clip(front @ front_gt, -1, 1))) < 1.0
    assert rotation_error_deg(refined[:3, :3], t_gt[:3, :3]) < rotation_error_deg(wrong[:3, :3], t_gt[:3, :3])
    assert np.allclose(refined[:3, 3], wrong[:3, 3])  # the translation as predicted
    for before, after in zip(records, out, strict=True):
        axis_obj = wrong[:3, :3] @ np.asarray(before["motion"]["axis"])
        mapped = refined[:3, :3] @ np.asarray(after["motion"]["axis"])
        assert np.allclose(mapped / np.linalg.norm(mapped), axis_obj / np.linalg.norm(axis_obj), atol=1e-9)
        origin_obj = wrong[:3, :3] @ np.asarray(before["motion"]["origin"]) + wrong[:3, 3]
        assert np.allclose(refined[:3, :3] @ np.asarray(after["motion"]["origin"]) + refined[:3, 3], origin_obj)
        assert {k: v for k, v in after.items() if k not in ("motion", "extrinsic")} == {
            k: v for k, v in before.items() if k not in ("motion", "extrinsic")
        }
    # no box scoring min_score: nothing read, the records as they were
    low = [dict(r, score=0.2) for r in records]
    assert refine_image_records(low, depth, K) == low
    assert refine_image_records(records, depth, K, PoseRefineConfig(min_score=0.95)) == records
    with pytest.raises(ValueError, match="needs OpdRcnn-O's predicted camera pose; the prediction of image"):
        refine_image_records([{k: v for k, v in records[0].items() if k != "extrinsic"}], depth, K)


def test_the_settings_are_checked_and_the_cpu_preset_sets_them_only_where_they_apply():
    OpdRcnnConfig(model="opdrcnn-o", input="rgbd", pose_refine="depth", axis_snap=True)
    with pytest.raises(ValueError, match="unknown pose_refine 'normals'; valid: none, depth"):
        OpdRcnnConfig(model="opdrcnn-o", input="rgbd", pose_refine="normals")
    with pytest.raises(ValueError, match="pose_refine \\(--pose-refine\\) needs OpdRcnn-O's .* 'opdrcnn-c'"):
        OpdRcnnConfig(model="opdrcnn-c", input="rgbd", pose_refine="depth")
    with pytest.raises(ValueError, match="axis_snap \\(--axis-snap\\) needs OpdRcnn-O's"):
        OpdRcnnConfig(model="opdrcnn-c", axis_snap=True)
    with pytest.raises(ValueError, match="reads the depth channel; input 'rgb' has none"):
        OpdRcnnConfig(model="opdrcnn-o", input="rgb", pose_refine="depth")
    base = TrainConfig(data_dir=Path("d"), out_dir=Path("o"))
    o_rgbd = apply_preset(dataclasses.replace(base, model="opdrcnn-o", input="rgbd"), "cpu", {"model", "input"})
    assert (o_rgbd.pose_refine, o_rgbd.axis_snap) == ("depth", True)
    o_rgb = apply_preset(dataclasses.replace(base, model="opdrcnn-o"), "cpu", {"model"})
    assert (o_rgb.pose_refine, o_rgb.axis_snap) == ("none", True)  # no depth: the snap only
    c = apply_preset(base, "cpu")
    assert (c.pose_refine, c.axis_snap) == ("none", False)  # OpdRcnn-C predicts no pose
    # a user's own value is kept as given, and training refuses it where it cannot apply
    asked = apply_preset(dataclasses.replace(base, pose_refine="depth"), "cpu", {"pose_refine"})
    assert asked.pose_refine == "depth"
    from opdsynth.learn.train import train

    with pytest.raises(ValueError, match="pose_refine \\(--pose-refine\\) needs OpdRcnn-O's"):
        train(asked)


def test_a_checkpoint_records_its_test_time_motion_and_the_benchmark_runs_stay_the_same(tmp_path):
    """Training records `pose_refine`, `axis_snap` and `test_flip` in the checkpoint (predict uses them unless told
    otherwise); they are not read in training, so the transfer benchmark takes a run that differs only in them as
    the same run."""
    import sys

    import torch

    from opdsynth.learn.configs import PredictConfig
    from opdsynth.learn.predict import predict_split
    from opdsynth.learn.train import train

    root = write_fixture_dataset(tmp_path / "data", size=64, views=2, models={"train": (101,), "test": (301,)})
    config = TrainConfig(
        data_dir=root, out_dir=tmp_path / "run", model="opdrcnn-o", input="rgbd", backbone="resnet18", steps=2,
        stages=1, num_workers=0, fpn_channels=16, mask_head_channels=(16,), representation_size=32,
        box_batch_size_per_image=16, pose_refine="depth", axis_snap=True, test_flip=True,
    )  # fmt: skip
    train(config)
    ckpt = torch.load(tmp_path / "run" / "checkpoint.pt", map_location="cpu", weights_only=True)
    assert (ckpt["model_config"]["pose_refine"], ckpt["model_config"]["axis_snap"]) == ("depth", True)
    assert ckpt["model_config"]["test_flip"] is True
    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
    import transfer

    assert transfer._same_run(
        ckpt, dataclasses.replace(config, pose_refine="none", axis_snap=False, test_flip=False)
    )
    assert not transfer._same_run(ckpt, dataclasses.replace(config, steps=3))
    # the checkpoint's settings by default; none and no snap when asked: the raw records, whose axes are not all
    # along object axes (the snapped ones are)
    base = PredictConfig(root, tmp_path / "run", "test", device="cpu", num_workers=0)
    default = predict_split(base)
    raw = predict_split(dataclasses.replace(base, pose_refine="none", axis_snap=False, test_flip=False))
    assert default and [p["bbox"] for p in default] == [p["bbox"] for p in raw]
    # the flip fuses the scores with the mirror reading's: the same boxes, other scores
    unflipped = predict_split(dataclasses.replace(base, test_flip=False))
    assert [p["bbox"] for p in unflipped] == [p["bbox"] for p in default]
    assert [p["score"] for p in unflipped] != [p["score"] for p in default]

    def along_object_axes(records) -> bool:
        for p in records:
            rotation = matrix4_from_col_major(p["extrinsic"], "x")[:3, :3]
            axis = rotation @ np.asarray(p["motion"]["axis"])
            if np.sort(np.abs(axis / np.linalg.norm(axis)))[-1] < 1 - 1e-6:
                return False
        return True

    assert along_object_axes(default) and not along_object_axes(raw)
