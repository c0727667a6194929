"""Read an opdsynth dataset (docs/dataset_format.md) back: the one reader of the format, torch-free.

The inspection tools, `validate`, the scene re-render check, the evaluator and the torch datasets of
`opdsynth/learn/data.py` all read the split files through this module (numpy, Pillow and pycocotools only):

- paths: `annotation_path`, `image_path`, `depth_path`, `image_files` (every file of an image record),
  `model_attr_path` (the layout is `writer.DatasetPaths`);
- a split: `load_coco` (pycocotools), `load_split` (plain records, for the tools), `read_annotations` (the JSON);
- the other files: `load_model_attributes` (urdf-attr.json), `load_obj_info`, `load_report` (report.json),
  `load_predictions` / `check_prediction` (a prediction file, one set of checks for evaluate and preview);
- an image record: `model_id_of`, `flavour_of`, `intrinsic_matrix` (K), `fov_deg_of`, `extrinsic_matrix`
  (T_world_cam as stored), `T_world_cam_gl`, `R_gl_cam`, `read_channels` (the pixels, in the model's units);
- an annotation: `segmentation_rle` / `decode_mask` (polygons or RLE, one rule), `motion_cam`, `label_of`;
- scene fields: `scene_of` (the typed `opdsynth.scene` block, dataset/scene_block.py), `scene_id_of`, `scene_objects`,
  `instance_of`, `object_key_of`, `visible_fraction_of`.

The model id of an image is OPD's rule, the integer before the first '-' of its file name, for every image. It is
what `urdf-attr.json` is keyed by, what OPD's and OPDMulti's loaders read, and it is present in data opdsynth did
not write; a scene image's file name starts with its scene id (one `urdf-attr.json` entry per scene). The
`opdsynth.model_id` field of a single-object image must equal it (`validate` checks that).
"""

from __future__ import annotations

import contextlib
import io
import json
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from PIL import Image
from pycocotools import mask as mask_utils
from pycocotools.coco import COCO

from opdsynth.assets.manifest import PART_LABELS, SPLITS
from opdsynth.dataset.obj_info import obj_info_path
from opdsynth.dataset.records import CATEGORY_NAMES, MOTION_TYPE_IDS, intrinsic_K, matrix4_from_col_major
from opdsynth.dataset.scene_block import SceneBlock, parse_scene_block
from opdsynth.dataset.writer import DatasetPaths

INPUT_CHANNELS = {"rgb": 3, "depth": 1, "rgbd": 4}
DEFAULT_FOV_DEG = 50.0  # vertical, of a record without a stored K and of a bare image
T_GL_CV = np.diag([1.0, -1.0, -1.0, 1.0])  # OpenCV camera (y down, looks along +z) <-> OpenGL camera


# ---- paths and splits --------------------------------------------------------------------------------------------


def annotation_path(data_dir: Path, split: str) -> Path:
    return DatasetPaths(Path(data_dir)).annotations(split)


def image_path(data_dir: Path, split: str, file_name: str) -> Path:
    return Path(data_dir) / split / file_name


def depth_path(data_dir: Path, depth_file_name: str) -> Path:
    return Path(data_dir) / "depth" / depth_file_name


def exact_depth_name(image: dict[str, Any]) -> str | None:
    """The file name in depth_exact/ of an image whose depth/ file has sensor noise and whose exact depth was
    kept (--keep-exact-depth); None otherwise."""
    noise = ((image.get("opdsynth") or {}).get("randomization") or {}).get("depth_noise") or {}
    return noise.get("exact_file_name") or None


def image_files(data_dir: Path, split: str, image: dict[str, Any]) -> list[Path]:
    """Every file an image record stands for: the colour image, its depth and its exact depth when one was kept."""
    files = [image_path(data_dir, split, image["file_name"]), depth_path(data_dir, image["depth_file_name"])]
    exact = exact_depth_name(image)
    if exact:
        files.append(Path(data_dir) / "depth_exact" / exact)
    return files


