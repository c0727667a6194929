"""Inference with a trained OpdRcnn: COCO-results JSON for a split, or a drawn single image.

A prediction record (one detected part):
  image_id, category_id (1 drawer, 2 door, 3 lid), bbox [x, y, w, h], score,
  segmentation {size: [h, w], counts: str} (COCO RLE),
  motion {type: 'rotation'|'translation', axis: [3] (unit), origin: [3] (metres), type_score,
          [isClosed, closed_score]}  -- camera frame of the image,
  [extrinsic: 16 numbers, column-major predicted camera-to-world, OpdRcnn-O only].
"""

from __future__ import annotations

import json
import math
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import torch
from PIL import Image, ImageDraw
from pycocotools import mask as mask_utils

from opdsynth.dataset.reader import decode_mask, intrinsic_matrix, project_points_cam, read_channels
from opdsynth.dataset.records import CATEGORY_NAMES, MOTION_TYPE_NAMES, col_major, matrix4_from_col_major
from opdsynth.learn.configs import PredictConfig, PredictImageConfig
from opdsynth.learn.data import ImagesOf, OpdDataset, default_num_workers
from opdsynth.learn.model.frames import matrix_from_vector12
from opdsynth.learn.model.opdrcnn import (
    OpdRcnn,
    OpdRcnnConfig,
    load_checkpoint_model,
    model_from_checkpoint,
    read_checkpoint,
    resolve_device,
)
from opdsynth.learn.pose_refine import refine_image_records
from opdsynth.learn.tta import fuse_flip_records, unflip_records

MASK_THRESHOLD = 0.5
DRAW_COLOURS = {1: (230, 60, 50), 2: (40, 170, 80), 3: (60, 90, 230)}


def detections_to_records(output: dict[str, torch.Tensor], image_id: int) -> list[dict[str, Any]]:
    """COCO-results records of one image's model output."""
    output = {k: v.detach().cpu() for k, v in output.items()}
    boxes = output["boxes"].numpy()
    masks = (output["masks"][:, 0] > MASK_THRESHOLD).numpy().astype(np.uint8)
    extrinsic = None
    if "extrinsic" in output:
        t = matrix_from_vector12(output["extrinsic"].double())
        extrinsic = col_major(t.numpy())
    records = []
    for i in range(len(boxes)):
        rle = mask_utils.encode(np.asfortranarray(masks[i]))
        x1, y1, x2, y2 = (float(v) for v in boxes[i])
        mtype = int(output["motion_type"][i])
        motion = {
            "type": MOTION_TYPE_NAMES[mtype],
            "axis": [float(v) for v in output["motion_axis"][i]],
            "origin": [float(v) for v in output["motion_origin"][i]],
            "type_score": float(output["motion_type_scores"][i, mtype]),
        }
        if "motion_closed_score" in output:
            closed = float(output["motion_closed_score"][i])
            motion.update(isClosed=closed >= 0.5, closed_score=closed)
        record = {
            "image_id": int(image_id),
            "category_id": int(output["labels"][i]),
            "bbox": [x1, y1, x2 - x1, y2 - y1],
            "score": float(output["scores"][i]),
            "segmentation": {"size": [int(v) for v in rle["size"]], "counts": rle["counts"].decode("ascii")},
            "motion": motion,
        }
        if extrinsic is not None:
            record["extrinsic"] = extrinsic
        records.append(record)
    return records


def snap_to_object_axis(axis_obj: np.ndarray) -> np.ndarray:
    """The object axis (+-x, +-y or +-z, its sign kept) nearest to an object-frame direction."""
    a = np.asarray(axis_obj, dtype=np.float64)
    out = np.zeros(3)
    i = int(np.argmax(np.abs(a)))
    out[i] = 1.0 if a[i] >= 0 else -1.0
    return out


