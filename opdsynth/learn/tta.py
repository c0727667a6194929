"""Test-time flip: an image's predictions fused with those of its left-right mirror image.

The model is trained on flipped images too (`data.hflip_sample`), so its predictions on the mirror image are a
second reading of the same parts. `unflip_records` takes the records predicted on the mirror image back into
the image's own frame: the box and mask mirrored, the camera-frame axis and origin with x negated, and the
predicted camera pose T_world_cam taken back through M_obj · T · M_cam (an involution; `data.mirrored_extrinsic`
for the 12-vector). `fuse_flip_records` then merges the two readings of one image:

- the image's pose: the rotation nearest to the sum of the two predicted rotation blocks, the mean translation;
- each detection of the image matched to the mirror reading's best one of the same category (box IoU at least
  `match_iou`, greedy by score): its motion type by the mean of the two rotation probabilities, its axis by the
  score-weighted mean of the two object-frame axes (a line: the second's sign turned to the first's), its origin
  by the mean of the two object-frame origins, both mapped to the camera by the fused pose;
- with `score="mean"` its score is the mean of the two (an unmatched detection's halved: a part seen in one
  reading only is less sure); with `score="keep"` the image's own.

Boxes and masks are the image's own; a record without a pose (OpdRcnn-C) has its camera-frame axis and origin
fused directly. Frames: the dataset's (docs/dataset_format.md); a pose is 16 column-major numbers.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from pycocotools import mask as mask_utils

from opdsynth.dataset.records import col_major, matrix4_from_col_major
from opdsynth.learn.data import OBJECT_MIRROR
from opdsynth.learn.evaluation.metrics import nearest_rotation

FLIP_SCORES = ("keep", "mean")
# The mirror of the object frame (y, left-right: the training flip's) and of the camera frame (x) that a
# left-right flip of the image pairs with
_M_OBJ = np.diag([*OBJECT_MIRROR, 1.0])
_M_CAM = np.diag([-1.0, 1.0, 1.0, 1.0])


@dataclass(frozen=True)
class FlipFuseConfig:
    match_iou: float = 0.5  # a mirror-reading detection of the same category with at least this box IoU
    score: str = "mean"  # FLIP_SCORES
    motion: bool = True  # False: the pose and the motion are the image's own (the scores alone fused)

    def __post_init__(self) -> None:
        if self.score not in FLIP_SCORES:
            raise ValueError(f"unknown flip score {self.score!r}; valid: {', '.join(FLIP_SCORES)}")
        if not 0.0 < self.match_iou <= 1.0:
            raise ValueError(f"match_iou must be in (0, 1], got {self.match_iou}")


def unflip_records(records: list[dict[str, Any]], width_px: int) -> list[dict[str, Any]]:
    """Records predicted on the left-right mirror of images `width_px` wide, in the images' own frame."""
    out = []
    for r in records:
        x, y, w, h = r["bbox"]
        mask = mask_utils.decode(r["segmentation"])[:, ::-1]
        rle = mask_utils.encode(np.asfortranarray(mask))
        motion = dict(r["motion"])
        motion["axis"] = [-motion["axis"][0], motion["axis"][1], motion["axis"][2]]
        motion["origin"] = [-motion["origin"][0], motion["origin"][1], motion["origin"][2]]
        record = dict(
            r,
            bbox=[width_px - x - w, y, w, h],
            segmentation={"size": [int(v) for v in rle["size"]], "counts": rle["counts"].decode("ascii")},
            motion=motion,
        )
        if r.get("extrinsic") is not None:
            t = matrix4_from_col_major(r["extrinsic"], "a prediction's extrinsic")
            record["extrinsic"] = col_major(_M_OBJ @ t @ _M_CAM)
        out.append(record)
    return out


def _box_iou(a: list[float], b: list[float]) -> float:
    ax2, ay2, bx2, by2 = a[0] + a[2], a[1] + a[3], b[0] + b[2], b[1] + b[3]
    iw = max(0.0, min(ax2, bx2) - max(a[0], b[0]))
    ih = max(0.0, min(ay2, by2) - max(a[1], b[1]))
    inter = iw * ih
    union = a[2] * a[3] + b[2] * b[3] - inter
    return inter / union if union > 0 else 0.0


def _rotation_probability(motion: dict[str, Any]) -> float:
    p = float(motion.get("type_score", 1.0))
    return p if motion["type"] == "rotation" else 1.0 - p


def match_mirrored(
    records: list[dict[str, Any]], mirrored: list[dict[str, Any]], match_iou: float
) -> list[int | None]:
    """For each of one image's records, the index of its mirror reading's match (the same category, the best box
    IoU of at least `match_iou`, each taken once, the records by falling score), or None."""
    order = sorted(range(len(records)), key=lambda i: -float(records[i]["score"]))
    free = set(range(len(mirrored)))
    out: list[int | None] = [None] * len(records)
    for i in order:
        best, best_iou = None, match_iou
        for j in sorted(free):
            if mirrored[j]["category_id"] != records[i]["category_id"]:
                continue
            iou = _box_iou(records[i]["bbox"], mirrored[j]["bbox"])
            if iou >= best_iou:
                best, best_iou = j, iou
        out[i] = best
        free.discard(best)
    return out