def model_attr_path(data_dir: Path) -> Path:
    return DatasetPaths(Path(data_dir)).urdf_attr


def check_split(split: str) -> str:
    if split not in SPLITS:
        raise ValueError(f"unknown split {split!r}; valid: {', '.join(SPLITS)}")
    return split


def check_input(input: str) -> int:
    """The channel count of an input modality; raises for an unknown one."""
    if input not in INPUT_CHANNELS:
        raise ValueError(f"unknown input {input!r}; valid inputs: {', '.join(INPUT_CHANNELS)}")
    return INPUT_CHANNELS[input]


def read_annotations(path: Path) -> dict[str, Any]:
    """The JSON of one annotation file. A missing file names the annotation files its folder does have."""
    path = Path(path)
    try:
        return json.loads(path.read_text())
    except FileNotFoundError:
        have = sorted(p.name for p in path.parent.glob("MotionNet_*.json"))
        raise FileNotFoundError(
            f"annotation file not found: {path}; {path.parent.parent} has {have or 'no annotation files'}"
        ) from None
    except json.JSONDecodeError as e:
        raise ValueError(f"annotation file {path}: corrupt JSON ({e})") from None


def load_coco(path: Path) -> COCO:
    """pycocotools COCO of one annotation file, without its progress prints."""
    return coco_from_dict(read_annotations(path))


def coco_from_dict(dataset: dict[str, Any]) -> COCO:
    coco = COCO()
    coco.dataset = dataset
    with contextlib.redirect_stdout(io.StringIO()):
        coco.createIndex()
    return coco


@dataclass(frozen=True)
class SplitData:
    """One split as plain records (the inspection tools' view; the trainer and evaluator use `load_coco`)."""

    root: Path
    split: str
    images: tuple[dict, ...]  # COCO image records, in id order
    annotations_by_image: dict[int, tuple[dict, ...]]

    def image_path(self, image: dict) -> Path:
        return image_path(self.root, self.split, image["file_name"])

    def annotations(self, image_id: int) -> tuple[dict, ...]:
        return self.annotations_by_image.get(image_id, ())


def load_split(root: Path, split: str) -> SplitData:
    root = Path(root)
    d = read_annotations(annotation_path(root, check_split(split)))
    by_image: dict[int, list[dict]] = {}
    for a in d["annotations"]:
        by_image.setdefault(int(a["image_id"]), []).append(a)
    images = tuple(sorted(d["images"], key=lambda im: im["id"]))
    return SplitData(root, split, images, {k: tuple(v) for k, v in by_image.items()})


def _read_json(path: Path, what: str, hint: str = "") -> Any:
    """The JSON of one file of the dataset; a missing file raises FileNotFoundError and a corrupt one ValueError,
    both naming the file (`hint`: how to get or rebuild it)."""
    try:
        return json.loads(Path(path).read_text())
    except FileNotFoundError:
        raise FileNotFoundError(f"{what} not found: {path}{hint}") from None
    except json.JSONDecodeError as e:
        raise ValueError(f"{what} {path}: corrupt JSON ({e}){hint}") from None


def load_model_attributes(data_dir: Path) -> dict[str, dict[str, Any]]:
    """urdf-attr.json: model id (as a string) -> the model's attributes (its all-closed `diameter`, ...)."""
    return _read_json(model_attr_path(data_dir), "model attributes", " (urdf-attr.json, needed for diagonals)")


def load_obj_info(data_dir: Path) -> dict[str, dict[str, Any]] | None:
    """obj_info.json of a dataset (`object_key` -> object_pose, diagonal, bounds), or None when it has none (a
    dataset of single objects)."""
    path = obj_info_path(data_dir)
    if not path.is_file():
        return None
    return _read_json(path, "object info", f"; run `opdsynth merge {Path(data_dir)}` to rebuild it")


