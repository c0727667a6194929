"""How a scene image is written: for OPD's loader (`opd`, the default) or for OPDMulti's (`opdmulti`).

The pipeline makes one canonical set of records per image - the `opd` flavour's, with the motion in the OpenGL
camera frame - and a flavour (a small name-to-function table, FLAVOURS) turns them into what its loader reads.
`opdmulti` follows OPDMulti's loader, mapper and evaluator (3dlg-hcvc/OPDMulti, `motion_data.py`,
`motion_dataset_mapper.py`, `motion_coco_eval.py`): a flat camera, motion `origin`/`axis` in the OpenCV camera
frame, an integer `partId`, `part_label`, `state`, `pixel_num`, a row-first `bbox`, no image `label`.

Frames: `_gl` the OpenGL camera (x right, y up, looks down -z), `_cv` the OpenCV camera (x right, y down, looks
down +z): p_cv = D_CV_GL @ p_gl. `_room` the scene's world, `_obj` one object's (scaled) frame.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from opdsynth.dataset.records import col_major

D_CV_GL = np.diag([1.0, -1.0, -1.0])  # OpenGL camera frame -> OpenCV camera frame (its own inverse)
T_GL_CV = np.diag([1.0, -1.0, -1.0, 1.0])  # 4x4: T_x_cv = T_x_gl @ T_GL_CV
CAMERA_CONVENTION = {"opd": "opengl", "opdmulti": "opencv"}
# opdsynth's motion keys that do not depend on the camera: kept by every flavour
FRAME_FREE_MOTION_KEYS = (
    "label",
    "axis_obj",
    "origin_obj",
    "initial_axis_obj",
    "initial_origin_obj",
    "axis_anocs",
    "origin_anocs",
    "initial_axis_anocs",
    "initial_origin_anocs",
    "value",
    "closedValue",
    "openness",
    "pixel_count",
)


def frame_name(flavour: str, state: int, view: int, views: int) -> str:
    """The frame part of a stem and an object key: `<state>-<view>` (opd), or one integer (opdmulti, whose mapper
    reads `int(file_name.split('-')[0])` and whose stems are `<scan>-<frame>`)."""
    return f"{state}-{view}" if flavour == "opd" else str(state * views + view)


def object_key(scene_id: int, frame: str, instance: int) -> str:
    """OPDMulti's `{scan}_{frame}_{objectId}`: one key per object per image."""
    return f"{scene_id}_{frame}_{instance}"


def T_obj_cam(T_room_obj: np.ndarray, T_room_cam_gl: np.ndarray, flavour: str) -> np.ndarray:
    """Camera-to-object of one object in one image, for the flavour's camera frame (OpenGL for opd, OpenCV for
    opdmulti): what OPDMulti's BMOC_V1 takes as the part's extrinsic (`object_pose`)."""
    T = np.linalg.inv(np.asarray(T_room_obj, float)) @ np.asarray(T_room_cam_gl, float)
    return T if flavour == "opd" else T @ T_GL_CV


@dataclass(frozen=True)
class ObjectInfo:
    """One object as one image sees it (an `obj_info.json` entry)."""

    key: str
    T_obj_cam: np.ndarray  # 4x4, the flavour's camera frame to the object frame
    diagonal_m: float  # the scaled all-closed diagonal
    min_bound_obj: np.ndarray  # the scaled all-closed box, object frame
    max_bound_obj: np.ndarray
    scene_id: int
    instance_id: int
    model_id: int
    flavour: str

    def record(self) -> dict:
        return {
            "object_pose": col_major(self.T_obj_cam),
            "diagonal": float(self.diagonal_m),
            "min_bound": [float(v) for v in self.min_bound_obj],
            "max_bound": [float(v) for v in self.max_bound_obj],
            "camera_convention": CAMERA_CONVENTION[self.flavour],
            "scene_id": self.scene_id,
            "instance_id": self.instance_id,
            "model_id": self.model_id,
        }


# ---- opd: the canonical records as they are -------------------------------------------------------------------


def opd_image(image: dict, T_room_cam_gl: np.ndarray, K: np.ndarray) -> dict:
    return image


def opd_annotation(annotation: dict) -> dict:
    return annotation


# ---- opdmulti --------------------------------------------------------------------------------------------------


def opdmulti_image(image: dict, T_room_cam_gl: np.ndarray, K: np.ndarray) -> dict:
    """OPDMulti's image: `camera = {"intrinsic": K [9], "extrinsic": camera(OpenCV)-to-room [16]}`, both flat and
    column-major; no `label`; opdsynth's viewpoint and field of view move into the `opdsynth` block."""
    cam = image["camera"]
    extra = {**image["opdsynth"], "viewpoint": cam["viewpoint"], "fov_deg": cam["intrinsic"]["fov"]}
    keep = ("id", "file_name", "depth_file_name", "width", "height")
    return {
        **{k: image[k] for k in keep},
        "camera": {"intrinsic": col_major(K), "extrinsic": col_major(np.asarray(T_room_cam_gl) @ T_GL_CV)},
        "seed": image["seed"],
        "opdsynth": extra,
        **{k: image[k] for k in ("license", "coco_url", "flickr_url", "date_captured")},
    }


def opdmulti_annotation(annotation: dict) -> dict:
    """OPDMulti's annotation: motion `origin`/`axis` in the OpenCV camera frame (D_CV_GL @ OPD's `current_*`), an
    integer `partId`, `part_label`, `state` (the joint value), `pixel_num`, and `bbox` in OPDMulti's row-first
    order `[row_min, col_min, row_max - row_min, col_max - col_min]` (beside COCO's `[x, y, w, h]` at top level)."""
    m = annotation["motion"]
    x, y, w, h = annotation["bbox"]
    motion = {
        "partId": int(m["partId"]),
        "part_label": m["label"],
        "type": m["type"],
        "origin": [float(v) for v in D_CV_GL @ np.asarray(m["current_origin"], float)],
        "axis": [float(v) for v in D_CV_GL @ np.asarray(m["current_axis"], float)],
        "isClosed": m["isClosed"],
        "state": m["value"],
        "rangeMin": m["rangeMin"],
        "rangeMax": m["rangeMax"],
        "pixel_num": float(m["pixel_count"]),
        "bbox": [float(y), float(x), float(h - 1), float(w - 1)],
        "object_key": m["object_key"],
        **{k: m[k] for k in FRAME_FREE_MOTION_KEYS},
    }
    return {**annotation, "motion": motion}


@dataclass(frozen=True)
class Flavour:
    image: Callable[[dict, np.ndarray, np.ndarray], dict]
    annotation: Callable[[dict], dict]


FLAVOUR_WRITERS = {
    "opd": Flavour(opd_image, opd_annotation),
    "opdmulti": Flavour(opdmulti_image, opdmulti_annotation),
}


def flavour_writer(name: str) -> Flavour:
    if name not in FLAVOUR_WRITERS:
        raise ValueError(f"unknown flavour {name!r}; valid flavours: {', '.join(FLAVOUR_WRITERS)}")
    return FLAVOUR_WRITERS[name]
