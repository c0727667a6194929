"""Where PDet goes: one trained run's test-split detections sorted by what each one is. Per image, in score order,
a detection takes the best unmatched GT part it overlaps by box IoU >= 0.5 (as AP matches them); the others are
duplicates (their best part already taken), part fragments (box IoU 0.1-0.5 with a part) or background. The
parts' recall (any detection at IoU >= 0.5, any score) is given by box size. Not a test.

    python benchmarks/detection_readout.py out/transfer_scenes_4k/runs/own_scenes \
        out/transfer_scenes_4k/runs/own_scenes_seed1 --eval-data out/transfer_scenes_4k/data_real_scenes \
        --out out/readout/rooms_real.json

Each run's test-split predictions are those `transfer.split_predictions` keeps in the run folder
(`predictions_<eval folder>.json`, reused while the checkpoint is unchanged).
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
from collections import defaultdict
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

import transfer  # noqa: E402  (split_predictions, say)

KINDS = ("part", "wrong_category", "duplicate", "fragment", "background")
SIZE_BINS_PX = ((0, 12), (12, 20), (20, 32), (32, 64), (64, None))  # sqrt(box area), pixels
MATCH_IOU, FRAGMENT_IOU = 0.5, 0.1


def box_iou(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """IoU of each box of `a` (N, 4) with each of `b` (M, 4), both COCO [x, y, w, h] in pixels: (N, M)."""
    a, b = np.asarray(a, float).reshape(-1, 4), np.asarray(b, float).reshape(-1, 4)
    x0 = np.maximum(a[:, None, 0], b[None, :, 0])
    y0 = np.maximum(a[:, None, 1], b[None, :, 1])
    x1 = np.minimum(a[:, None, 0] + a[:, None, 2], b[None, :, 0] + b[None, :, 2])
    y1 = np.minimum(a[:, None, 1] + a[:, None, 3], b[None, :, 1] + b[None, :, 3])
    inter = np.clip(x1 - x0, 0, None) * np.clip(y1 - y0, 0, None)
    union = (a[:, 2] * a[:, 3])[:, None] + (b[:, 2] * b[:, 3])[None, :] - inter
    return np.where(union > 0, inter / np.maximum(union, 1e-12), 0.0)


def classify(gt_parts: list[dict[str, Any]], detections: list[dict[str, Any]]) -> list[str]:
    """The kind (KINDS) of each of one image's detections, in their order: matched greedily by score."""
    kinds = ["background"] * len(detections)
    if not detections:
        return kinds
    iou = box_iou([d["bbox"] for d in detections], [g["bbox"] for g in gt_parts]) if gt_parts else None
    taken: set[int] = set()
    for i in sorted(range(len(detections)), key=lambda i: -detections[i]["score"]):
        if iou is None:
            continue
        free = [j for j in range(len(gt_parts)) if j not in taken and iou[i, j] >= MATCH_IOU]
        if free:
            j = max(free, key=lambda j: iou[i, j])
            taken.add(j)
            same = detections[i]["category_id"] == gt_parts[j]["category_id"]
            kinds[i] = "part" if same else "wrong_category"
        elif iou[i].max() >= MATCH_IOU:
            kinds[i] = "duplicate"
        elif iou[i].max() >= FRAGMENT_IOU:
            kinds[i] = "fragment"
    return kinds


