"""`opdsynth validate DIR`: check a rendered dataset; returns (ok, problems) for the whole dataset.

Scene data (images with `opdsynth.scene`, either flavour) gets more checks: masks pairwise disjoint, area = mask
pixels = `pixel_count`, the camera-frame motion equal to the object-frame motion mapped by the image's camera and
the object's pose, each `object_key` in obj_info.json with an `object_pose` that maps the camera-frame motion back
onto the object frame and the object's diagonal, and no PartNet-Mobility model in two splits.
"""

from __future__ import annotations

import contextlib
import math
from pathlib import Path

import numpy as np
from PIL import Image
from pycocotools import mask as mask_utils

from opdsynth.assets.manifest import SPLITS
from opdsynth.dataset.reader import (
    decode_mask,
    depth_path,
    extrinsic16,
    extrinsic_matrix,
    flavour_of,
    image_files,
    instance_of,
    load_model_attributes,
    load_obj_info,
    load_report,
    model_id_of,
    object_key_of,
    read_annotations,
    scene_of,
    segmentation_rle,
)
from opdsynth.dataset.records import CATEGORY_NAMES, MOTION_TYPE_IDS, matrix4_from_col_major
from opdsynth.dataset.scene_block import SceneBlock
from opdsynth.dataset.writer import DatasetPaths

