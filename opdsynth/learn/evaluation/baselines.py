"""OPD's RandMot and MostFreq baselines: keep a set of detections and replace their motion.

Both choose an axis among the three object-frame axes and an origin among the 27 corners, edge centres,
face centres and centre of the object's ANOCS box (scaled by the GT object box of urdf-attr.json, as in
the paper), then map them to the camera frame with the extrinsic of the detection (`extrinsic`, 16
column-major numbers, when the prediction file has it, as OpdRcnn-O writes) or else the GT camera; in scene
data (obj_info.json) a detection that carries its GT `object_key` uses that object's box and `object_pose`.
RandMot also draws the part category and the motion type at random; MostFreq takes, per predicted part
category, the most frequent type, axis and origin of the training split.
"""

from __future__ import annotations

import itertools
from collections import Counter
from dataclasses import dataclass
from typing import Any

import numpy as np

from opdsynth.dataset.reader import extrinsic_matrix, motion_cam
from opdsynth.dataset.records import CATEGORY_NAMES, MOTION_TYPE_IDS, matrix4_from_col_major
from opdsynth.learn.evaluation.ground_truth import GroundTruth

BASELINES = ("randmot", "mostfreq")
ANOCS_CANDIDATES = np.array(list(itertools.product((-0.5, 0.0, 0.5), repeat=3)), dtype=np.float64)  # (27, 3)
OBJECT_AXES = np.eye(3)


def gt_detections(gt: GroundTruth) -> list[dict[str, Any]]:
    """The GT parts as prediction records of score 1 (masks as RLE), with their GT motion."""
    out = []
    for ann in sorted(gt.coco.anns.values(), key=lambda a: (a["image_id"], a["id"])):
        rle = gt.coco.annToRLE(ann)
        counts = rle["counts"].decode("ascii") if isinstance(rle["counts"], bytes) else rle["counts"]
        m = ann["motion"]
        axis, origin = motion_cam(m)
        det = {
            "image_id": ann["image_id"],
            "category_id": ann["category_id"],
            "bbox": [float(v) for v in ann["bbox"]],
            "score": 1.0,
            "segmentation": {"size": [int(v) for v in rle["size"]], "counts": counts},
            "motion": {"type": m["type"], "axis": list(axis), "origin": list(origin)},
        }
        if "object_key" in ann:  # scenes: the baselines place motion in this part's object (obj_info.json)
            det["object_key"] = ann["object_key"]
        out.append(det)
    return out


def _object_box(attrs: dict[str, Any]) -> tuple[np.ndarray, np.ndarray]:
    lo, hi = np.asarray(attrs["min_bound"], dtype=np.float64), np.asarray(attrs["max_bound"], dtype=np.float64)
    return (lo + hi) / 2.0, np.maximum(hi - lo, 1e-9)


def _nearest_candidate(origin_anocs: np.ndarray, axis_anocs: np.ndarray) -> int:
    """The ANOCS candidate closest to an axis line."""
    a = axis_anocs / max(np.linalg.norm(axis_anocs), 1e-12)
    dist = np.linalg.norm(np.cross(ANOCS_CANDIDATES - origin_anocs, a), axis=1)
    return int(np.argmin(dist))


@dataclass(frozen=True)
class MotionStatistics:
    """Per part category: the most frequent motion type, object axis index and ANOCS origin index."""

    motion_type: dict[int, str]
    axis_index: dict[int, int]
    origin_index: dict[int, int]


def motion_statistics(train_gt: GroundTruth) -> MotionStatistics:
    """MostFreq's statistics over the annotations of a (training) split, in the object frame."""
    types: dict[int, Counter] = {c: Counter() for c in CATEGORY_NAMES}
    axes: dict[int, Counter] = {c: Counter() for c in CATEGORY_NAMES}
    origins: dict[int, Counter] = {c: Counter() for c in CATEGORY_NAMES}
    for ann in train_gt.coco.anns.values():
        c, m = ann["category_id"], ann["motion"]
        if c not in types:
            continue
        axis_obj = np.asarray(m["axis_obj"], dtype=np.float64)
        types[c][m["type"]] += 1
        axes[c][int(np.argmax(np.abs(axis_obj)))] += 1
        if m["type"] == "rotation":
            centre, extent = _box_of(train_gt, ann)
            origin_anocs = (np.asarray(m["origin_obj"], dtype=np.float64) - centre) / extent
            origins[c][_nearest_candidate(origin_anocs, axis_obj / extent)] += 1
    total_types = sum(types.values(), Counter())
    total_axes = sum(axes.values(), Counter())
    total_origins = sum(origins.values(), Counter())
    if not total_types:
        raise ValueError("the training split has no annotation to gather MostFreq statistics from")

    def mode(counter: Counter, fallback: Counter, default):
        return (counter or fallback or Counter([default])).most_common(1)[0][0]

    return MotionStatistics(
        motion_type={c: mode(types[c], total_types, "rotation") for c in CATEGORY_NAMES},
        axis_index={c: mode(axes[c], total_axes, 2) for c in CATEGORY_NAMES},
        origin_index={c: mode(origins[c], total_origins, 13) for c in CATEGORY_NAMES},
    )


