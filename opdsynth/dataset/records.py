"""The records of one annotation, as the renderer hands them to the writer, and the format's vocabularies and
camera: the dataset format in code.

Frames in names: `_obj` object frame, `_cam` OpenGL camera frame, `_anocs` the object frame normalised by the
all-closed bounding box to [-0.5, 0.5] per axis. Angles in radians, lengths in metres, pixels as stated.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

CATEGORY_IDS = {"drawer": 1, "door": 2, "lid": 3}  # `category_id` of each part label
CATEGORY_NAMES = {v: k for k, v in CATEGORY_IDS.items()}
MOTION_TYPE_OF_JOINT = {"revolute": "rotation", "prismatic": "translation"}  # URDF joint type -> `motion.type`
MOTION_TYPE_IDS = {"rotation": 0, "translation": 1}  # `motion.type` -> the model's (OPD's) motion class
MOTION_TYPE_NAMES = {v: k for k, v in MOTION_TYPE_IDS.items()}
FLAVOURS = ("opd", "opdmulti")  # whose loader the files are written for: OPD's or OPDMulti's (scenes/flavours.py)


def intrinsic_K(height_px: int, width_px: int, fov_deg: float) -> np.ndarray:
    """K (3x3, OpenCV pixel convention) of the format's pinhole camera: square pixels, vertical field of view
    `fov_deg`, f = H / (2 tan(fov/2)), principal point at the image centre. Every K opdsynth writes is this."""
    f = height_px / (2.0 * math.tan(math.radians(fov_deg) / 2.0))
    return np.array([[f, 0.0, width_px / 2.0], [0.0, f, height_px / 2.0], [0.0, 0.0, 1.0]])


def col_major(matrix: np.ndarray) -> list[float]:
    """A matrix (4x4, 3x3) as the format stores every one: its numbers column by column."""
    return [float(v) for v in np.asarray(matrix, dtype=np.float64).T.reshape(-1)]


def matrix4_from_col_major(values, what: str = "matrix") -> np.ndarray:
    """The 4x4 of 16 column-major numbers (a camera extrinsic, an object pose); a ValueError names `what` and
    the shape it got."""
    m = np.asarray(values, dtype=np.float64)
    if m.shape != (16,):
        raise ValueError(f"{what} must be 16 column-major numbers, got shape {m.shape}")
    return m.reshape(4, 4).T


@dataclass(frozen=True)
class MotionRecord:
    part_id: int
    label: str
    type: str  # rotation | translation
    axis_cam: tuple[float, float, float]
    origin_cam: tuple[float, float, float]
    initial_axis_cam: tuple[float, float, float]
    initial_origin_cam: tuple[float, float, float]
    axis_obj: tuple[float, float, float]
    origin_obj: tuple[float, float, float]
    initial_axis_obj: tuple[float, float, float]
    initial_origin_obj: tuple[float, float, float]
    axis_anocs: tuple[float, float, float]
    origin_anocs: tuple[float, float, float]
    initial_axis_anocs: tuple[float, float, float]
    initial_origin_anocs: tuple[float, float, float]
    range_min: float
    range_max: float
    value: float
    closed_value: float
    open_value: float


@dataclass(frozen=True)
class PartAnnotation:
    category_id: int
    segmentation: list  # polygons [[x, y, ...], ...] or an RLE dict
    bbox: tuple[float, float, float, float]  # x, y, w, h pixels
    area: int
    pixel_count: int
    motion: MotionRecord
