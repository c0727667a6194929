"""OPD's evaluation of openable-part predictions: part- and motion-averaged mAP@0.5 with motion criteria.

Predictions are COCO results (`image_id, category_id, bbox, score, segmentation` as RLE) with
`motion: {type, axis, origin}` in the camera frame of the image. Matching uses mask IoU, greedily by
score within (image, category) as pycocotools does; a matched detection that fails a motion criterion is
a false positive for that criterion and still consumes its GT (OPD's `MotionCocoEval`).

Part-averaged (categories drawer/door/lid): PDet (matched), +M (motion type), +MA (+ axis within 10°),
+MAO (+ origin within 0.25 diagonal for rotations). The diagonal is the matched GT part's object's: from
obj_info.json by the annotation's `object_key` in scene data (as OPDMulti's evaluator), else the image's model's
(urdf-attr.json, as OPD's). GT motion is OPD's `current_*` or, in OPDMulti-flavoured data, `axis`/`origin`. Motion-averaged (`_mt`: the GT category is the GT
motion type, the detection category its predicted type): MDet, +MA, +MAO.
"""

from __future__ import annotations

import contextlib
import copy
import io
from collections import defaultdict
from collections.abc import Callable, Iterable
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np
from pycocotools import mask as mask_utils
from pycocotools.cocoeval import COCOeval

from opdsynth.dataset.reader import motion_cam, segmentation_rle
from opdsynth.dataset.records import CATEGORY_NAMES, MOTION_TYPE_IDS, MOTION_TYPE_NAMES
from opdsynth.learn.configs import EvalConfig
from opdsynth.learn.evaluation.ground_truth import GroundTruth, check_predictions
from opdsynth.learn.evaluation.metrics import (
    average_precision,
    axis_error_deg,
    greedy_match,
    mean_over_categories,
    origin_error,
)

PART_METRICS = ("PDet", "PDet+M", "PDet+MA", "PDet+MAO")
MOTION_METRICS = ("MDet", "MDet+MA", "MDet+MAO")
TRANSLATION = MOTION_TYPE_IDS["translation"]


@dataclass
class _Matches:
    """One row per evaluated detection, in pycocotools' order (image id, then score)."""

    group: np.ndarray
    score: np.ndarray
    matched: np.ndarray  # bool
    type_ok: np.ndarray
    axis_ok: np.ndarray
    origin_ok: np.ndarray
    axis_err: np.ndarray  # degrees, NaN when unmatched
    origin_err: np.ndarray  # diagonal fractions, NaN when unmatched
    gt_rotation: np.ndarray  # bool, matched GT is revolute
    num_gt: dict[int, int]
    det_index: np.ndarray  # the row's detection: its index in `predictions`
    gt_ann_id: np.ndarray  # the matched GT annotation's id, -1 when unmatched