def readout(annotations: list[dict[str, Any]], image_ids: list[int], preds: list[dict[str, Any]], score: float):
    """Counts of one run's detections scoring >= `score` by kind, per image, and the parts' recall by size."""
    gt, det = defaultdict(list), defaultdict(list)
    for a in annotations:
        gt[a["image_id"]].append(a)
    for p in preds:
        det[p["image_id"]].append(p)
    counts = dict.fromkeys(KINDS, 0)
    found = []  # (size px, found at IoU >= 0.5 by any detection)
    for image_id in image_ids:
        kept = [d for d in det[image_id] if d["score"] >= score]
        for kind in classify(gt[image_id], kept):
            counts[kind] += 1
        if gt[image_id]:
            best = (
                box_iou([g["bbox"] for g in gt[image_id]], [d["bbox"] for d in det[image_id]]).max(axis=1)
                if det[image_id]
                else np.zeros(len(gt[image_id]))
            )
            found += [(float(np.sqrt(g["bbox"][2] * g["bbox"][3])), bool(b >= MATCH_IOU)) for g, b in zip(gt[image_id], best, strict=True)]  # fmt: skip
    recall = {}
    for lo, hi in SIZE_BINS_PX:
        inside = [ok for s, ok in found if s >= lo and (hi is None or s < hi)]
        recall[f"{lo}-{hi or ''}"] = {"parts": len(inside), "recall": 100.0 * sum(inside) / len(inside) if inside else None}  # fmt: skip
    n = max(len(image_ids), 1)
    return {
        "images": len(image_ids),
        "gt_parts": sum(len(gt[i]) for i in image_ids),
        "score": score,
        "detections": counts,
        "per_image": {k: v / n for k, v in counts.items()},
        "recall_by_size_px": recall,
        "recall": 100.0 * sum(ok for _, ok in found) / len(found) if found else None,
    }


def _spread(values: list[float | None]) -> str:
    v = [x for x in values if x is not None]
    if not v:
        return "-"
    if len(v) == 1:
        return f"{v[0]:.1f}"
    return f"{statistics.mean(v):.1f} ± {statistics.stdev(v):.1f}"


def table(results: dict[str, Any]) -> str:
    runs = list(results["runs"].values())
    first = runs[0]
    lines = [
        f"{first['images']} images, {first['gt_parts']} GT parts; detections scoring >= {first['score']:g}, per image "
        f"(mean ± sd over {len(runs)} runs):",
        "",
        "| " + " | ".join(KINDS) + " | parts' recall (IoU 0.5, any score) |",
        "|" + "---:|" * (len(KINDS) + 1),
        "| "
        + " | ".join(_spread([r["per_image"][k] for r in runs]) for k in KINDS)
        + f" | {_spread([r['recall'] for r in runs])} |",
        "",
        "Recall by part size (sqrt of the box area):",
        "",
        "| " + " | ".join(f"{b} px ({first['recall_by_size_px'][b]['parts']})" for b in first["recall_by_size_px"]) + " |",
        "|" + "---:|" * len(first["recall_by_size_px"]),
        "| " + " | ".join(_spread([r["recall_by_size_px"][b]["recall"] for r in runs]) for b in first["recall_by_size_px"]) + " |",
    ]  # fmt: skip
    return "\n".join(lines) + "\n"


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("runs", nargs="+", type=Path)
    parser.add_argument("--eval-data", type=Path, required=True, help="the data whose test split is read out")
    parser.add_argument("--out", type=Path, required=True)
    parser.add_argument("--score", type=float, default=0.5, help="count the detections scoring at least this")
    parser.add_argument("--device", default="cpu")
    args = parser.parse_args()
    if not 0.0 <= args.score <= 1.0:
        parser.error(f"--score {args.score}: must be in [0, 1]")

    from opdsynth.dataset.reader import annotation_path, read_annotations

    coco = read_annotations(annotation_path(args.eval_data, "test"))
    image_ids = [im["id"] for im in coco["images"]]
    results: dict[str, Any] = {"eval_data": str(args.eval_data), "runs": {}}
    for run in args.runs:
        got = transfer.split_predictions(run, args.eval_data, args.device, 0)
        if got is None:
            raise SystemExit(f"error: {args.eval_data} has no test image")
        r = readout(coco["annotations"], image_ids, got[0], args.score)
        results["runs"][str(run)] = r
        transfer.say(f"{run}: " + ", ".join(f"{k} {v:.2f}" for k, v in r["per_image"].items()) + " per image")
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(results, indent=1) + "\n")
    args.out.with_suffix(".md").write_text(table(results))
    transfer.say(f"wrote {args.out} and {args.out.with_suffix('.md')}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