def snap_axes(records: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """OpdRcnn-O's records with each motion axis snapped to the nearest object axis: the camera-frame axis is
    taken to the object frame by the record's predicted `extrinsic` (T_world_cam, column-major), snapped, and
    mapped back by the same pose (the axes of PartNet-Mobility's parts lie along object axes). Origins, boxes
    and scores are kept. A record without `extrinsic` (OpdRcnn-C predicts no pose) is a ValueError."""
    out = []
    for r in records:
        if r.get("extrinsic") is None:
            raise ValueError(
                f"axis snapping needs OpdRcnn-O's predicted camera pose; the prediction of image {r['image_id']} has "
                "no 'extrinsic' (an OpdRcnn-C checkpoint?)"
            )
        rotation = matrix4_from_col_major(r["extrinsic"], "a prediction's extrinsic")[:3, :3]
        axis_cam = np.linalg.pinv(rotation) @ snap_to_object_axis(rotation @ np.asarray(r["motion"]["axis"]))
        axis_cam /= max(float(np.linalg.norm(axis_cam)), 1e-12)
        out.append(dict(r, motion=dict(r["motion"], axis=axis_cam.tolist())))
    return out


def read_images(
    model: OpdRcnn,
    inputs: list[torch.Tensor],
    image_ids: list[int],
    mirror: bool = False,
    test_flip: bool | None = None,
) -> list[list[dict[str, Any]]]:
    """Each image's records as the model reads it, before the test-time motion: with `mirror` those of its
    left-right mirror taken back to the image's frame (`tta.unflip_records`); else, with `test_flip` (None: the
    model's), its own reading fused with the mirror's (`tta.fuse_flip_records`)."""
    outputs = model([x.flip(-1) for x in inputs] if mirror else inputs)
    records = [detections_to_records(o, i) for o, i in zip(outputs, image_ids, strict=True)]
    if mirror:
        return [unflip_records(r, x.shape[-1]) for r, x in zip(records, inputs, strict=True)]
    if not (model.config.test_flip if test_flip is None else test_flip):
        return records
    mirrored = read_images(model, inputs, image_ids, mirror=True)
    return [fuse_flip_records(a, b) for a, b in zip(records, mirrored, strict=True)]


def _first(batch: list[tuple[int, torch.Tensor]]) -> list[tuple[int, torch.Tensor]]:
    return batch


def test_time_motion(
    records: list[dict[str, Any]], image: torch.Tensor, K: np.ndarray, config: OpdRcnnConfig
) -> list[dict[str, Any]]:
    """One image's records read through the model's test-time settings: the pose refined by the image's depth
    (`pose_refine="depth"`: the last channel of `image`, mm, with the camera's K), then each axis snapped to the
    nearest object axis through that pose (`axis_snap`)."""
    if config.pose_refine == "depth":
        depth_m = image[-1].detach().cpu().double().numpy() / 1000.0
        records = refine_image_records(records, depth_m, K)
    if config.axis_snap:
        records = snap_axes(records)
    return records


def predict_dataset(
    model: OpdRcnn,
    dataset: OpdDataset,
    device: str | torch.device = "cpu",
    batch_size: int = 4,
    progress: Callable[[int, int], None] | None = None,
    indices: list[int] | None = None,
    num_workers: int | None = None,
    mirror: bool = False,
    test_flip: bool | None = None,
) -> list[dict[str, Any]]:
    """Records of the images of a dataset (all, or `indices`; no augmentation), in image-id order.
    Images are read by `num_workers` processes (None: automatic) while the model runs on batches;
    `progress(done, total)` after each batch. Each image's records go through the model's test-time settings
    (`read_images`: the flip, `test_flip` in place of the model's unless None; `test_time_motion`: pose
    refinement, axis snapping). With `mirror`, the records of each image's left-right mirror, taken back to the
    image's frame and not read through the test-time motion: the second reading the flip fuses. The model is
    left in eval mode."""
    device = torch.device(device)
    images = ImagesOf(dataset, sorted(indices) if indices is not None else None)
    workers = default_num_workers(device) if num_workers is None else num_workers
    loader = torch.utils.data.DataLoader(
        images,
        batch_size=max(1, batch_size),
        shuffle=False,
        num_workers=workers if len(images) > batch_size else 0,
        collate_fn=_first,
        pin_memory=device.type == "cuda",
    )
    model.eval()
    records: list[dict[str, Any]] = []
    done = 0
    with torch.inference_mode():
        for batch in loader:
            infos = [dataset.image_info(i) for i, _ in batch]
            inputs = [x.to(device, non_blocking=True) for _, x in batch]
            read = read_images(model, inputs, [info["id"] for info in infos], mirror, test_flip)
            for (_, image), info, own in zip(batch, infos, read, strict=True):
                if mirror:
                    records += own
                    continue
                K = intrinsic_matrix(info, *image.shape[-2:])
                records += test_time_motion(own, image, K, model.config)
            done += len(batch)
            if progress is not None:
                progress(done, len(images))
    return records


def predict_split(
    config: PredictConfig, progress: Callable[[int, int], None] | None = None
) -> list[dict[str, Any]]:
    device = resolve_device(config.device)
    ckpt = read_checkpoint(config.checkpoint)
    kind = ckpt["model_config"].get("model")
    for flag, on in (
        ("--axis-snap", config.axis_snap),
        ("--pose-refine", config.pose_refine not in (None, "none")),
    ):
        if on and kind != "opdrcnn-o":
            raise ValueError(f"{flag} needs OpdRcnn-O (a predicted camera pose); {config.checkpoint} is {kind}")
    model = model_from_checkpoint(
        ckpt, device, config.nms_iou, config.pose_refine, config.axis_snap, config.test_flip
    )
    dataset = OpdDataset(config.data_dir, config.split, model.config.input)
    records = predict_dataset(model, dataset, device, config.batch_size, progress, num_workers=config.num_workers)
    if config.out is not None:
        Path(config.out).parent.mkdir(parents=True, exist_ok=True)
        Path(config.out).write_text(json.dumps(records))
    return records


def _line(draw: ImageDraw.ImageDraw, a: np.ndarray, b: np.ndarray, colour, width: int) -> None:
    draw.line([tuple(a), tuple(b)], fill=colour, width=width)
    draw.ellipse([a[0] - width, a[1] - width, a[0] + width, a[1] + width], fill=colour)


def draw_predictions(rgb: np.ndarray, records: list[dict[str, Any]], K: np.ndarray) -> Image.Image:
    """The image with masks, labels and motion axes (projected with K; upscaled to >= 256 px)."""
    h, w = rgb.shape[:2]
    scale = max(1, math.ceil(256 / min(h, w)))
    canvas = rgb.astype(np.float32).copy()
    for r in records:
        mask = decode_mask(r["segmentation"], h, w)
        canvas[mask] = 0.55 * canvas[mask] + 0.45 * np.array(DRAW_COLOURS.get(r["category_id"], (255, 200, 0)))
    image = Image.fromarray(canvas.clip(0, 255).astype(np.uint8)).resize((w * scale, h * scale), Image.NEAREST)
    draw = ImageDraw.Draw(image)
    for r in records:
        colour = DRAW_COLOURS.get(r["category_id"], (255, 200, 0))
        x, y, bw, bh = (v * scale for v in r["bbox"])
        draw.rectangle([x, y, x + bw, y + bh], outline=colour, width=1)
        m = r["motion"]
        label = f"{CATEGORY_NAMES.get(r['category_id'], '?')} {r['score']:.2f} {m['type'][:3]}"
        draw.text((x + 2, y + 1), label, fill=(0, 0, 0))
        origin, axis = np.asarray(m["origin"]), np.asarray(m["axis"])
        length = 0.15 * max(abs(origin[2]), 0.1)
        ends = np.stack([origin - length * axis, origin, origin + length * axis])
        if np.any(ends[:, 2] >= -1e-6):  # behind the camera
            continue
        uv = project_points_cam(ends, K) * scale
        if m["type"] == "translation":  # the origin is arbitrary: show the direction from the box centre
            centre = np.array([x + bw / 2, y + bh / 2])
            _line(draw, centre, centre + (uv[2] - uv[1]), (255, 140, 0), 2)
        else:
            _line(draw, uv[1], uv[2], (255, 0, 255), 2)
            _line(draw, uv[1], uv[0], (255, 0, 255), 2)
    return image


@torch.no_grad()
def predict_image(config: PredictImageConfig) -> list[dict[str, Any]]:
    """Predict one image (and its depth) and draw the parts scoring >= score_threshold into `out`."""
    device = resolve_device(config.device)
    model, _ = load_checkpoint_model(
        config.checkpoint, device, config.nms_iou, config.pose_refine, config.axis_snap, config.test_flip
    )
    image_file = Path(config.image)
    if not image_file.is_file():
        raise FileNotFoundError(f"image not found: {image_file}")
    if config.depth is not None and model.config.input == "rgb":  # a flag is refused, never silently dropped
        raise ValueError(f"--depth {config.depth}: not read by {config.checkpoint}, a model of input 'rgb'")
    x = torch.from_numpy(read_channels(image_file, config.depth, model.config.input))
    rgb = np.asarray(Image.open(image_file).convert("RGB"))
    K = intrinsic_matrix(None, rgb.shape[0], rgb.shape[1], config.fov_deg)
    records = test_time_motion(read_images(model, [x.to(device)], [0])[0], x, K, model.config)  # the checkpoint's
    records = [r for r in records if r["score"] >= config.score_threshold]
    Path(config.out).parent.mkdir(parents=True, exist_ok=True)
    draw_predictions(rgb, records, K).save(config.out)
    return records
