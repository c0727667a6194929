"""A tiny dataset in the opdsynth format (docs/dataset_format.md), written from code for tests.

Each object is a box (z up, front facing −x) whose front face carries three flat parts: a drawer
(translation along −x), a door (rotation about a vertical hinge at one side) and a lid (rotation about a
horizontal hinge at the top edge), painted red, green and blue on a grey body over a white background.
Views are real pinhole projections of that face (OpenGL camera, vertical fov 50°), so masks, planar
depth, K, the camera-to-world extrinsic and the camera-frame motion all agree. All parts are closed.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
from PIL import Image
from pycocotools import mask as mask_utils

FOV_DEG = 50.0
BODY_COLOUR = (150, 150, 150)
PART_COLOURS = {1: (220, 40, 40), 2: (40, 180, 60), 3: (50, 80, 220)}
CATEGORIES = [
    {"id": i, "name": n, "supercategory": "Container_parts"} for i, n in ((1, "drawer"), (2, "door"), (3, "lid"))
]
MIN_BOUND = np.array([-0.25, -0.4, 0.0])
MAX_BOUND = np.array([0.25, 0.4, 1.0])
DEFAULT_MODELS = {"train": (101, 102), "valid": (201,), "test": (301,)}


def _parts(rng: np.random.Generator) -> list[dict]:
    """Part rectangles on the front face (y0, y1, z0, z1) with their object-frame motion."""
    x = MIN_BOUND[0]
    jitter = rng.uniform(-0.03, 0.03, size=4)
    drawer = (-0.35, 0.35, 0.05 + jitter[0], 0.4 + jitter[0])
    door = (0.02 + jitter[1], 0.38, 0.5 + jitter[2], 0.95)
    lid = (-0.38, -0.05 + jitter[3], 0.5 + jitter[2], 0.95)
    hinge_y = door[1] if rng.random() < 0.5 else door[0]
    return [
        {
            "part_id": "1",
            "category": 1,
            "rect": drawer,
            "type": "translation",
            "axis": [-1.0, 0.0, 0.0],
            "origin": [x, (drawer[0] + drawer[1]) / 2, (drawer[2] + drawer[3]) / 2],
            "range": (0.0, 0.3),
        },
        {
            "part_id": "2",
            "category": 2,
            "rect": door,
            "type": "rotation",
            "axis": [0.0, 0.0, 1.0],
            "origin": [x, hinge_y, (door[2] + door[3]) / 2],
            "range": (0.0, math.pi / 2),
        },
        {
            "part_id": "3",
            "category": 3,
            "rect": lid,
            "type": "rotation",
            "axis": [0.0, 1.0, 0.0],
            "origin": [x, (lid[0] + lid[1]) / 2, lid[3]],
            "range": (0.0, math.pi / 2),
        },
    ]


def look_at(eye: np.ndarray, target: np.ndarray, up=(0.0, 0.0, 1.0)) -> np.ndarray:
    """T_world_cam of an OpenGL camera at `eye` looking at `target`."""
    z = eye - target
    z = z / np.linalg.norm(z)
    x = np.cross(np.asarray(up), z)
    x = x / np.linalg.norm(x)
    y = np.cross(z, x)
    t = np.eye(4)
    t[:3, :3] = np.stack([x, y, z], axis=1)
    t[:3, 3] = eye
    return t


def intrinsics(size: int) -> np.ndarray:
    f = size / (2.0 * math.tan(math.radians(FOV_DEG) / 2.0))
    return np.array([[f, 0.0, size / 2.0], [0.0, f, size / 2.0], [0.0, 0.0, 1.0]])


def _project(points_world: np.ndarray, t_world_cam: np.ndarray, k: np.ndarray) -> np.ndarray:
    cam = (points_world - t_world_cam[:3, 3]) @ t_world_cam[:3, :3]
    return np.stack([k[0, 0] * cam[:, 0] / -cam[:, 2] + k[0, 2], -k[1, 1] * cam[:, 1] / -cam[:, 2] + k[1, 2]], 1)


def _face_polygon(rect, t_world_cam, k) -> list[float]:
    y0, y1, z0, z1 = rect
    x = MIN_BOUND[0]
    corners = np.array([[x, y0, z0], [x, y1, z0], [x, y1, z1], [x, y0, z1]])
    return [float(v) for v in _project(corners, t_world_cam, k).reshape(-1)]


def _planar_depth_mm(size: int, t_world_cam: np.ndarray, k: np.ndarray) -> np.ndarray:
    """Depth of the front face (the plane x = MIN_BOUND[0]) at every pixel centre, 0 off the face."""
    u, v = np.meshgrid(np.arange(size) + 0.5, np.arange(size) + 0.5)
    rays_cam = np.stack([(u - k[0, 2]) / k[0, 0], -(v - k[1, 2]) / k[1, 1], -np.ones_like(u)], -1)
    rays = rays_cam @ t_world_cam[:3, :3].T
    eye = t_world_cam[:3, 3]
    with np.errstate(divide="ignore", invalid="ignore"):
        s = (MIN_BOUND[0] - eye[0]) / rays[..., 0]
    hit = eye + s[..., None] * rays
    inside = (s > 0) & (hit[..., 1] >= MIN_BOUND[1]) & (hit[..., 1] <= MAX_BOUND[1])
    inside &= (hit[..., 2] >= MIN_BOUND[2]) & (hit[..., 2] <= MAX_BOUND[2])
    return np.where(inside, np.round(s * 1000.0), 0.0).astype(np.uint16)


def _anocs(p: np.ndarray, a: np.ndarray) -> tuple[list[float], list[float]]:
    centre, extent = (MIN_BOUND + MAX_BOUND) / 2, MAX_BOUND - MIN_BOUND
    d = a / extent
    return ((p - centre) / extent).tolist(), (d / np.linalg.norm(d)).tolist()


def _annotation(
    part: dict,
    t_world_cam: np.ndarray,
    rle: dict,
    polygon: list[float],
    ids: tuple[int, int],
    size: int,
    as_rle: bool,
) -> dict:
    t_cam_world = np.linalg.inv(t_world_cam)
    axis_obj, origin_obj = np.asarray(part["axis"]), np.asarray(part["origin"])
    axis_cam = t_cam_world[:3, :3] @ axis_obj
    origin_cam = t_cam_world[:3, :3] @ origin_obj + t_cam_world[:3, 3]
    origin_anocs, axis_anocs = _anocs(origin_obj, axis_obj)
    area = int(mask_utils.area(rle))
    counts = rle["counts"].decode("ascii")
    motion = {
        "partId": part["part_id"],
        "label": {1: "drawer", 2: "door", 3: "lid"}[part["category"]],
        "type": part["type"],
        "current_axis": axis_cam.tolist(),
        "current_origin": origin_cam.tolist(),
        "initial_axis": axis_cam.tolist(),
        "initial_origin": origin_cam.tolist(),
        "axis_obj": axis_obj.tolist(),
        "origin_obj": origin_obj.tolist(),
        "initial_axis_obj": axis_obj.tolist(),
        "initial_origin_obj": origin_obj.tolist(),
        "axis_anocs": axis_anocs,
        "origin_anocs": origin_anocs,
        "initial_axis_anocs": axis_anocs,
        "initial_origin_anocs": origin_anocs,
        "rangeMin": part["range"][0],
        "rangeMax": part["range"][1],
        "value": part["range"][0],
        "closedValue": part["range"][0],
        "isClosed": True,
        "openness": 0.0,
        "pixel_count": area,
    }
    return {
        "id": ids[0],
        "image_id": ids[1],
        "category_id": part["category"],
        "iscrowd": 0,
        "segmentation": {"size": [size, size], "counts": counts} if as_rle else [polygon],
        "bbox": [float(v) for v in mask_utils.toBbox(rle)],
        "area": area,
        "width": size,
        "height": size,
        "motion": motion,
    }


def write_fixture_dataset(
    root: Path,
    size: int = 64,
    views: int = 3,
    models: dict[str, tuple[int, ...]] | None = None,
    seed: int = 0,
    rle: bool = False,
) -> Path:
    """Write the dataset under `root` and return `root`."""
    root = Path(root)
    models = DEFAULT_MODELS if models is None else models
    k = intrinsics(size)
    (root / "depth").mkdir(parents=True, exist_ok=True)
    (root / "annotations").mkdir(exist_ok=True)
    attrs = {}
    for split, model_ids in models.items():
        (root / split).mkdir(exist_ok=True)
        records = []
        for model_id in model_ids:
            rng = np.random.default_rng([seed, model_id])
            parts = _parts(rng)
            attrs[str(model_id)] = {
                "diameter": float(np.linalg.norm(MAX_BOUND - MIN_BOUND)),
                "min_bound": MIN_BOUND.tolist(),
                "max_bound": MAX_BOUND.tolist(),
            }
            for view in range(views):
                az, el = math.radians(rng.uniform(-30, 30)), math.radians(rng.uniform(0, 20))
                target = (MIN_BOUND + MAX_BOUND) / 2
                eye = target + 2.2 * np.array(
                    [-math.cos(el) * math.cos(az), math.cos(el) * math.sin(az), math.sin(el)]
                )
                records.append((f"{model_id}-0-{view}", model_id, view, parts, look_at(eye, target)))
        images, annotations = [], []
        for image_id, (stem, model_id, view, parts, t_world_cam) in enumerate(sorted(records), start=1):
            rgb = np.full((size, size, 3), 255, dtype=np.uint8)
            body = mask_utils.decode(
                mask_utils.merge(
                    mask_utils.frPyObjects(
                        [_face_polygon((MIN_BOUND[1], MAX_BOUND[1], MIN_BOUND[2], MAX_BOUND[2]), t_world_cam, k)],
                        size,
                        size,
                    )
                )
            ).astype(bool)
            rgb[body] = BODY_COLOUR
            for part in parts:
                polygon = _face_polygon(part["rect"], t_world_cam, k)
                part_rle = mask_utils.merge(mask_utils.frPyObjects([polygon], size, size))
                rgb[mask_utils.decode(part_rle).astype(bool)] = PART_COLOURS[part["category"]]
                annotations.append(
                    _annotation(part, t_world_cam, part_rle, polygon, (len(annotations) + 1, image_id), size, rle)
                )
            Image.fromarray(rgb).save(root / split / f"{stem}.png")
            Image.fromarray(_planar_depth_mm(size, t_world_cam, k)).save(root / "depth" / f"{stem}_d.png")
            images.append(
                {
                    "id": image_id,
                    "file_name": f"{stem}.png",
                    "depth_file_name": f"{stem}_d.png",
                    "width": size,
                    "height": size,
                    "label": "StorageFurniture",
                    "camera": {
                        "intrinsic": {"fov": FOV_DEG, "aspect": 1.0, "matrix": k.T.reshape(-1).tolist()},
                        "extrinsic": {
                            "matrix": t_world_cam.T.reshape(-1).tolist(),
                            "position": t_world_cam[:3, 3].tolist(),
                        },
                    },
                    "object_pose": np.eye(4).reshape(-1).tolist(),
                    "diagonal": attrs[str(model_id)]["diameter"],
                    "seed": seed,
                    "opdsynth": {
                        "model_id": model_id,
                        "part_id": None,
                        "state_index": 0,
                        "view_index": view,
                        "background": None,
                        "background_file": None,
                        "qpos": {},
                    },
                }
            )
        coco = {
            "info": {"description": "opdsynth test fixture"},
            "licenses": [],
            "categories": CATEGORIES,
            "images": images,
            "annotations": annotations,
        }
        (root / "annotations" / f"MotionNet_{split}.json").write_text(json.dumps(coco))
    (root / "urdf-attr.json").write_text(json.dumps(attrs))
    return root