def load_report(data_dir: Path) -> dict[str, Any]:
    """report.json, the run's report (the batch layer writes it; docs/dataset_format.md "report.json")."""
    return _read_json(DatasetPaths(Path(data_dir)).report, "run report")


# ---- an image record ---------------------------------------------------------------------------------------------


def model_id_of(image: dict[str, Any]) -> int:
    """OPD's model id of an image: the integer before the first '-' of its file name (see the module's docstring)."""
    file_name = image["file_name"]
    head = Path(file_name).name.split("-")[0]
    try:
        return int(head)
    except ValueError:
        raise ValueError(f"image file name {file_name!r} does not start with an integer model id") from None


def flavour_of(image: dict[str, Any]) -> str:
    """opdmulti for images written for OPDMulti's loader (a flat camera extrinsic), else opd."""
    return "opdmulti" if isinstance(image.get("camera", {}).get("extrinsic"), list) else "opd"


def extrinsic16(camera: dict[str, Any]) -> list[float] | None:
    """The column-major camera-to-world 16 of an image's camera: OPD's `extrinsic.matrix`, or OPDMulti's flat
    `extrinsic`; None when the camera has none."""
    ext = camera.get("extrinsic")
    return ext.get("matrix") if isinstance(ext, dict) else ext


def extrinsic_vector12(matrix16: list[float]) -> np.ndarray:
    """OPD's 12-vector [R[:,0], R[:,1], R[:,2], t] of a column-major camera-to-world 4x4."""
    m = np.asarray(matrix16, dtype=np.float64)
    if m.shape != (16,):
        raise ValueError(f"camera.extrinsic.matrix must have 16 numbers, got shape {m.shape}")
    return np.concatenate([m[0:3], m[4:7], m[8:11], m[12:15]])


def extrinsic_matrix(image: dict[str, Any]) -> np.ndarray:
    """T_world_cam (4x4) of an image as stored: the camera is the flavour's (OpenGL for opd, OpenCV for opdmulti),
    the frame its motion is written in."""
    m16 = extrinsic16(image.get("camera", {}))
    if m16 is None:
        raise ValueError(f"image {image.get('file_name')!r} has no camera extrinsic")
    return matrix4_from_col_major(m16, f"camera extrinsic of image {image.get('file_name')!r}")


def T_world_cam_gl(image: dict[str, Any]) -> np.ndarray:
    """T_world_cam (4x4) with the OpenGL camera (x right, y up, looks along -z) whatever the flavour."""
    T = extrinsic_matrix(image)
    return T @ T_GL_CV if flavour_of(image) == "opdmulti" else T


def R_gl_cam(image: dict[str, Any]) -> np.ndarray:
    """Vectors in the image's stored camera frame to the OpenGL camera frame: diag(1, -1, -1) for opdmulti images,
    else the identity."""
    return T_GL_CV[:3, :3].copy() if flavour_of(image) == "opdmulti" else np.eye(3)


def fov_deg_of(image: dict[str, Any]) -> float:
    """The vertical field of view (degrees): OPDMulti-flavoured records keep it in `opdsynth.fov_deg`."""
    extra = image.get("opdsynth") or {}
    if "fov_deg" in extra:
        return float(extra["fov_deg"])
    intrinsic = image.get("camera", {}).get("intrinsic")
    if isinstance(intrinsic, dict) and "fov" in intrinsic:
        return float(intrinsic["fov"])
    return DEFAULT_FOV_DEG


def intrinsic_matrix(
    image: dict[str, Any] | None, height: int, width: int, fov_deg: float = DEFAULT_FOV_DEG
) -> np.ndarray:
    """K (3x3, OpenCV pixel convention) of an image of height x width: its record's stored matrix (column-major;
    flat in the opdmulti flavour), else built from the record's vertical fov, or `fov_deg` for a bare image (None),
    by records.intrinsic_K."""
    if image is not None:
        intrinsic = image.get("camera", {}).get("intrinsic", {})
        stored = intrinsic if isinstance(intrinsic, list) else intrinsic.get("matrix")
        if stored is not None:
            return np.reshape(np.asarray(stored, dtype=np.float64), (3, 3)).T
        fov_deg = fov_deg_of(image)
    return intrinsic_K(height, width, fov_deg)