def match_predictions(
    gt: GroundTruth,
    predictions: list[dict[str, Any]],
    gt_group: Callable[[dict[str, Any]], int],
    det_group: Callable[[dict[str, Any]], int],
    config: EvalConfig,
) -> _Matches:
    rows: dict[str, list] = defaultdict(list)
    num_gt: dict[int, int] = defaultdict(int)
    dets_by_image: dict[int, list[tuple[int, dict[str, Any]]]] = defaultdict(list)
    for index, p in enumerate(predictions):
        dets_by_image[p["image_id"]].append((index, p))
    for image_id in gt.image_ids:
        info = gt.coco.imgs[image_id]
        h, w = int(info["height"]), int(info["width"])
        anns = gt.annotations(image_id)
        groups = sorted({gt_group(a) for a in anns} | {det_group(d) for _, d in dets_by_image[image_id]})
        for g in groups:
            g_anns = [a for a in anns if gt_group(a) == g]
            num_gt[g] += len(g_anns)
            dets = [(i, d) for i, d in dets_by_image[image_id] if det_group(d) == g]
            order = np.argsort([-d["score"] for _, d in dets], kind="mergesort")[: config.max_detections]
            dets = [dets[i] for i in order]
            if not dets:
                continue
            if g_anns:
                ious = mask_utils.iou(
                    [segmentation_rle(d["segmentation"], h, w) for _, d in dets],
                    [segmentation_rle(a["segmentation"], h, w) for a in g_anns],
                    [0] * len(g_anns),
                )
            else:
                ious = np.zeros((len(dets), 0))
            match = greedy_match(np.asarray(ious).reshape(len(dets), len(g_anns)), config.iou_threshold)
            for (index, d), m in zip(dets, match, strict=True):
                rows["det_index"].append(index)
                rows["gt_ann_id"].append(int(g_anns[m]["id"]) if m >= 0 else -1)
                rows["group"].append(g)
                rows["score"].append(float(d["score"]))
                rows["matched"].append(m >= 0)
                rows["pred_type"].append(MOTION_TYPE_IDS[d["motion"]["type"]])
                rows["pred_axis"].append(d["motion"]["axis"])
                rows["pred_origin"].append(d["motion"]["origin"])
                a = g_anns[m]["motion"] if m >= 0 else None
                axis, origin = motion_cam(a) if a else ([0.0, 0.0, 1.0], [0.0, 0.0, 0.0])
                rows["gt_type"].append(MOTION_TYPE_IDS[a["type"]] if a else -1)
                rows["gt_axis"].append(axis)
                rows["gt_origin"].append(origin)
                rows["diag"].append(gt.part_diagonal(g_anns[m]) if a else 1.0)
    n = len(rows["score"])
    matched = np.array(rows["matched"], dtype=bool).reshape(n)
    axis_err = np.full(n, np.nan)
    origin_err = np.full(n, np.nan)
    if n:
        axis_err = np.where(matched, axis_error_deg(rows["pred_axis"], rows["gt_axis"]), np.nan)
        origin_err = np.where(
            matched, origin_error(rows["pred_origin"], rows["gt_origin"], rows["gt_axis"], rows["diag"]), np.nan
        )
    pred_type = np.array(rows["pred_type"], dtype=np.int64).reshape(n)
    gt_type = np.array(rows["gt_type"], dtype=np.int64).reshape(n)
    with np.errstate(invalid="ignore"):
        axis_ok = matched & (axis_err <= config.axis_threshold_deg)
        origin_ok = matched & ((pred_type == TRANSLATION) | (origin_err <= config.origin_threshold))
    return _Matches(
        group=np.array(rows["group"], dtype=np.int64).reshape(n),
        score=np.array(rows["score"], dtype=np.float64).reshape(n),
        matched=matched,
        type_ok=matched & (pred_type == gt_type),
        axis_ok=axis_ok,
        origin_ok=origin_ok,
        axis_err=axis_err,
        origin_err=origin_err,
        gt_rotation=matched & (gt_type == MOTION_TYPE_IDS["rotation"]),
        num_gt=dict(num_gt),
        det_index=np.array(rows["det_index"], dtype=np.int64).reshape(n),
        gt_ann_id=np.array(rows["gt_ann_id"], dtype=np.int64).reshape(n),
    )


def _aps(m: _Matches, criteria: dict[str, np.ndarray], groups: Iterable[int]) -> dict[str, dict[int, float]]:
    return {
        name: {g: average_precision(m.score[m.group == g], tp[m.group == g], m.num_gt.get(g, 0)) for g in groups}
        for name, tp in criteria.items()
    }


def _percent(x: float) -> float | None:
    return None if np.isnan(x) else 100.0 * x


