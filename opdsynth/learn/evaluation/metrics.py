"""Small pure numpy metrics of OPD's evaluator (`motion_coco_eval.py::MotionCocoEval`).

Matching and AP follow pycocotools (greedy by score, 101-point interpolated precision); the motion
errors follow OPD: a sign-agnostic axis angle in degrees and the distance from the predicted origin to
the ground-truth axis line, over the object diagonal.
"""

from __future__ import annotations

import numpy as np

RECALL_POINTS = np.linspace(0.0, 1.0, 101)


def _as_vectors(name: str, x: np.ndarray) -> np.ndarray:
    a = np.asarray(x, dtype=np.float64)
    if a.ndim == 1:
        a = a[None]
    if a.ndim != 2 or a.shape[1] != 3:
        raise ValueError(f"{name} must have shape (N, 3), got {np.shape(x)}")
    return a


def axis_error_deg(axis_pred: np.ndarray, axis_gt: np.ndarray) -> np.ndarray:
    """Angle (N,) in [0, 90] degrees between axis lines: arccos(min(|a·b| / (|a||b|), 1))."""
    a, b = _as_vectors("axis_pred", axis_pred), _as_vectors("axis_gt", axis_gt)
    if a.shape != b.shape:
        raise ValueError(f"axis_pred {a.shape} and axis_gt {b.shape} differ in shape")
    norms = np.linalg.norm(a, axis=1) * np.linalg.norm(b, axis=1)
    cos = np.abs(np.sum(a * b, axis=1)) / np.maximum(norms, 1e-12)
    return np.degrees(np.arccos(np.clip(cos, 0.0, 1.0)))


def origin_error(
    origin_pred: np.ndarray, origin_gt: np.ndarray, axis_gt: np.ndarray, diagonal: np.ndarray | float
) -> np.ndarray:
    """Distance (N,) from the predicted origin to the GT axis line, over the object diagonal:
    |(o_pred − o_gt) × a_gt| / |a_gt| / diagonal."""
    p, o, a = (
        _as_vectors(n, v)
        for n, v in (("origin_pred", origin_pred), ("origin_gt", origin_gt), ("axis_gt", axis_gt))
    )
    if not (p.shape == o.shape == a.shape):
        raise ValueError(f"origin_pred {p.shape}, origin_gt {o.shape} and axis_gt {a.shape} differ in shape")
    diag = np.broadcast_to(np.asarray(diagonal, dtype=np.float64), (len(p),))
    if np.any(diag <= 0):
        raise ValueError(f"diagonals must be positive, got {diag[diag <= 0][:3]}")
    dist = np.linalg.norm(np.cross(p - o, a), axis=1) / np.maximum(np.linalg.norm(a, axis=1), 1e-12)
    return dist / diag


def nearest_rotation(block: np.ndarray) -> np.ndarray:
    """The rotation (det +1) nearest to a 3x3 block in the Frobenius norm: U·diag(1, 1, det(U·Vᵀ))·Vᵀ of its SVD
    (a predicted pose's block need not be one; without the sign a block of det < 0 would give a reflection)."""
    a = np.asarray(block, dtype=np.float64)
    if a.shape != (3, 3):
        raise ValueError(f"a rotation block must have shape (3, 3), got {a.shape}")
    u, _, vt = np.linalg.svd(a)
    return u @ np.diag([1.0, 1.0, np.sign(np.linalg.det(u @ vt))]) @ vt


def rotation_error_deg(block_pred: np.ndarray, rotation_gt: np.ndarray) -> float:
    """Angle in degrees of the rotation between a predicted block's nearest rotation and a GT rotation."""
    r = nearest_rotation(block_pred)
    cos = (np.trace(r.T @ np.asarray(rotation_gt, dtype=np.float64)) - 1.0) / 2.0
    return float(np.degrees(np.arccos(np.clip(cos, -1.0, 1.0))))


def greedy_match(ious: np.ndarray, iou_threshold: float = 0.5) -> np.ndarray:
    """pycocotools' matching in one (image, category): detections (rows, sorted by descending score) take,
    in turn, the unmatched GT (column) of highest IoU >= threshold. Returns the GT index per detection,
    -1 when unmatched."""
    ious = np.asarray(ious, dtype=np.float64)
    if ious.ndim != 2:
        raise ValueError(f"ious must be a (D, G) matrix, got shape {ious.shape}")
    num_det, num_gt = ious.shape
    matched = np.full(num_det, -1, dtype=np.int64)
    taken = np.zeros(num_gt, dtype=bool)
    threshold = min(iou_threshold, 1 - 1e-10)
    for d in range(num_det):
        best, best_iou = -1, threshold
        for g in range(num_gt):
            if taken[g] or ious[d, g] < best_iou:
                continue
            best, best_iou = g, ious[d, g]
        if best >= 0:
            taken[best] = True
            matched[d] = best
    return matched


def average_precision(scores: np.ndarray, true_positive: np.ndarray, num_gt: int) -> float:
    """pycocotools' 101-point interpolated AP of one category. `scores` and `true_positive` list every
    detection (in image order; ties keep that order); a detection that is not a TP is a FP.
    Returns NaN when the category has no GT."""
    scores = np.asarray(scores, dtype=np.float64).reshape(-1)
    tp = np.asarray(true_positive, dtype=bool).reshape(-1)
    if scores.shape != tp.shape:
        raise ValueError(f"scores {scores.shape} and true_positive {tp.shape} differ in shape")
    if num_gt <= 0:
        return float("nan")
    if len(scores) == 0:
        return 0.0
    order = np.argsort(-scores, kind="mergesort")
    tp_sum = np.cumsum(tp[order]).astype(np.float64)
    fp_sum = np.cumsum(~tp[order]).astype(np.float64)
    recall = tp_sum / num_gt
    precision = tp_sum / (tp_sum + fp_sum + np.spacing(1))
    precision = np.maximum.accumulate(precision[::-1])[::-1]  # monotone envelope from the right
    inds = np.searchsorted(recall, RECALL_POINTS, side="left")
    q = np.where(inds < len(precision), precision[np.minimum(inds, len(precision) - 1)], 0.0)
    return float(np.mean(q))


def mean_over_categories(aps: dict) -> float:
    """Mean AP over the categories that have GT (NaN entries are skipped); NaN when none has."""
    values = np.array([v for v in aps.values() if not np.isnan(v)], dtype=np.float64)
    return float(values.mean()) if len(values) else float("nan")