def project_points_cam(points_cam: np.ndarray, K: np.ndarray) -> np.ndarray:
    """Pixel (u, v) of OpenGL camera-frame points (N, 3): u = fx·X/(−Z) + cx, v = −fy·Y/(−Z) + cy."""
    p = np.asarray(points_cam, dtype=np.float64).reshape(-1, 3)
    depth = np.maximum(-p[:, 2], 1e-9)
    u = K[0, 0] * p[:, 0] / depth + K[0, 2]
    v = -K[1, 1] * p[:, 1] / depth + K[1, 2]
    return np.stack([u, v], axis=1)


def read_channels(rgb_file: Path | None, depth_file: Path | None, input: str) -> np.ndarray:
    """The (C, H, W) float32 array of one image: RGB 0..255 and/or depth in mm."""
    check_input(input)
    arrays = []
    if input in ("rgb", "rgbd"):
        if rgb_file is None or not Path(rgb_file).is_file():
            raise FileNotFoundError(f"image not found: {rgb_file}")
        arrays.append(np.asarray(Image.open(rgb_file).convert("RGB"), dtype=np.float32))
    if input in ("depth", "rgbd"):
        if depth_file is None or not Path(depth_file).is_file():
            raise FileNotFoundError(f"depth image not found: {depth_file} (input {input!r} needs depth)")
        depth = np.asarray(Image.open(depth_file), dtype=np.float32)
        arrays.append(depth[:, :, None] if depth.ndim == 2 else depth[:, :, :1])
    return np.ascontiguousarray(np.concatenate(arrays, axis=2).transpose(2, 0, 1))


# ---- an annotation -----------------------------------------------------------------------------------------------


def segmentation_rle(segmentation: Any, height: int, width: int) -> dict[str, Any]:
    """The compressed RLE of COCO polygons, uncompressed RLE or compressed RLE (counts as str or bytes)."""
    if isinstance(segmentation, list):
        return mask_utils.merge(mask_utils.frPyObjects(segmentation, height, width))
    if isinstance(segmentation, dict) and isinstance(segmentation.get("counts"), list):
        return mask_utils.frPyObjects(segmentation, height, width)
    if isinstance(segmentation, dict) and "counts" in segmentation:
        counts = segmentation["counts"]
        return {
            "size": list(segmentation.get("size", [height, width])),
            "counts": counts.encode("ascii") if isinstance(counts, str) else counts,
        }
    raise ValueError(f"segmentation of type {type(segmentation).__name__}: expected polygons or RLE")


def decode_mask(segmentation: Any, height: int, width: int) -> np.ndarray:
    """H x W bool of a segmentation (see segmentation_rle)."""
    return mask_utils.decode(segmentation_rle(segmentation, height, width)).astype(bool)


def motion_cam(motion: dict[str, Any]) -> tuple[list[float], list[float]]:
    """(axis, origin) of a GT motion in its image's stored camera frame: OPD's `current_*` (OpenGL camera), or
    OPDMulti's `axis`/`origin` (OpenCV camera) in data of that flavour."""
    if "current_axis" in motion:
        return motion["current_axis"], motion["current_origin"]
    return motion["axis"], motion["origin"]


def label_of(annotation: dict[str, Any]) -> str:
    """drawer, door or lid: `motion.label`, else the category's name."""
    label = annotation.get("motion", {}).get("label") or CATEGORY_NAMES.get(annotation.get("category_id"))
    if label not in PART_LABELS:
        raise ValueError(f"annotation {annotation.get('id')}: label {label!r}; valid: {PART_LABELS}")
    return label


# ---- scene fields ------------------------------------------------------------------------------------------------