def coco_average_precision(gt: GroundTruth, predictions: list[dict[str, Any]], iou_type: str) -> dict[str, Any]:
    """pycocotools' AP, AP50 and AP75 (percent) for 'bbox' or 'segm'."""
    if not predictions:
        return {"AP": 0.0, "AP50": 0.0, "AP75": 0.0}
    results = [
        {k: copy.deepcopy(p[k]) for k in ("image_id", "category_id", "bbox", "score", "segmentation") if k in p}
        for p in predictions
    ]
    with contextlib.redirect_stdout(io.StringIO()):
        dt = gt.coco.loadRes(results)
        ev = COCOeval(gt.coco, dt, iou_type)
        ev.evaluate()
        ev.accumulate()
        ev.summarize()
    return {
        k: (None if ev.stats[i] < 0 else 100.0 * float(ev.stats[i])) for i, k in enumerate(("AP", "AP50", "AP75"))
    }


def evaluate_predictions(
    gt: GroundTruth, predictions: Iterable[dict[str, Any]], config: EvalConfig = EvalConfig()
) -> dict[str, Any]:
    """All metrics of one prediction set. Top-level metric keys are percentages (None without GT)."""
    preds = check_predictions(predictions, gt)
    part = match_predictions(gt, preds, lambda a: a["category_id"], lambda d: d["category_id"], config)
    part_aps = _aps(
        part,
        {
            "PDet": part.matched,
            "PDet+M": part.type_ok,
            "PDet+MA": part.type_ok & part.axis_ok,
            "PDet+MAO": part.type_ok & part.axis_ok & part.origin_ok,
        },
        CATEGORY_NAMES,
    )
    motion = match_predictions(
        gt,
        preds,
        lambda a: MOTION_TYPE_IDS[a["motion"]["type"]],
        lambda d: MOTION_TYPE_IDS[d["motion"]["type"]],
        config,
    )
    motion_aps = _aps(
        motion,
        {
            "MDet": motion.matched,
            "MDet+MA": motion.axis_ok,
            "MDet+MAO": motion.axis_ok & motion.origin_ok,
        },
        MOTION_TYPE_NAMES,
    )
    result: dict[str, Any] = {}
    for name, per in (*part_aps.items(), *motion_aps.items()):
        result[name] = _percent(mean_over_categories(per))
    result["per_category"] = {
        CATEGORY_NAMES[c]: {**{k: _percent(part_aps[k][c]) for k in PART_METRICS}, "num_gt": part.num_gt.get(c, 0)}
        for c in CATEGORY_NAMES
    }
    result["per_motion_type"] = {
        MOTION_TYPE_NAMES[t]: {
            **{k: _percent(motion_aps[k][t]) for k in MOTION_METRICS},
            "num_gt": motion.num_gt.get(t, 0),
        }
        for t in MOTION_TYPE_NAMES
    }
    typed = part.type_ok  # OPD's ERR_ADir / ERR_Orig: over matches of the right motion type
    result["errors"] = {
        "axis_deg_mean": float(np.mean(part.axis_err[typed])) if typed.any() else None,
        "origin_mean": float(np.mean(part.origin_err[typed & part.gt_rotation]))
        if (typed & part.gt_rotation).any()
        else None,
        "num_axis": int(typed.sum()),
        "num_origin": int((typed & part.gt_rotation).sum()),
    }
    if config.coco_metrics:
        result["coco"] = {t: coco_average_precision(gt, preds, t) for t in ("bbox", "segm")}
    result["counts"] = {
        "images": len(gt.image_ids),
        "gt_parts": len(gt.coco.anns),
        "predictions": len(preds),
        "matched": int(part.matched.sum()),
    }
    result["config"] = asdict(config)
    return result


class MotionEvaluator:
    """detectron2's evaluator protocol: `reset`, `process` (batches of predictions), `evaluate`."""

    def __init__(self, gt: GroundTruth, config: EvalConfig = EvalConfig()) -> None:
        self.gt = gt
        self.config = config
        self.reset()

    def reset(self) -> None:
        self._predictions: list[dict[str, Any]] = []

    def process(self, predictions: Iterable[dict[str, Any]]) -> None:
        self._predictions.extend(check_predictions(predictions, self.gt))

    def evaluate(self) -> dict[str, Any]:
        return evaluate_predictions(self.gt, self._predictions, self.config)
