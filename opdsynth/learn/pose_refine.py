"""Test-time refinement of OpdRcnn-O's predicted camera pose from the image's depth.

OpdRcnn-O regresses one camera pose per image; on the 4 real test objects of the transfer benchmark half the
images' poses are more than 10 degrees off (the +MA threshold), so a right object-frame axis is still wrong in
the camera. The faces of PartNet-Mobility's cabinets, ovens, safes and tables, and of opdsynth's own objects,
lie along the object's axes (a Manhattan frame), and the depth image shows them: each pixel's surface normal
(from the back-projected depth) that lies within `gate_deg` of one of the predicted pose's object axes votes
for that axis, and the rotation that best maps the object axes onto their votes (orthogonal Procrustes, with
the predicted rotation as a prior so that one visible face, the front, still fixes the rest) replaces the
predicted one, a few times over. Only the rotation changes: the translation, the boxes, the masks and each
detection's motion in the object frame are kept, and its camera-frame axis and origin are mapped again.

The pixels read are those inside the image's detection boxes scoring at least `min_score` (the object, not
the composited background, whose depth is also in the image). An image with no such box or no normal near
an object axis keeps its predicted pose. Units: depth in metres, angles in degrees. The back-projection is the
dataset's (docs/dataset_format.md): X = (u - cx) d / fx, Y = -(v - cy) d / fy, Z = -d at pixel centres
(u = column + 0.5), an OpenGL camera.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from opdsynth.dataset.records import col_major, matrix4_from_col_major
from opdsynth.learn.evaluation.metrics import nearest_rotation

POSE_REFINES = ("none", "depth")


@dataclass(frozen=True)
class PoseRefineConfig:
    """How `refine_image_records` refines a pose. The gate and the prior weight were chosen by
    benchmarks/pose_refine_trial.py on the own objects' test split of the transfer benchmark (3 seeds of the cpu
    preset, the best mean +MA of a 3 x 3 grid; docs/benchmarks/learning_cpu.md)."""

    gate_deg: float = 30.0  # a normal votes for an object axis within this angle of it
    prior_weight: float = 0.5  # the predicted rotation's weight against the normals' (their votes sum to 1)
    iterations: int = 10  # votes and fit, again from the refined rotation
    min_score: float = 0.5  # the detection boxes whose pixels are read
    step_px: int = 2  # the normal of a pixel from its neighbours this many pixels away
    crease_deg: float = 8.0  # a pixel whose two sides' normals differ more is on a crease (not read)


def depth_normals(
    depth_m: np.ndarray, K: np.ndarray, step_px: int = 2, crease_deg: float = 8.0
) -> tuple[np.ndarray, np.ndarray]:
    """Per-pixel unit surface normals (H, W, 3) in the camera frame, turned towards the camera, and where they
    hold (H, W): depth at the pixel and its four neighbours `step_px` away, no depth jump between them (more
    than 5% of the depth plus 2 cm: an edge), and the normals of the pixel's two sides (right and down, left and
    up) within `crease_deg` of each other (not a crease between two faces, whose mixed normal would pull the
    fit). Depth 0 is no depth."""
    d = np.asarray(depth_m, dtype=np.float64)
    if d.ndim != 2:
        raise ValueError(f"depth must be one (H, W) image, got shape {d.shape}")
    h, w = d.shape
    s = int(step_px)
    normals = np.zeros((h, w, 3))
    valid = np.zeros((h, w), dtype=bool)
    if h <= 2 * s or w <= 2 * s:
        return normals, valid
    v, u = np.mgrid[0:h, 0:w].astype(np.float64) + 0.5  # pixel centres
    points = np.stack([(u - K[0, 2]) * d / K[0, 0], -(v - K[1, 2]) * d / K[1, 1], -d], axis=-1)
    right, left = points[s:-s, 2 * s :], points[s:-s, : -2 * s]
    down, up = points[2 * s :, s:-s], points[: -2 * s, s:-s]
    centre = points[s:-s, s:-s]

    def unit(v: np.ndarray) -> np.ndarray:
        return v / np.maximum(np.linalg.norm(v, axis=-1, keepdims=True), 1e-12)

    n = unit(np.cross(right - left, down - up))
    one_side, other_side = (
        unit(np.cross(right - centre, down - centre)),
        unit(np.cross(centre - left, centre - up)),
    )
    n[(n * centre).sum(-1) > 0] *= -1.0  # towards the camera at the origin
    dc = d[s:-s, s:-s]
    around = (d[s:-s, 2 * s :], d[s:-s, : -2 * s], d[2 * s :, s:-s], d[: -2 * s, s:-s])
    ok = (dc > 0) & np.logical_and.reduce([a > 0 for a in around])
    jump = np.maximum(np.abs(around[0] - around[1]), np.abs(around[2] - around[3]))
    ok &= jump < 0.05 * dc + 0.02
    ok &= (one_side * other_side).sum(-1) >= np.cos(np.radians(crease_deg))
    normals[s:-s, s:-s], valid[s:-s, s:-s] = n, ok
    return normals, valid


def refine_rotation(
    rotation_pred: np.ndarray, normals_cam: np.ndarray, config: PoseRefineConfig = PoseRefineConfig()
) -> np.ndarray | None:
    """The camera-to-object rotation (T_world_cam's block) refined by surface normals (N, 3) in the camera
    frame; None when no normal lies within the gate of an object axis (nothing seen to refine by)."""
    normals_cam = np.asarray(normals_cam, dtype=np.float64).reshape(-1, 3)
    if len(normals_cam) == 0:
        return None
    rotation = nearest_rotation(rotation_pred)
    cos_gate = np.cos(np.radians(config.gate_deg))
    refined = None
    for _ in range(config.iterations):
        axes_cam = rotation.T  # column k: object axis k in the camera frame
        dots = normals_cam @ axes_cam
        k = np.abs(dots).argmax(axis=1)
        best = dots[np.arange(len(k)), k]
        keep = np.abs(best) >= cos_gate
        if not keep.any():
            break
        votes = np.zeros((int(keep.sum()), 3))
        votes[np.arange(len(votes)), k[keep]] = np.sign(best[keep])  # the signed object axis each normal is
        fit = normals_cam[keep].T @ votes / len(normals_cam) + config.prior_weight * axes_cam
        rotation = nearest_rotation(fit).T
        refined = rotation
    return refined


def refine_image_records(
    records: list[dict[str, Any]],
    depth_m: np.ndarray,
    K: np.ndarray,
    config: PoseRefineConfig = PoseRefineConfig(),
) -> list[dict[str, Any]]:
    """One image's OpdRcnn-O records (their shared `extrinsic`) with the pose's rotation refined by the depth
    and each motion mapped to the camera again from its object frame; unchanged when nothing refines it."""
    if not records:
        return records
    if records[0].get("extrinsic") is None:
        raise ValueError(
            f"pose refinement needs OpdRcnn-O's predicted camera pose; the prediction of image "
            f"{records[0]['image_id']} has no 'extrinsic' (an OpdRcnn-C checkpoint?)"
        )
    normals, valid = depth_normals(depth_m, K, config.step_px, config.crease_deg)
    inside = np.zeros_like(valid)
    h, w = valid.shape
    for r in records:
        if r["score"] >= config.min_score:
            x, y, bw, bh = r["bbox"]
            inside[
                max(0, int(y)) : min(h, int(np.ceil(y + bh))), max(0, int(x)) : min(w, int(np.ceil(x + bw)))
            ] = True
    if not inside.any():
        return records
    pose = matrix4_from_col_major(records[0]["extrinsic"], "a prediction's extrinsic")
    rotation = refine_rotation(pose[:3, :3], normals[valid & inside], config)
    if rotation is None:
        return records
    block, t = pose[:3, :3], pose[:3, 3]
    refined = pose.copy()
    refined[:3, :3] = rotation
    extrinsic = col_major(refined)
    out = []
    for r in records:  # the object-frame motion as the predicted pose gives it, to the camera by the refined one
        axis_obj = block @ np.asarray(r["motion"]["axis"], dtype=np.float64)
        origin_obj = block @ np.asarray(r["motion"]["origin"], dtype=np.float64) + t
        axis_cam = rotation.T @ axis_obj
        axis_cam /= max(float(np.linalg.norm(axis_cam)), 1e-12)
        origin_cam = rotation.T @ (origin_obj - t)
        motion = dict(r["motion"], axis=axis_cam.tolist(), origin=origin_cam.tolist())
        out.append(dict(r, motion=motion, extrinsic=extrinsic))
    return out


def refine_split_records(
    records: list[dict[str, Any]], data_dir: Path, split: str, config: PoseRefineConfig = PoseRefineConfig()
) -> list[dict[str, Any]]:
    """OpdRcnn-O's records of a split (`opdsynth predict` of it) refined image by image with the depth files of
    `data_dir` (`refine_image_records`); the order kept. What `predict --pose-refine depth` does while it
    predicts, for predictions made without it."""
    from opdsynth.dataset.reader import annotation_path, depth_path, intrinsic_matrix, load_coco, read_channels

    images = load_coco(annotation_path(data_dir, split)).imgs
    by_image: dict[int, list[int]] = {}
    for index, r in enumerate(records):
        by_image.setdefault(int(r["image_id"]), []).append(index)
    out = list(records)
    for image_id, indices in by_image.items():
        if image_id not in images:
            raise ValueError(f"prediction of image {image_id}: no such image in the {split} split of {data_dir}")
        info = images[image_id]
        depth_mm = read_channels(None, depth_path(data_dir, info["depth_file_name"]), "depth")[0]
        depth_m = depth_mm.astype(np.float64) / 1000.0  # as predict reads it
        K = intrinsic_matrix(info, *depth_m.shape)
        refined = refine_image_records([records[i] for i in indices], depth_m, K, config)
        for i, r in zip(indices, refined, strict=True):
            out[i] = r
    return out
