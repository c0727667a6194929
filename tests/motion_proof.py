"""Reading a rendered dataset back and the motion proof shared by the render tests.

The proof: back-project a part's pixels in the all-closed view, move the points by the annotated motion to the
joint value of another state, and they must land on the part's pixels in that state (and not with the sign
flipped). A wrong axis, origin, sign, frame or mask fails it.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import cv2
import numpy as np
from pycocotools import mask as mask_utils

from opdsynth.assets.partnet import rotation_axis_angle


def load_all(out: Path) -> tuple[list[dict], list[dict]]:
    images, anns = [], []
    for split in ("train", "valid", "test"):
        d = json.loads((Path(out) / "annotations" / f"MotionNet_{split}.json").read_text())
        for img in d["images"]:
            img["_split"] = split
        by_id = {img["id"]: img for img in d["images"]}
        for a in d["annotations"]:
            a["_image"] = by_id[a["image_id"]]
        images += d["images"]
        anns += d["annotations"]
    return images, anns


def decode(ann: dict) -> np.ndarray:
    h, w = ann["height"], ann["width"]
    return mask_utils.decode(mask_utils.merge(mask_utils.frPyObjects(ann["segmentation"], h, w))).astype(bool)


def depth_m(out: Path, img: dict) -> np.ndarray:
    d = cv2.imread(str(Path(out) / "depth" / img["depth_file_name"]), cv2.IMREAD_UNCHANGED)
    assert d.dtype == np.uint16
    return d.astype(np.float64) / 1000.0


def backproject(mask: np.ndarray, depth: np.ndarray, K: np.ndarray) -> np.ndarray:
    """OpenGL camera-frame points of the masked pixels (pixel centres)."""
    rows, cols = np.nonzero(mask & (depth > 0))
    d = depth[rows, cols]
    x = (cols + 0.5 - K[0, 2]) * d / K[0, 0]
    y = -(rows + 0.5 - K[1, 2]) * d / K[1, 1]
    return np.stack([x, y, -d], axis=1)


def K_of(img: dict) -> np.ndarray:
    return np.array(img["camera"]["intrinsic"]["matrix"]).reshape(3, 3).T


def T_world_cam_of(img: dict) -> np.ndarray:
    return np.array(img["camera"]["extrinsic"]["matrix"]).reshape(4, 4).T


def move(points: np.ndarray, m: dict, delta: float) -> np.ndarray:
    axis, origin = np.array(m["initial_axis"]), np.array(m["initial_origin"])
    if m["type"] == "translation":
        return points + delta * axis
    R = rotation_axis_angle(axis, delta)
    return (points - origin) @ R.T + origin


def nn_median(moved_a: np.ndarray, b: np.ndarray) -> float:
    """Median nearest-neighbour distance between the moved state-A points and the state-B points.

    Taken in the direction that is not hurt by occlusion: the smaller of A->B and B->A (a part seen edge-on
    in B shows few of A's points; a part that turns shows in B a face that A did not see)."""
    from scipy.spatial import cKDTree

    return min(float(np.median(cKDTree(b).query(moved_a)[0])), float(np.median(cKDTree(moved_a).query(b)[0])))


def landing(moved_cam: np.ndarray, mask_b: np.ndarray, depth_b: np.ndarray, K: np.ndarray, tol_m: float):
    """Where moved points land in the other render of the same camera: (on the part, hidden, wrong) fractions.

    On the part: they project onto the part's mask at its depth. Hidden: behind what the camera sees there (cannot
    be checked). Wrong: on the background, or in front of or beside the visible surface. Off-image points are left out.
    """
    d = -moved_cam[:, 2]
    ok = d > 1e-6
    u = np.floor(K[0, 0] * moved_cam[ok, 0] / d[ok] + K[0, 2]).astype(int)
    v = np.floor(-K[1, 1] * moved_cam[ok, 1] / d[ok] + K[1, 2]).astype(int)
    d = d[ok]
    h, w = depth_b.shape
    inside = (u >= 0) & (u < w) & (v >= 0) & (v < h)
    u, v, d = u[inside], v[inside], d[inside]
    if len(d) == 0:
        return 0.0, 1.0, 0.0
    seen = depth_b[v, u]
    on_part = mask_b[v, u] & (np.abs(d - seen) < tol_m)
    hidden = ~on_part & (seen > 0) & (d > seen + tol_m)
    wrong = ~on_part & ~hidden
    return float(on_part.mean()), float(hidden.mean()), float(wrong.mean())


def check_motion_proofs(
    out: Path, max_per_part: int = 2, min_area: int = 300, undecided: list | None = None
) -> dict[tuple[int, str], int]:
    """Run the proof on up to `max_per_part` (open state, view) pairs of every annotated part.

    A pair passes when the moved points match the other state's points (nearest neighbours), or, where the two
    renders show different faces of the part (the outside of a lid closed, its inside open), when the moved points
    land on the part or behind what the camera sees and almost never elsewhere, and with the flipped sign they land
    elsewhere or out of sight.
    A pair where nearly every moved point is hidden cannot be checked: it goes to `undecided`.
    Returns how many pairs passed per (model, part id); a failing pair raises AssertionError."""
    _, anns = load_all(out)
    plain: dict[str, list[dict]] = {}
    for a in anns:
        if a["_image"]["opdsynth"]["background"] is None:
            plain.setdefault(a["_image"]["file_name"], []).append(a)
    checked: dict[tuple[int, str], int] = {}
    for name, state_anns in sorted(plain.items()):
        img = state_anns[0]["_image"]
        meta = img["opdsynth"]
        model, pid, view = meta["model_id"], meta["part_id"], meta["view_index"]
        if meta["state_index"] not in (1, 2) or checked.get((model, pid), 0) >= max_per_part:
            continue
        ann_b = next((a for a in state_anns if a["motion"]["partId"] == pid), None)
        ann_a = next((a for a in plain.get(f"{model}-0-{view}.png", []) if a["motion"]["partId"] == pid), None)
        if ann_a is None or ann_b is None or min(ann_a["area"], ann_b["area"]) < min_area:
            continue
        m = ann_a["motion"]
        delta = ann_b["motion"]["value"] - m["value"]
        if abs(delta) < 0.05:
            continue
        K = K_of(img)
        pts_a = backproject(decode(ann_a), depth_m(out, ann_a["_image"]), K)
        pts_b = backproject(decode(ann_b), depth_m(out, img), K)
        diag = img["diagonal"]
        right = nn_median(move(pts_a, m, delta), pts_b) / diag
        wrong_sign = nn_median(move(pts_a, m, -delta), pts_b) / diag
        if not (right < 0.02 and wrong_sign > 2 * right and wrong_sign > 0.02):
            args = (decode(ann_b), depth_m(out, img), K, 0.01 * diag)
            on, hidden, wrong = landing(move(pts_a, m, delta), *args)
            on_flip, _, wrong_flip = landing(move(pts_a, m, -delta), *args)
            if hidden > 0.8 and wrong < 0.1:
                if undecided is not None:
                    undecided.append((model, pid, name, hidden))
                continue
            assert wrong < 0.1 and on > 0.1, (name, right, wrong_sign, on, hidden, wrong)
            # the flipped sign lands elsewhere, or (a drawer pushed into the body) out of sight, not on the part;
            # a half turn cannot tell the signs apart (a lid opened by pi: +pi and -pi are the same rotation)
            half_turn = m["type"] == "rotation" and abs(abs(delta) - math.pi) < 0.2
            assert half_turn or wrong_flip > 2 * wrong + 0.1 or on_flip < 0.5 * on, (
                name,
                on,
                wrong,
                on_flip,
                wrong_flip,
            )
        checked[(model, pid)] = checked.get((model, pid), 0) + 1
    return checked