def _world_from_camera(gt: GroundTruth, detection: dict[str, Any]) -> np.ndarray:
    """Camera-to-object of a detection: its own `extrinsic`, its GT object's `object_pose` (scenes), or the
    image's extrinsic (single objects: the world is the object frame)."""
    if detection.get("extrinsic") is not None:
        return matrix4_from_col_major(detection["extrinsic"], "a detection's extrinsic")
    info = gt.object_info(detection)
    if info is not None:
        return matrix4_from_col_major(info["object_pose"], "obj_info object_pose")
    return extrinsic_matrix(gt.coco.imgs[detection["image_id"]])


def _box_of(gt: GroundTruth, record: dict[str, Any]) -> tuple[np.ndarray, np.ndarray]:
    """The all-closed box of a record's object: obj_info.json's (scenes) or urdf-attr.json's."""
    return _object_box(gt.object_info(record) or gt.model_attributes(record["image_id"]))


def _with_motion(gt: GroundTruth, det: dict[str, Any], category: int, mtype: str, axis_i: int, origin_i: int):
    centre, extent = _box_of(gt, det)
    axis_obj = OBJECT_AXES[axis_i]
    origin_obj = centre + extent * ANOCS_CANDIDATES[origin_i]
    t_world_cam = _world_from_camera(gt, det)
    r, t = t_world_cam[:3, :3], t_world_cam[:3, 3]
    r_inv = np.linalg.inv(r)
    axis_cam = r_inv @ axis_obj
    origin_cam = r_inv @ (origin_obj - t)
    out = dict(det, category_id=int(category))
    out["motion"] = {
        "type": mtype,
        "axis": (axis_cam / np.linalg.norm(axis_cam)).tolist(),
        "origin": origin_cam.tolist(),
    }
    return out


def mostfreq(detections: list[dict[str, Any]], gt: GroundTruth, stats: MotionStatistics) -> list[dict[str, Any]]:
    out = []
    for det in detections:
        c = det["category_id"]
        if c not in stats.motion_type:
            raise ValueError(f"detection of image {det['image_id']} has unknown category_id {c}")
        out.append(_with_motion(gt, det, c, stats.motion_type[c], stats.axis_index[c], stats.origin_index[c]))
    return out


def randmot(detections: list[dict[str, Any]], gt: GroundTruth, rng: np.random.Generator) -> list[dict[str, Any]]:
    categories = sorted(CATEGORY_NAMES)
    types = sorted(MOTION_TYPE_IDS)
    out = []
    for det in detections:
        out.append(
            _with_motion(
                gt,
                det,
                categories[int(rng.integers(len(categories)))],
                types[int(rng.integers(len(types)))],
                int(rng.integers(3)),
                int(rng.integers(len(ANOCS_CANDIDATES))),
            )
        )
    return out


def run_baseline(
    name: str, detections: list[dict[str, Any]], gt: GroundTruth, train_gt: GroundTruth | None, seed: int = 0
) -> list[dict[str, Any]]:
    """Predictions of baseline `name` on `detections` (e.g. `gt_detections(gt)`)."""
    if name == "randmot":
        return randmot(detections, gt, np.random.default_rng(seed))
    if name == "mostfreq":
        if train_gt is None:
            raise ValueError("mostfreq needs the training split for its statistics")
        return mostfreq(detections, gt, motion_statistics(train_gt))
    raise ValueError(f"unknown baseline {name!r}; valid baselines: {', '.join(BASELINES)}")
