"""Turn rendered part masks and joint poses into annotation records (no JSON here).

Frames in names: `_obj` object frame, `_cam` OpenGL camera frame, `_anocs` the object frame normalised by the
all-closed bounding box to [-0.5, 0.5] per axis.
"""

from __future__ import annotations

import cv2
import numpy as np
from pycocotools import mask as mask_utils

from opdsynth.dataset.records import CATEGORY_IDS, MOTION_TYPE_OF_JOINT, MotionRecord, PartAnnotation


def _t3(v) -> tuple[float, float, float]:
    return (float(v[0]), float(v[1]), float(v[2]))


def point_cam(T_world_cam: np.ndarray, p_obj) -> np.ndarray:
    T_cam_world = np.linalg.inv(T_world_cam)
    return T_cam_world[:3, :3] @ np.asarray(p_obj, float) + T_cam_world[:3, 3]


def direction_cam(T_world_cam: np.ndarray, a_obj) -> np.ndarray:
    a = T_world_cam[:3, :3].T @ np.asarray(a_obj, float)
    return a / np.linalg.norm(a)


def point_anocs(p_obj, bbox_min_obj, bbox_max_obj) -> np.ndarray:
    lo, hi = np.asarray(bbox_min_obj, float), np.asarray(bbox_max_obj, float)
    return (np.asarray(p_obj, float) - (lo + hi) / 2.0) / np.maximum(hi - lo, 1e-9)


def direction_anocs(a_obj, bbox_min_obj, bbox_max_obj) -> np.ndarray:
    extent = np.maximum(np.asarray(bbox_max_obj, float) - np.asarray(bbox_min_obj, float), 1e-9)
    a = np.asarray(a_obj, float) / extent
    return a / np.linalg.norm(a)


def _bridge_holes(outer: np.ndarray, holes: list[np.ndarray]) -> np.ndarray:
    """One 'keyhole' ring per outer boundary: each hole joined to it by a zero-width cut.

    COCO merges a part's polygons by union, so a hole cannot be a polygon of its own; traced into the outer
    ring, pycocotools' even-odd fill leaves it empty.
    """
    ring = outer
    for hole in holes:
        d = ((ring[:, None, :] - hole[None, :, :]) ** 2).sum(-1)
        i, j = np.unravel_index(int(np.argmin(d)), d.shape)
        ring = np.concatenate([ring[: i + 1], hole[j:], hole[: j + 1], ring[i:]])
    return ring


def mask_to_polygons(mask: np.ndarray, tolerance_px: float = 0.0) -> list[list[float]]:
    """COCO polygons (x, y), vertices on pixel corners; holes are kept by bridging them into the outer ring."""
    ys, xs = np.nonzero(mask)
    if len(ys) == 0:
        return []
    y0, x0 = int(ys.min()), int(xs.min())
    m = np.zeros((int(ys.max()) - y0 + 3, int(xs.max()) - x0 + 3), np.uint8)  # the bbox with a 1 px frame
    m[ys - y0 + 1, xs - x0 + 1] = 1
    # Upsample 2x with nearest so contour vertices can sit on pixel corners rather than centres.
    m2 = cv2.resize(m, (m.shape[1] * 2, m.shape[0] * 2), interpolation=cv2.INTER_NEAREST)
    offset = np.array([x0 - 1, y0 - 1], np.float64)
    contours, hierarchy = cv2.findContours(m2, cv2.RETR_CCOMP, cv2.CHAIN_APPROX_SIMPLE)
    if hierarchy is None:
        return []
    hierarchy = hierarchy[0]

    def points(c) -> np.ndarray:
        if tolerance_px > 0:
            c = cv2.approxPolyDP(c, tolerance_px * 2, True)
        return (c.reshape(-1, 2).astype(np.float64) + 0.5) / 2.0 + offset  # 2x-grid centres -> pixel corners

    polys = []
    for k, c in enumerate(contours):
        if hierarchy[k][3] != -1:
            continue  # a hole: handled with its outer boundary
        holes = []
        child = hierarchy[k][2]
        while child != -1:
            h = points(contours[child])
            if len(h) >= 3:
                holes.append(h)
            child = hierarchy[child][0]
        ring = points(c)
        if len(ring) < 3:
            continue
        ring = _bridge_holes(ring, holes)
        polys.append(np.round(ring.reshape(-1), 2).tolist())
    return polys


def mask_to_rle(mask: np.ndarray) -> dict:
    rle = mask_utils.encode(np.asfortranarray(mask.astype(np.uint8)))
    rle["counts"] = rle["counts"].decode("ascii")
    return rle


def mask_bbox(mask: np.ndarray) -> tuple[float, float, float, float]:
    ys, xs = np.nonzero(mask)
    x0, y0 = int(xs.min()), int(ys.min())
    return (float(x0), float(y0), float(xs.max() - x0 + 1), float(ys.max() - y0 + 1))


def build_motion(
    part,
    label: str,
    axis_obj,
    origin_obj,
    initial_axis_obj,
    initial_origin_obj,
    value: float,
    T_world_cam: np.ndarray,
    bbox_min_obj,
    bbox_max_obj,
) -> MotionRecord:
    """Motion of one part at one state, in the camera, object and ANOCS frames."""
    lo, hi = bbox_min_obj, bbox_max_obj
    return MotionRecord(
        part_id=part.part_id,
        label=label,
        type=MOTION_TYPE_OF_JOINT[part.joint_type],
        axis_cam=_t3(direction_cam(T_world_cam, axis_obj)),
        origin_cam=_t3(point_cam(T_world_cam, origin_obj)),
        initial_axis_cam=_t3(direction_cam(T_world_cam, initial_axis_obj)),
        initial_origin_cam=_t3(point_cam(T_world_cam, initial_origin_obj)),
        axis_obj=_t3(axis_obj),
        origin_obj=_t3(origin_obj),
        initial_axis_obj=_t3(initial_axis_obj),
        initial_origin_obj=_t3(initial_origin_obj),
        axis_anocs=_t3(direction_anocs(axis_obj, lo, hi)),
        origin_anocs=_t3(point_anocs(origin_obj, lo, hi)),
        initial_axis_anocs=_t3(direction_anocs(initial_axis_obj, lo, hi)),
        initial_origin_anocs=_t3(point_anocs(initial_origin_obj, lo, hi)),
        range_min=float(part.lower),
        range_max=float(part.upper),
        value=float(value),
        closed_value=float(part.closed_value),
        open_value=float(part.open_value),
    )


def annotate_part(mask: np.ndarray, motion: MotionRecord, rle: bool, tolerance_px: float) -> PartAnnotation | None:
    n = int(mask.sum())
    if n == 0:
        return None
    seg = mask_to_rle(mask) if rle else mask_to_polygons(mask, tolerance_px)
    if not rle and not seg:
        return None
    return PartAnnotation(CATEGORY_IDS[motion.label], seg, mask_bbox(mask), n, n, motion)