def scene_of(image: dict[str, Any]) -> SceneBlock | None:
    """The typed `opdsynth.scene` block of a scene image (room, supports, distractors, objects:
    dataset/scene_block.py); None for an image of one object. A bad block raises naming the image and the field."""
    scene = (image.get("opdsynth") or {}).get("scene")
    return None if scene is None else parse_scene_block(scene, f"image {image.get('file_name')!r}")


def scene_id_of(image: dict[str, Any]) -> int | None:
    extra = image.get("opdsynth") or {}
    return int(extra["scene_id"]) if "scene_id" in extra else None


def scene_objects(image: dict[str, Any]) -> dict[int, tuple[int, str]] | None:
    """instance -> (model id, category) of a scene image; None for a single-object image."""
    scene = scene_of(image)
    if scene is None:
        return None
    return {o.instance: (o.model_id, o.category) for o in scene.objects}


def instance_of(annotation: dict[str, Any]) -> int | None:
    """The part's object in its scene (1..); None outside scenes."""
    return int(annotation["instance_id"]) if "instance_id" in annotation else None


def object_key_of(annotation: dict[str, Any]) -> str | None:
    """`<scene>_<frame>_<instance>`, the key of the part's object in obj_info.json; None outside scenes."""
    return annotation.get("object_key")


def visible_fraction_of(annotation: dict[str, Any]) -> float | None:
    """Visible pixels over the pixels of the part with its object alone; None outside scenes."""
    return float(annotation["visible_fraction"]) if "visible_fraction" in annotation else None


# ---- predictions -------------------------------------------------------------------------------------------------

PREDICTION_KEYS = ("image_id", "category_id", "score", "segmentation", "motion")


def check_prediction(record: Any, where: str) -> dict[str, Any]:
    """One prediction record (what `opdsynth predict` writes: docs/dataset_format.md "Predictions"), returned as
    it is; raises a ValueError that starts with `where` and names the bad field."""
    if not isinstance(record, dict):
        raise ValueError(f"{where}: expected a JSON object, got {type(record).__name__}")
    missing = [k for k in PREDICTION_KEYS if k not in record]
    if missing:
        raise ValueError(f"{where} lacks {missing}")
    image_id = record["image_id"]
    if isinstance(image_id, bool) or not isinstance(image_id, int):
        raise ValueError(f"{where}: image_id {image_id!r} is not an integer")
    if record["category_id"] not in CATEGORY_NAMES:
        raise ValueError(f"{where}: category_id {record['category_id']!r} not in {tuple(CATEGORY_NAMES)}")
    score = record["score"]
    if isinstance(score, bool) or not isinstance(score, (int, float)) or not math.isfinite(score):
        raise ValueError(f"{where}: score {score!r} is not a finite number")
    m = record["motion"]
    if not isinstance(m, dict):
        raise ValueError(f"{where}: motion is {type(m).__name__}, expected a JSON object")
    if m.get("type") not in MOTION_TYPE_IDS:
        raise ValueError(f"{where}: motion.type must be one of {list(MOTION_TYPE_IDS)}, got {m.get('type')!r}")
    if np.shape(m.get("axis")) != (3,) or np.shape(m.get("origin")) != (3,):
        raise ValueError(f"{where}: motion.axis and motion.origin need 3 numbers each")
    return record


def load_predictions(path: Path) -> list[dict[str, Any]]:
    """A prediction file: a JSON list of prediction records, each checked (check_prediction); the errors name the
    file, the record and the field."""
    path = Path(path)
    if path.is_dir():
        raise ValueError(f"prediction file {path}: is a folder")
    records = _read_json(path, "prediction file")
    if not isinstance(records, list):
        raise ValueError(
            f"prediction file {path}: expected a JSON list of prediction records, got {type(records).__name__}"
        )
    return [check_prediction(r, f"prediction file {path}: prediction {i}") for i, r in enumerate(records)]
