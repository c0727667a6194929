"""The torch side of reading a dataset: one split as `(image, target)` samples for OpdRcnn.

Images come back as float32 tensors (C, H, W) in the units the model normalises: RGB 0..255, depth in
millimetres. Targets carry torchvision's detection keys plus the motion ground truth in the **camera frame**
(`motion_axis`, `motion_origin`) and the camera-to-world extrinsic as OPD's 12-vector; OpdRcnn-O maps the motion
to the world frame itself. The format itself is read by `opdsynth.dataset.reader` (torch-free).
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch

from opdsynth.dataset.reader import (
    annotation_path,
    check_input,
    decode_mask,
    depth_path,
    extrinsic16,
    extrinsic_vector12,
    image_path,
    load_coco,
    motion_cam,
    read_channels,
)
from opdsynth.dataset.records import MOTION_TYPE_IDS


@dataclass(frozen=True)
class Augmentation:
    """OPD's training augmentation. Brightness and contrast act on the RGB channels only: scaling a
    depth map would change the geometry the motion targets describe."""

    flip_probability: float = 0.5
    brightness: tuple[float, float] = (0.5, 1.5)
    contrast: tuple[float, float] = (0.5, 1.5)
    mirror_motion: bool = True  # False: a flipped image carries no motion target (OpdRcnn-O, as OPD)
    # With mirror_motion, also mirror the extrinsic (OpdRcnn-O): the flipped view is then a rigid camera on the
    # object mirrored left-right, and its world-frame motion is the mirror image of the original's.
    mirror_extrinsic: bool = False


# The left-right reflection of the object frame (x front-back, y left-right, z up: drawers slide along x,
# doors turn about z, lids about y) that a left-right flip of the image pairs with.
OBJECT_MIRROR = (1.0, -1.0, 1.0)


def hflip_sample(
    image: torch.Tensor, target: dict[str, torch.Tensor], mirror_motion: bool, mirror_extrinsic: bool = False
) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
    """Flip an image left-right. In the camera frame (OpenGL or OpenCV, cx = W/2) the flip maps x -> -x, so a
    mirrored axis is (-ax, ay, az) and a mirrored origin (-ox, oy, oz). The extrinsic T_world_cam of the
    mirrored view is no rigid motion; with `mirror_extrinsic` it becomes M_obj · T · M_cam (M_cam = diag(-1, 1,
    1), M_obj the object frame's left-right mirror `OBJECT_MIRROR`), a rotation again (two reflections), so the
    world-frame motion of the flipped sample is M_obj times the original's. Without `mirror_motion` the sample
    is marked motion-invalid instead."""
    width = image.shape[-1]
    target = dict(target)
    boxes = target["boxes"].clone()
    boxes[:, [0, 2]] = width - target["boxes"][:, [2, 0]]
    target["boxes"] = boxes
    target["masks"] = target["masks"].flip(-1)
    if mirror_motion:
        sign = torch.tensor([-1.0, 1.0, 1.0], dtype=target["motion_axis"].dtype)
        target["motion_axis"] = target["motion_axis"] * sign
        target["motion_origin"] = target["motion_origin"] * sign
        if mirror_extrinsic:
            target["extrinsic"] = mirrored_extrinsic(target["extrinsic"])
    else:
        target["motion_valid"] = torch.tensor(False)
    return image.flip(-1), target


def mirrored_extrinsic(vec12: torch.Tensor) -> torch.Tensor:
    """OPD's 12-vector [R[:,0], R[:,1], R[:,2], t] of M_obj · T_world_cam · M_cam (see `hflip_sample`)."""
    m_obj = torch.tensor(OBJECT_MIRROR, dtype=vec12.dtype)
    columns = vec12.reshape(4, 3) * m_obj  # each column of R and t, mirrored in the object frame
    columns[0] = -columns[0]  # R · M_cam: the camera's x column flips
    return columns.reshape(12)


def jitter_rgb(image: torch.Tensor, brightness: float, contrast: float) -> torch.Tensor:
    """detectron2's RandomBrightness then RandomContrast (blend with 0, then with the mean) on RGB."""
    if image.shape[0] < 3:
        return image
    rgb = image[:3] * brightness
    rgb = (rgb.mean() + contrast * (rgb - rgb.mean())).clamp(0.0, 255.0)
    return torch.cat([rgb, image[3:]], dim=0)


def image_extrinsic12(info: dict[str, Any]) -> np.ndarray:
    """An image record's GT extrinsic as OPD's 12-vector; NaN where the image has none."""
    extrinsic = extrinsic16(info.get("camera", {}))
    return extrinsic_vector12(extrinsic) if extrinsic is not None else np.full(12, np.nan)


def gt_extrinsics(dataset: OpdDataset) -> tuple[torch.Tensor, list[str]]:
    """Every image's GT extrinsic 12-vector (N, 12; NaN where an image has none) and file name, from the
    annotations alone (no image is read)."""
    infos = [dataset.coco.imgs[image_id] for image_id in dataset.image_ids]
    vecs = np.asarray([image_extrinsic12(info) for info in infos], dtype=np.float64).reshape(-1, 12)
    return torch.tensor(vecs), [str(info.get("file_name", info["id"])) for info in infos]


class OpdDataset(torch.utils.data.Dataset):
    """One split of an opdsynth dataset as `(image (C,H,W) float32, target dict)` samples."""

    def __init__(
        self, data_dir: Path, split: str, input: str = "rgb", augmentation: Augmentation | None = None
    ) -> None:
        check_input(input)
        self.data_dir = Path(data_dir)
        self.split = split
        self.input = input
        self.augmentation = augmentation
        self.coco = load_coco(annotation_path(self.data_dir, split))
        self.image_ids = sorted(self.coco.imgs)

    def __len__(self) -> int:
        return len(self.image_ids)

    def image_info(self, index: int) -> dict[str, Any]:
        return self.coco.imgs[self.image_ids[index]]

    def read_image(self, index: int) -> torch.Tensor:
        info = self.image_info(index)
        rgb = image_path(self.data_dir, self.split, info["file_name"])
        depth = depth_path(self.data_dir, info["depth_file_name"]) if "depth_file_name" in info else None
        return torch.from_numpy(read_channels(rgb, depth, self.input))

    def target(self, index: int) -> dict[str, torch.Tensor]:
        info = self.image_info(index)
        anns = [a for a in self.coco.imgToAnns.get(info["id"], []) if a["bbox"][2] > 0 and a["bbox"][3] > 0]
        return build_target(info, anns)

    def __getitem__(self, index: int) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
        image, target = self.read_image(index), self.target(index)
        aug = self.augmentation
        if aug is not None:
            if torch.rand(()) < aug.flip_probability:
                image, target = hflip_sample(image, target, aug.mirror_motion, aug.mirror_extrinsic)
            b = float(torch.empty(()).uniform_(*aug.brightness))
            c = float(torch.empty(()).uniform_(*aug.contrast))
            image = jitter_rgb(image, b, c)
        return image, target


def build_target(info: dict[str, Any], anns: list[dict[str, Any]]) -> dict[str, torch.Tensor]:
    """torchvision detection target of one image, with camera-frame motion GT."""
    h, w = int(info["height"]), int(info["width"])
    n = len(anns)
    boxes = np.array(
        [[a["bbox"][0], a["bbox"][1], a["bbox"][0] + a["bbox"][2], a["bbox"][1] + a["bbox"][3]] for a in anns],
        dtype=np.float32,
    ).reshape(n, 4)
    masks = np.zeros((n, h, w), dtype=np.uint8)
    for i, a in enumerate(anns):
        masks[i] = decode_mask(a["segmentation"], h, w)
    types, axes, origins, closed = [], [], [], []
    for a in anns:
        motion = a.get("motion")
        if motion is None or motion.get("type") not in MOTION_TYPE_IDS:
            raise ValueError(
                f"annotation {a.get('id')} of image {info['file_name']}: motion.type must be one of "
                f"{list(MOTION_TYPE_IDS)}, got {None if motion is None else motion.get('type')!r}"
            )
        types.append(MOTION_TYPE_IDS[motion["type"]])
        axis, origin = motion_cam(motion)  # OPD's current_* or OPDMulti's axis/origin
        axes.append(axis)
        origins.append(origin)
        closed.append(int(bool(motion["isClosed"])) if "isClosed" in motion else -1)
    vec12 = image_extrinsic12(info)
    return {
        "boxes": torch.from_numpy(boxes),
        "labels": torch.tensor([a["category_id"] for a in anns], dtype=torch.int64),
        "masks": torch.from_numpy(masks),
        "motion_type": torch.tensor(types, dtype=torch.int64),
        "motion_axis": torch.tensor(axes, dtype=torch.float32).reshape(n, 3),
        "motion_origin": torch.tensor(origins, dtype=torch.float32).reshape(n, 3),
        "motion_closed": torch.tensor(closed, dtype=torch.int64),
        "motion_valid": torch.tensor(True),
        "extrinsic": torch.tensor(vec12, dtype=torch.float32),
        "image_id": torch.tensor(int(info["id"])),
    }


class ImagesOf(torch.utils.data.Dataset):
    """`(index, image)` of some images of an OpdDataset, for inference (no target, no augmentation)."""

    def __init__(self, dataset: OpdDataset, indices: list[int] | None = None) -> None:
        self.dataset = dataset
        self.indices = list(range(len(dataset))) if indices is None else [int(i) for i in indices]

    def __len__(self) -> int:
        return len(self.indices)

    def __getitem__(self, k: int) -> tuple[int, torch.Tensor]:
        return self.indices[k], self.dataset.read_image(self.indices[k])


def usable_cpus() -> int:
    """The cores this process may run on (its affinity, as under Slurm), else the machine's."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # not on Linux
        return os.cpu_count() or 1


def default_num_workers(device: str | torch.device) -> int:
    """Reader processes: decoding PNGs and building masks overlap the model's work. On the CPU the
    model uses the cores too, so half of them read (one on a 2-core machine); on CUDA up to 8."""
    cpus = usable_cpus()
    if torch.device(device).type == "cuda":
        return max(1, min(8, cpus - 1))
    return max(0, min(4, cpus // 2))


def collate(batch: list[tuple[torch.Tensor, dict[str, torch.Tensor]]]) -> tuple[list, list]:
    images, targets = zip(*batch, strict=True)
    return list(images), list(targets)


def compute_channel_stats(
    data_dir: Path, split: str, input: str, max_images: int = 500
) -> tuple[tuple[float, ...], tuple[float, ...]]:
    """Per-channel mean and std over (evenly spaced) images of a split, in the model's input units."""
    dataset = OpdDataset(data_dir, split, input)
    if len(dataset) == 0:
        raise ValueError(f"split {split!r} of {data_dir} has no images to compute channel statistics on")
    indices = np.unique(np.linspace(0, len(dataset) - 1, min(max_images, len(dataset))).astype(int))
    total = count = total_sq = 0.0
    for i in indices:
        x = dataset.read_image(int(i)).double().flatten(1)
        total = total + x.sum(1)
        total_sq = total_sq + (x * x).sum(1)
        count += x.shape[1]
    mean = total / count
    std = (total_sq / count - mean * mean).clamp_min(0.0).sqrt().clamp_min(1e-3)
    return tuple(float(v) for v in mean), tuple(float(v) for v in std)