def fuse_flip_records(
    records: list[dict[str, Any]], mirrored: list[dict[str, Any]], config: FlipFuseConfig = FlipFuseConfig()
) -> list[dict[str, Any]]:
    """One image's records fused with its mirror reading's (`unflip_records` of the mirror image's), in the
    order of `records`."""
    if not records:
        return []
    matches = match_mirrored(records, mirrored, config.match_iou)
    t_fused = None
    posed = records[0].get("extrinsic") is not None and bool(mirrored) and mirrored[0].get("extrinsic") is not None
    if posed and config.motion:
        t_a = matrix4_from_col_major(records[0]["extrinsic"], "a prediction's extrinsic")
        t_b = matrix4_from_col_major(mirrored[0]["extrinsic"], "a prediction's extrinsic")
        t_fused = np.eye(4)
        t_fused[:3, :3] = nearest_rotation(t_a[:3, :3] + t_b[:3, :3])
        t_fused[:3, 3] = 0.5 * (t_a[:3, 3] + t_b[:3, 3])
    out = []
    for r, j in zip(records, matches, strict=True):
        m = mirrored[j] if j is not None else None
        if not config.motion:
            out.append(dict(r, score=_fused_score(r, m, config)))
        else:
            out.append(_fused(r, m, t_fused, config))
    return out


def _fused_score(r: dict[str, Any], m: dict[str, Any] | None, config: FlipFuseConfig) -> float:
    if config.score == "keep":
        return float(r["score"])
    return 0.5 * (float(r["score"]) + (float(m["score"]) if m is not None else 0.0))


def _to_frame(r: dict[str, Any], posed: bool) -> tuple[np.ndarray, np.ndarray]:
    """A record's axis and origin in its object frame (through its own predicted pose), or its camera's."""
    axis = np.asarray(r["motion"]["axis"], dtype=np.float64)
    origin = np.asarray(r["motion"]["origin"], dtype=np.float64)
    if not posed:
        return axis, origin
    t = matrix4_from_col_major(r["extrinsic"], "a prediction's extrinsic")
    return t[:3, :3] @ axis, t[:3, :3] @ origin + t[:3, 3]


def _fused(
    r: dict[str, Any], m: dict[str, Any] | None, t_fused: np.ndarray | None, config: FlipFuseConfig
) -> dict[str, Any]:
    posed = t_fused is not None
    axis_a, origin_a = _to_frame(r, posed)
    motion = dict(r["motion"])
    if m is not None:
        axis_b, origin_b = _to_frame(m, posed)
        axis_a = axis_a / max(float(np.linalg.norm(axis_a)), 1e-12)
        axis_b = axis_b / max(float(np.linalg.norm(axis_b)), 1e-12)
        if float(axis_a @ axis_b) < 0:
            axis_b = -axis_b
        s_a, s_b = float(r["score"]), float(m["score"])
        axis_a = (s_a * axis_a + s_b * axis_b) / max(s_a + s_b, 1e-12)
        origin_a = 0.5 * (origin_a + origin_b)
        p_rot = 0.5 * (_rotation_probability(r["motion"]) + _rotation_probability(m["motion"]))
        motion["type"] = "rotation" if p_rot >= 0.5 else "translation"
        motion["type_score"] = p_rot if p_rot >= 0.5 else 1.0 - p_rot
    axis_a = axis_a / max(float(np.linalg.norm(axis_a)), 1e-12)
    if posed:
        rotation = t_fused[:3, :3]
        axis_cam = rotation.T @ axis_a
        origin_cam = rotation.T @ (origin_a - t_fused[:3, 3])
    else:
        axis_cam, origin_cam = axis_a, origin_a
    motion["axis"] = [float(v) for v in axis_cam]
    motion["origin"] = [float(v) for v in origin_cam]
    out = dict(r, score=_fused_score(r, m, config), motion=motion)
    if posed:
        out["extrinsic"] = col_major(t_fused)
    return out


def fuse_flip_split(
    records: list[dict[str, Any]], mirrored: list[dict[str, Any]], config: FlipFuseConfig = FlipFuseConfig()
) -> list[dict[str, Any]]:
    """A split's records fused image by image with the mirror reading's (already unflipped), in image order."""
    by_image: dict[int, list[dict[str, Any]]] = {}
    for r in mirrored:
        by_image.setdefault(int(r["image_id"]), []).append(r)
    images: dict[int, list[dict[str, Any]]] = {}
    for r in records:
        images.setdefault(int(r["image_id"]), []).append(r)
    out = []
    for image_id, own in images.items():
        out += fuse_flip_records(own, by_image.get(image_id, []), config)
    return out
