"""Reading a rendered split for the inspection tools, and the colours they share.

The format is docs/dataset_format.md; this module only reads it (no SAPIEN, no torch).
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from pycocotools import mask as mask_utils

from opdsynth.assets.manifest import PART_LABELS, SPLITS

CATEGORY_LABELS = {1: "drawer", 2: "door", 3: "lid"}
MOTION_TYPES = ("translation", "rotation")
# Part colours everywhere in opdsynth's pictures. Kept apart from the green/orange/red of axis accuracy.
LABEL_COLOURS = {"drawer": (40, 110, 250), "door": (185, 60, 225), "lid": (0, 185, 185)}


@dataclass(frozen=True)
class SplitData:
    root: Path
    split: str
    images: tuple[dict, ...]  # COCO image records, in id order
    annotations_by_image: dict[int, tuple[dict, ...]]

    def image_path(self, image: dict) -> Path:
        return self.root / self.split / image["file_name"]

    def annotations(self, image_id: int) -> tuple[dict, ...]:
        return self.annotations_by_image.get(image_id, ())


def load_split(root: Path, split: str) -> SplitData:
    """One split's COCO file; a missing split or file names the path and the valid splits."""
    root = Path(root)
    if split not in SPLITS:
        raise ValueError(f"split {split!r}; valid: {SPLITS}")
    path = root / "annotations" / f"MotionNet_{split}.json"
    try:
        d = json.loads(path.read_text())
    except FileNotFoundError:
        have = sorted(p.name for p in (root / "annotations").glob("MotionNet_*.json"))
        raise ValueError(f"{path} does not exist; {root} has {have or 'no annotation files'}") from None
    except json.JSONDecodeError as e:
        raise ValueError(f"{path}: not JSON: {e}") from None
    by_image: dict[int, list[dict]] = {}
    for a in d["annotations"]:
        by_image.setdefault(int(a["image_id"]), []).append(a)
    images = tuple(sorted(d["images"], key=lambda im: im["id"]))
    return SplitData(root, split, images, {k: tuple(v) for k, v in by_image.items()})


def K_of(image: dict) -> np.ndarray:
    """The 3x3 intrinsic matrix (stored column-major; OPDMulti-flavoured scenes store it flat)."""
    intrinsic = image["camera"]["intrinsic"]
    return np.asarray(intrinsic if isinstance(intrinsic, list) else intrinsic["matrix"], float).reshape(3, 3).T


def R_gl_cam(image: dict) -> np.ndarray:
    """Camera-frame vectors of this image's motion (and predictions) to the OpenGL camera the drawing projects
    with: diag(1, -1, -1) for OPDMulti-flavoured scenes (OpenCV camera, a flat extrinsic), else the identity."""
    flat = isinstance(image.get("camera", {}).get("extrinsic"), list)
    return np.diag([1.0, -1.0, -1.0]) if flat else np.eye(3)


def model_id_of(image: dict) -> int:
    extra = image.get("opdsynth")
    if extra and "model_id" in extra:
        return int(extra["model_id"])
    return int(image["file_name"].split("-", 1)[0])  # OPD's naming: the model id comes first


def decode_mask(segmentation, height: int, width: int) -> np.ndarray:
    """H x W bool of COCO polygons, uncompressed RLE or compressed RLE (counts as str or bytes)."""
    if isinstance(segmentation, list):
        rle = mask_utils.merge(mask_utils.frPyObjects(segmentation, height, width))
    elif isinstance(segmentation, dict) and isinstance(segmentation.get("counts"), list):
        rle = mask_utils.frPyObjects(segmentation, height, width)
    elif isinstance(segmentation, dict):
        counts = segmentation["counts"]
        rle = {
            "size": segmentation.get("size", [height, width]),
            "counts": counts.encode("ascii") if isinstance(counts, str) else counts,
        }
    else:
        raise ValueError(f"segmentation of type {type(segmentation).__name__}: expected polygons or RLE")
    return mask_utils.decode(rle).astype(bool)


def label_of(annotation: dict) -> str:
    label = annotation.get("motion", {}).get("label") or CATEGORY_LABELS.get(annotation.get("category_id"))
    if label not in PART_LABELS:
        raise ValueError(f"annotation {annotation.get('id')}: label {label!r}; valid: {PART_LABELS}")
    return label
