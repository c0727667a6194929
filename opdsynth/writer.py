"""Every on-disk path and every JSON record of a rendered dataset (see docs/dataset_format.md).

Per object a shard (`shards/<model>.json`) holds its images and annotations with local ids; `merge_shards`
builds the split files from the shards, so a run can be resumed, sharded and merged.
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from .annotate import PartAnnotation
from .manifest import SPLITS

CATEGORIES = [
    {"id": 1, "name": "drawer", "supercategory": "Container_parts"},
    {"id": 2, "name": "door", "supercategory": "Container_parts"},
    {"id": 3, "name": "lid", "supercategory": "Container_parts"},
]
SHARD_VERSION = 1


@dataclass(frozen=True)
class DatasetPaths:
    root: Path

    def annotations(self, split: str) -> Path:
        return self.root / "annotations" / f"MotionNet_{split}.json"

    def image(self, split: str, stem: str) -> Path:
        return self.root / split / f"{stem}.png"

    def depth(self, stem: str) -> Path:
        return self.root / "depth" / f"{stem}_d.png"

    def shard(self, model_id: int) -> Path:
        return self.root / "shards" / f"{model_id}.json"

    @property
    def shards_dir(self) -> Path:
        return self.root / "shards"

    @property
    def tmp_dir(self) -> Path:
        return self.root / ".tmp"

    @property
    def urdf_attr(self) -> Path:
        return self.root / "urdf-attr.json"

    @property
    def report(self) -> Path:
        return self.root / "report.json"


def atomic_write_text(path: Path, text: str) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    with open(tmp, "w") as f:
        f.write(text)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)


def atomic_write_json(path: Path, obj) -> None:
    atomic_write_text(path, json.dumps(obj, separators=(",", ":")) + "\n")


def _png_params(compression: int) -> list[int]:
    # The 'up' row filter instead of libpng's adaptive choice: half the encode time, about the same size.
    return [cv2.IMWRITE_PNG_COMPRESSION, compression, cv2.IMWRITE_PNG_FILTER, cv2.IMWRITE_PNG_FILTER_UP]


def write_rgb_png(path: Path, rgb: np.ndarray, compression: int) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    if not cv2.imwrite(str(path), cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR), _png_params(compression)):
        raise OSError(f"could not write {path}")


def depth_to_mm(depth_m: np.ndarray) -> np.ndarray:
    return np.clip(np.round(depth_m * 1000.0), 0, 65535).astype(np.uint16)


def write_depth_png(path: Path, depth_m: np.ndarray, compression: int) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    if not cv2.imwrite(str(path), depth_to_mm(depth_m), _png_params(compression)):
        raise OSError(f"could not write {path}")


def _col_major(T: np.ndarray) -> list[float]:
    return [float(v) for v in np.asarray(T, float).T.reshape(-1)]


def image_record(
    local_id: int,
    stem: str,
    size: int,
    fov_deg: float,
    K: np.ndarray,
    T_world_cam: np.ndarray,
    category: str,
    diagonal: float,
    seed: int,
    view,
    extra: dict,
) -> dict:
    return {
        "id": local_id,
        "file_name": f"{stem}.png",
        "depth_file_name": f"{stem}_d.png",
        "width": size,
        "height": size,
        "label": category,
        "camera": {
            "intrinsic": {"fov": float(fov_deg), "aspect": 1.0, "matrix": _col_major(K)},
            "extrinsic": {"matrix": _col_major(T_world_cam), "position": [float(v) for v in T_world_cam[:3, 3]]},
            "viewpoint": {
                "azimuth_deg": view.azimuth_deg,
                "elevation_deg": view.elevation_deg,
                "distance_scale": view.distance_scale,
                "distance_m": view.distance_m,
                "mode": view.mode,
            },
        },
        "object_pose": _col_major(np.eye(4)),
        "diagonal": float(diagonal),
        "seed": int(seed),
        "opdsynth": extra,
        "license": 0,
        "coco_url": "",
        "flickr_url": "",
        "date_captured": "",
    }


def annotation_record(local_id: int, image_id: int, ann: PartAnnotation, size: int) -> dict:
    m = ann.motion
    return {
        "id": local_id,
        "image_id": image_id,
        "category_id": ann.category_id,
        "iscrowd": 0,
        "area": float(ann.area),
        "bbox": list(ann.bbox),
        "segmentation": ann.segmentation,
        "width": size,
        "height": size,
        "motion": {
            "partId": str(m.part_id),
            "label": m.label,
            "type": m.type,
            "current_axis": list(m.axis_cam),
            "current_origin": list(m.origin_cam),
            "initial_axis": list(m.initial_axis_cam),
            "initial_origin": list(m.initial_origin_cam),
            "axis_obj": list(m.axis_obj),
            "origin_obj": list(m.origin_obj),
            "initial_axis_obj": list(m.initial_axis_obj),
            "initial_origin_obj": list(m.initial_origin_obj),
            "axis_anocs": list(m.axis_anocs),
            "origin_anocs": list(m.origin_anocs),
            "initial_axis_anocs": list(m.initial_axis_anocs),
            "initial_origin_anocs": list(m.initial_origin_anocs),
            "rangeMin": m.range_min,
            "rangeMax": m.range_max,
            "value": m.value,
            "closedValue": m.closed_value,
            "isClosed": bool(abs(m.value - m.closed_value) < 1e-9),
            "openness": float((m.value - m.closed_value) / (m.open_value - m.closed_value)),
            "pixel_count": ann.pixel_count,
        },
    }


def read_shards(paths: DatasetPaths) -> list[dict]:
    if not paths.shards_dir.is_dir():
        return []
    shards = []
    for p in sorted(paths.shards_dir.glob("*.json"), key=lambda p: int(p.stem) if p.stem.isdigit() else -1):
        try:
            shards.append(json.loads(p.read_text()))
        except json.JSONDecodeError as e:
            raise ValueError(
                f"shard {p} is corrupt ({e}); delete it and rerun the render to redo that object"
            ) from None
    return shards


@dataclass(frozen=True)
class MergeCounts:
    images: dict[str, int]  # per split
    annotations: dict[str, int]


def merge_shards(root: Path) -> MergeCounts:
    """Build annotations/MotionNet_{split}.json and urdf-attr.json from the shards; returns the counts per split.

    Image ids are 1..N in sorted file-name order per split; annotation ids follow in the same order.
    """
    paths = DatasetPaths(Path(root))
    shards = read_shards(paths)
    counts = MergeCounts({}, {})
    for split in SPLITS:
        entries = []
        for shard in shards:
            if shard["split"] != split:
                continue
            anns_by_image: dict[int, list[dict]] = {}
            for a in shard["annotations"]:
                anns_by_image.setdefault(a["image_id"], []).append(a)
            entries.extend((img, anns_by_image.get(img["id"], [])) for img in shard["images"])
        entries.sort(key=lambda e: e[0]["file_name"])
        images, annotations = [], []
        for image_id, (img, anns) in enumerate(entries, start=1):
            images.append({**img, "id": image_id})
            for a in anns:
                annotations.append({**a, "id": len(annotations) + 1, "image_id": image_id})
        coco = {
            "info": {"description": "opdsynth", "version": "1", "format": "docs/dataset_format.md"},
            "licenses": [{"id": 0, "name": "see the asset licenses"}],
            "categories": CATEGORIES,
            "images": images,
            "annotations": annotations,
        }
        atomic_write_json(paths.annotations(split), coco)
        counts.images[split] = len(images)
        counts.annotations[split] = len(annotations)
    attrs = {str(s["model_id"]): s["urdf_attr"] for s in shards}
    atomic_write_json(paths.urdf_attr, dict(sorted(attrs.items(), key=lambda kv: int(kv[0]))))
    return counts