MOTION_TOL = 1e-5  # metres / unit-vector components: camera-frame motion against the object frame's, mapped
# the camera-frame motion keys of each flavour (opd: OpenGL camera, OPD's names; opdmulti: OpenCV, OPDMulti's)
CAMERA_MOTION_KEYS = {
    "opd": ("current_axis", "current_origin", "initial_axis", "initial_origin"),
    "opdmulti": ("axis", "origin"),
}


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
    paths = DatasetPaths(Path(root))
    problems: list[str] = []
    models_by_split: dict[str, set[int]] = {}
    total_images = total_anns = 0
    listed: set[Path] = set()  # every image and depth file an annotation file lists
    obj_info: dict | None = None  # read at the first split with scene images
    attrs = {}
    try:
        attrs = load_model_attributes(paths.root)
    except FileNotFoundError:
        problems.append(f"{paths.urdf_attr}: missing")
    for split in SPLITS:
        ann_path = paths.annotations(split)
        if not ann_path.is_file():
            problems.append(f"{ann_path}: missing")
            continue
        try:
            coco = read_annotations(ann_path)
        except ValueError as e:
            problems.append(str(e))
            continue
        images = coco.get("images", [])
        ids = [img.get("id") for img in images]
        if ids != list(range(1, len(ids) + 1)):
            problems.append(f"{ann_path}: image ids are not 1..{len(ids)} in order")
        by_id = {img["id"]: img for img in images}
        models = set()
        for img in images:
            name = img.get("file_name", "")
            with contextlib.suppress(KeyError, TypeError):
                listed.update(image_files(paths.root, split, img))
            try:
                model = model_id_of(img)
            except (ValueError, KeyError):
                problems.append(
                    f"{ann_path}: image {img.get('id')}: file name {name!r} does not start with a model id"
                )
                continue
            recorded = (img.get("opdsynth") or {}).get("model_id")
            if recorded is not None and recorded != model:
                problems.append(
                    f"{ann_path}: image {img.get('id')}: opdsynth.model_id {recorded!r} is not the model id "
                    f"{model} of its file name {name!r}"
                )
            models.add(model)
            if str(model) not in attrs:
                problems.append(f"{ann_path}: model {model} has no entry in urdf-attr.json")
            flavour = flavour_of(img)
            for key in ("depth_file_name", "width", "height", "camera") + (("label",) if flavour == "opd" else ()):
                if key not in img:
                    problems.append(f"{ann_path}: image {img['id']}: no {key!r}")
            ext = extrinsic16(img.get("camera", {}))
            if not (isinstance(ext, list) and len(ext) == 16 and all(math.isfinite(x) for x in ext)):
                where = "camera.extrinsic.matrix" if flavour == "opd" else "camera.extrinsic"
                problems.append(f"{ann_path}: image {img['id']}: {where} is not 16 finite numbers")
            if check_files:
                _check_image_file(paths.image(split, name[:-4]), img["width"], img["height"], "rgb", problems)
                _check_image_file(
                    depth_path(paths.root, img.get("depth_file_name", "?")),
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
            if a.get("category_id") not in CATEGORY_NAMES:
                problems.append(f"{where}: category_id {a.get('category_id')} not in {tuple(CATEGORY_NAMES)}")
            seg = a.get("segmentation")
            try:
                if isinstance(seg, list):
                    if not seg or any(len(p) < 6 or len(p) % 2 for p in seg):
                        raise ValueError("polygons need >= 6 numbers, an even count")
                rle = segmentation_rle(seg, img["height"], img["width"])
                if int(mask_utils.area(rle)) == 0:
                    raise ValueError("decodes to an empty mask")
            except (ValueError, TypeError, KeyError) as e:
                problems.append(f"{where}: segmentation does not decode ({e})")
            m = a.get("motion", {})
            if m.get("type") not in MOTION_TYPE_IDS:
                problems.append(f"{where}: motion.type {m.get('type')!r} not in {tuple(MOTION_TYPE_IDS)}")
            for key in (*CAMERA_MOTION_KEYS[flavour_of(img)], "axis_obj", "origin_obj"):
                if not _finite3(m.get(key)):
                    problems.append(f"{where}: motion.{key} is not 3 finite numbers")
                elif "axis" in key and abs(float(np.linalg.norm(m[key])) - 1.0) > 1e-4:
                    problems.append(f"{where}: motion.{key} is not a unit vector")
        scene_images = _scene_images(ann_path, images, problems)
        if scene_images:
            if obj_info is None:
                obj_info = load_obj_info(paths.root) or {}
                if not obj_info:
                    problems.append(f"{paths.root / 'obj_info.json'}: missing (scene data)")
            models = {o.model_id for _, scene in scene_images for o in scene.objects}
            check_scenes(ann_path, scene_images, coco.get("annotations", []), obj_info, problems)
        models_by_split[split] = models
        total_images += len(images)
        total_anns += len(coco.get("annotations", []))
    for i, a in enumerate(SPLITS):
        for b in SPLITS[i + 1 :]:
            shared = models_by_split.get(a, set()) & models_by_split.get(b, set())
            if shared:
                problems.append(f"splits {a} and {b} share objects {sorted(shared)}")
    if check_files and all(paths.annotations(split).is_file() for split in SPLITS):  # else: not merged yet
        problems += unlisted_files(paths.root, listed)
    if paths.report.is_file():
        report = load_report(paths.root)
        if report.get("images") != total_images:
            problems.append(
                f"report.json counts {report.get('images')} images, the annotation files {total_images}"
            )
        if report.get("annotations") not in (None, total_anns):
            problems.append(f"report.json counts {report.get('annotations')} annotations, the files {total_anns}")
    return not problems, problems


IMAGE_FOLDERS = (*SPLITS, "depth", "depth_exact")  # where a dataset's image and depth files live


def unlisted_files(root: Path, listed: set[Path]) -> list[str]:
    """A problem for each file in the image and depth folders that no annotation file lists (what a run killed
    mid-task used to leave; a commit (batch/staging.py) never does)."""
    problems = []
    for folder in IMAGE_FOLDERS:
        if not (root / folder).is_dir():
            continue
        for p in sorted((root / folder).iterdir()):
            if p not in listed:
                problems.append(f"{p}: no annotation file lists it (a stray file: delete it)")
    return problems


# ---- scenes ------------------------------------------------------------------------------------------------------


def _close(a, b) -> bool:
    return bool(np.max(np.abs(np.asarray(a, float) - np.asarray(b, float))) <= MOTION_TOL)


def _scene_images(ann_path: Path, images: list[dict], problems: list[str]) -> list[tuple[dict, SceneBlock]]:
    """The scene images of a split with their scene blocks; a block that does not read is a problem."""
    out = []
    for img in images:
        try:
            scene = scene_of(img)
        except ValueError as e:
            problems.append(f"{ann_path}: {e}")
            continue
        if scene is not None:
            out.append((img, scene))
    return out


def check_scenes(
    ann_path: Path,
    images: list[tuple[dict, SceneBlock]],
    annotations: list[dict],
    obj_info: dict,
    problems: list,
) -> None:
    """The checks of scene images, each with its scene block (see the module's docstring); appends to
    `problems`."""
    by_image: dict[int, list[dict]] = {}
    for a in annotations:
        by_image.setdefault(a.get("image_id"), []).append(a)
    for img, scene in images:
        objects = {o.instance: o for o in scene.objects}
        flavour = flavour_of(img)
        T_room_cam = extrinsic_matrix(img)  # its motion's camera
        union = None
        for a in by_image.get(img["id"], []):
            where = f"{ann_path}: annotation {a.get('id')} ({img.get('file_name')})"
            try:
                mask = decode_mask(a["segmentation"], img["height"], img["width"])
            except (ValueError, TypeError, KeyError):
                continue  # reported by the format checks
            union = mask.astype(np.int32) if union is None else union + mask
            m = a.get("motion", {})
            n = int(mask.sum())
            if not (a.get("area") == n == m.get("pixel_count")):
                problems.append(f"{where}: area {a.get('area')}, pixel_count {m.get('pixel_count')}, mask {n} px")
            obj = objects.get(instance_of(a))
            if obj is None or obj.model_id != a.get("model_id"):
                problems.append(
                    f"{where}: instance {a.get('instance_id')} / model {a.get('model_id')} not in the scene"
                )
                continue
            axis_key, origin_key = CAMERA_MOTION_KEYS[flavour][:2]
            if not (_finite3(m.get(axis_key)) and _finite3(m.get(origin_key))):
                continue  # reported by the format checks
            T_cam_obj = np.linalg.inv(T_room_cam) @ obj.T_room_obj()
            R, t = T_cam_obj[:3, :3], T_cam_obj[:3, 3]
            if not (_close(R @ m["axis_obj"], m[axis_key]) and _close(R @ m["origin_obj"] + t, m[origin_key])):
                problems.append(
                    f"{where}: motion.{axis_key}/{origin_key} is not the object-frame motion in the camera"
                )
            info = obj_info.get(object_key_of(a))
            if info is None:
                problems.append(f"{where}: object_key {object_key_of(a)!r} not in obj_info.json")
                continue
            # as OPDMulti's mapper applies it
            T = matrix4_from_col_major(info["object_pose"], "obj_info object_pose")
            if not (_close(T[:3, :3] @ m[axis_key], m["axis_obj"]) and _close(T[:3, :3] @ m[origin_key] + T[:3, 3], m["origin_obj"])):  # fmt: skip
                problems.append(f"{where}: obj_info object_pose does not map the motion onto the object frame")
            if abs(float(info["diagonal"]) - obj.diagonal_m) > 1e-9:
                problems.append(f"{where}: obj_info diagonal {info['diagonal']}, the scene says {obj.diagonal_m}")
        if union is not None and union.max() > 1:
            problems.append(
                f"{ann_path}: image {img.get('file_name')}: masks overlap ({int((union > 1).sum())} px)"
            )
