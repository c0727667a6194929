"""`opdsynth validate DIR`: check a rendered dataset; returns (ok, problems) for the whole dataset."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
from PIL import Image

from opdsynth.assets.manifest import SPLITS
from opdsynth.dataset.writer import DatasetPaths

MOTION_TYPES = ("rotation", "translation")
CATEGORY_IDS = (1, 2, 3)


def _finite3(v) -> bool:
    return isinstance(v, list) and len(v) == 3 and all(isinstance(x, (int, float)) and math.isfinite(x) for x in v)


def _check_image_file(path: Path, w: int, h: int, kind: str, problems: list[str]) -> None:
    if not path.is_file():
        problems.append(f"{path}: missing")
        return
    try:
        with Image.open(path) as im:
            size, mode = im.size, im.mode
    except OSError as e:
        problems.append(f"{path}: unreadable ({e})")
        return
    if size != (w, h):
        problems.append(f"{path}: size {size}, the JSON says {(w, h)}")
    want = ("RGB",) if kind == "rgb" else ("I;16", "I;16B", "I")
    if mode not in want:
        problems.append(f"{path}: mode {mode}, expected {'8-bit RGB' if kind == 'rgb' else 'uint16 depth'}")


def validate_dataset(root: Path, check_files: bool = True) -> tuple[bool, list[str]]:
    from pycocotools import mask as mask_utils

    paths = DatasetPaths(Path(root))
    problems: list[str] = []
    models_by_split: dict[str, set[int]] = {}
    total_images = total_anns = 0
    attrs = {}
    if paths.urdf_attr.is_file():
        attrs = json.loads(paths.urdf_attr.read_text())
    else:
        problems.append(f"{paths.urdf_attr}: missing")
    for split in SPLITS:
        ann_path = paths.annotations(split)
        if not ann_path.is_file():
            problems.append(f"{ann_path}: missing")
            continue
        try:
            coco = json.loads(ann_path.read_text())
        except json.JSONDecodeError as e:
            problems.append(f"{ann_path}: corrupt JSON ({e})")
            continue
        images = coco.get("images", [])
        ids = [img.get("id") for img in images]
        if ids != list(range(1, len(ids) + 1)):
            problems.append(f"{ann_path}: image ids are not 1..{len(ids)} in order")
        by_id = {img["id"]: img for img in images}
        models = set()
        for img in images:
            name = img.get("file_name", "")
            try:
                model = int(name.split("-")[0])
            except ValueError:
                problems.append(
                    f"{ann_path}: image {img.get('id')}: file name {name!r} does not start with a model id"
                )
                continue
            models.add(model)
            if str(model) not in attrs:
                problems.append(f"{ann_path}: model {model} has no entry in urdf-attr.json")
            for key in ("depth_file_name", "width", "height", "label", "camera"):
                if key not in img:
                    problems.append(f"{ann_path}: image {img['id']}: no {key!r}")
            ext = img.get("camera", {}).get("extrinsic", {}).get("matrix")
            if not (isinstance(ext, list) and len(ext) == 16 and all(math.isfinite(x) for x in ext)):
                problems.append(f"{ann_path}: image {img['id']}: camera.extrinsic.matrix is not 16 finite numbers")
            if check_files:
                _check_image_file(paths.image(split, name[:-4]), img["width"], img["height"], "rgb", problems)
                _check_image_file(
                    paths.root / "depth" / img.get("depth_file_name", "?"),
                    img["width"],
                    img["height"],
                    "depth",
                    problems,
                )
        ann_ids = set()
        for a in coco.get("annotations", []):
            where = f"{ann_path}: annotation {a.get('id')}"
            if not isinstance(a.get("id"), int) or a["id"] < 1 or a["id"] in ann_ids:
                problems.append(f"{where}: id must be a unique integer >= 1")
            ann_ids.add(a.get("id"))
            img = by_id.get(a.get("image_id"))
            if img is None:
                problems.append(f"{where}: image_id {a.get('image_id')} does not exist")
                continue
            if a.get("category_id") not in CATEGORY_IDS:
                problems.append(f"{where}: category_id {a.get('category_id')} not in {CATEGORY_IDS}")
            seg = a.get("segmentation")
            try:
                if isinstance(seg, list):
                    if not seg or any(len(p) < 6 or len(p) % 2 for p in seg):
                        raise ValueError("polygons need >= 6 numbers, an even count")
                    rle = mask_utils.merge(mask_utils.frPyObjects(seg, img["height"], img["width"]))
                else:
                    rle = dict(seg)
                if int(mask_utils.area(rle)) == 0:
                    raise ValueError("decodes to an empty mask")
            except (ValueError, TypeError, KeyError) as e:
                problems.append(f"{where}: segmentation does not decode ({e})")
            m = a.get("motion", {})
            if m.get("type") not in MOTION_TYPES:
                problems.append(f"{where}: motion.type {m.get('type')!r} not in {MOTION_TYPES}")
            for key in (
                "current_axis",
                "current_origin",
                "axis_obj",
                "origin_obj",
                "initial_axis",
                "initial_origin",
            ):
                if not _finite3(m.get(key)):
                    problems.append(f"{where}: motion.{key} is not 3 finite numbers")
                elif "axis" in key and abs(float(np.linalg.norm(m[key])) - 1.0) > 1e-4:
                    problems.append(f"{where}: motion.{key} is not a unit vector")
        models_by_split[split] = models
        total_images += len(images)
        total_anns += len(coco.get("annotations", []))
    for i, a in enumerate(SPLITS):
        for b in SPLITS[i + 1 :]:
            shared = models_by_split.get(a, set()) & models_by_split.get(b, set())
            if shared:
                problems.append(f"splits {a} and {b} share objects {sorted(shared)}")
    if paths.report.is_file():
        report = json.loads(paths.report.read_text())
        if report.get("images") != total_images:
            problems.append(
                f"report.json counts {report.get('images')} images, the annotation files {total_images}"
            )
        if report.get("annotations") not in (None, total_anns):
            problems.append(f"report.json counts {report.get('annotations')} annotations, the files {total_anns}")
    return not problems, problems
