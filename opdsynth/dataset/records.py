"""The records of one annotation, as the renderer hands them to the writer: the dataset format in code.

Frames in names: `_obj` object frame, `_cam` OpenGL camera frame, `_anocs` the object frame normalised by the
all-closed bounding box to [-0.5, 0.5] per axis. Angles in radians, lengths in metres, pixels as stated.
"""

from __future__ import annotations

from dataclasses import dataclass

CATEGORY_IDS = {"drawer": 1, "door": 2, "lid": 3}
MOTION_TYPES = {"revolute": "rotation", "prismatic": "translation"}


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
