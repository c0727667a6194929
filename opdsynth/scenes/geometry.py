"""What scene planning knows of an object's shape: boxes measured once from its meshes, and size priors.

Frames: `_obj` is the object frame of `mobility.urdf` at scale 1 (z up, front towards -x, metres); `_room` is the
room (world) frame of a scene. Boxes are axis-aligned (lo, hi) pairs of 3-vectors.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from opdsynth.assets.manifest import ObjectRecord
from opdsynth.assets.partnet import URDF_NAME, load_object

# Plausible all-closed heights per category, metres, (low, high): a scene draws the height uniformly and scales
# the object uniformly to it. Sources: common furniture and appliance sizes (a counter is 0.85-0.9 m, a
# built-in dishwasher 0.82-0.87 m, a fridge 1.5-1.9 m, a countertop microwave 0.26-0.33 m tall).
SIZE_PRIORS_M: dict[str, tuple[float, float]] = {
    "StorageFurniture": (0.5, 1.8),
    "Refrigerator": (1.5, 1.9),
    "Dishwasher": (0.80, 0.90),
    "WashingMachine": (0.80, 0.95),
    "Oven": (0.85, 0.95),
    "Safe": (0.35, 1.0),
    "TrashCan": (0.4, 0.8),
    "Table": (0.65, 0.80),
    "Microwave": (0.25, 0.35),
    "Box": (0.12, 0.35),
    "Suitcase": (0.45, 0.75),
    "KitchenPot": (0.12, 0.25),
}
DEFAULT_SIZE_PRIOR_M = (0.5, 1.2)  # any other category: a floor-standing object of this height
MAX_FOOTPRINT_M = {"floor": 2.0, "support": 0.6}  # the larger horizontal side is scaled down to at most this
ON_SUPPORT = ("Microwave", "Box", "Suitcase", "KitchenPot")  # stand on a supporting top, not on the floor
OPENING_SAMPLES = 16  # a part's box is measured at openness k / OPENING_SAMPLES, k = 0..OPENING_SAMPLES


def size_prior_m(category: str) -> tuple[float, float]:
    return SIZE_PRIORS_M.get(category, DEFAULT_SIZE_PRIOR_M)


def on_support(category: str) -> bool:
    return category in ON_SUPPORT


@dataclass(frozen=True)
class PartBoxes:
    """The box of one part's links (all other parts closed) at openness k / (len(boxes) - 1), object frame."""

    part_id: int
    boxes_obj: tuple[tuple[tuple[float, float, float], tuple[float, float, float]], ...]

    def swept_obj(self, openness: float) -> tuple[np.ndarray, np.ndarray]:
        """A box around the part over openness [0, `openness`]: the union of the sampled boxes up to the first
        sample at or past `openness` (so it also covers the motion between the last two samples)."""
        k = len(self.boxes_obj) - 1
        last = min(k, int(np.ceil(openness * k - 1e-9)))
        chosen = np.array(self.boxes_obj[: last + 1])
        return chosen[:, 0].min(0), chosen[:, 1].max(0)


@dataclass(frozen=True)
class ObjectGeometry:
    model_id: int
    closed_min_obj: tuple[float, float, float]  # all parts closed, held joints at rest
    closed_max_obj: tuple[float, float, float]
    parts: tuple[PartBoxes, ...]

    def part(self, part_id: int) -> PartBoxes:
        for p in self.parts:
            if p.part_id == part_id:
                return p
        raise KeyError(f"object {self.model_id}: no part {part_id}; parts: {[p.part_id for p in self.parts]}")

    @property
    def extent_obj(self) -> np.ndarray:
        return np.subtract(self.closed_max_obj, self.closed_min_obj)


_CACHE: dict[tuple[str, float, int], ObjectGeometry] = {}


def _t3(v) -> tuple[float, float, float]:
    return (float(v[0]), float(v[1]), float(v[2]))


def object_geometry(record: ObjectRecord, data_root: Path | str, samples: int = OPENING_SAMPLES) -> ObjectGeometry:
    """Measure one object from its meshes (the asset reader's kinematics, no SAPIEN); cached per object folder."""
    folder = Path(data_root) / record.path
    key = (str(folder.resolve()), (folder / URDF_NAME).stat().st_mtime, samples)
    if key in _CACHE:
        return _CACHE[key]
    asset = load_object(folder)
    rest = {**record.rest_qpos(), **record.closed_qpos()}
    pts = asset.points_obj(rest)
    parts = []
    for p in record.parts:
        boxes = []
        for k in range(samples + 1):
            q = {**rest, p.joint: p.closed_value + p.range * k / samples}
            part_pts = asset.points_obj(q, links=p.links)
            if len(part_pts) == 0:  # a part without geometry cannot collide: a box of zero size
                part_pts = pts.mean(0, keepdims=True)
            boxes.append((_t3(part_pts.min(0)), _t3(part_pts.max(0))))
        parts.append(PartBoxes(p.part_id, tuple(boxes)))
    geo = ObjectGeometry(record.model_id, _t3(pts.min(0)), _t3(pts.max(0)), tuple(parts))
    if len(_CACHE) > 256:
        _CACHE.clear()
    _CACHE[key] = geo
    return geo


def measure_objects(
    records, data_root: Path | str, samples: int = OPENING_SAMPLES
) -> tuple[dict[int, ObjectGeometry], dict[int, str]]:
    """(geometry, errors) by model id: every record measured (object_geometry), or the reason it cannot be (a
    missing mesh, a malformed URDF: `AssetError: <object>/<file>: <problem>`), so that scenes are drawn without it."""
    geometry, errors = {}, {}
    for r in records:
        try:
            geometry[r.model_id] = object_geometry(r, data_root, samples)
        except (ValueError, KeyError, OSError) as e:  # AssetError is a ValueError
            errors[r.model_id] = f"{type(e).__name__}: {e}"
    return geometry, errors


# ---- boxes in the room ------------------------------------------------------------------------------------


def rotation_z(yaw_rad: float) -> np.ndarray:
    c, s = np.cos(yaw_rad), np.sin(yaw_rad)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def box_room(lo_obj, hi_obj, scale: float, T_room_obj: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The room-frame axis-aligned box around an object-frame box after `scale` and the pose `T_room_obj`."""
    lo, hi = np.asarray(lo_obj, float) * scale, np.asarray(hi_obj, float) * scale
    corners = np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])])
    c = corners @ T_room_obj[:3, :3].T + T_room_obj[:3, 3]
    return c.min(0), c.max(0)


def boxes_overlap(a, b, tol_m: float = 1e-3) -> bool:
    """True when boxes a and b overlap by more than `tol_m` along every axis (touching is not overlapping)."""
    (alo, ahi), (blo, bhi) = a, b
    depth = np.minimum(np.asarray(ahi), np.asarray(bhi)) - np.maximum(np.asarray(alo), np.asarray(blo))
    return bool(np.all(depth > tol_m))


def inflate(box, margin_m: float):
    lo, hi = box
    m = np.array([margin_m, margin_m, 0.0])
    return np.asarray(lo) - m, np.asarray(hi) + m
