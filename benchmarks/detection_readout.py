"""Where PDet goes: one trained run's test-split detections sorted by what each one is. Per image, in score order,
a detection takes the best unmatched GT part it overlaps by box IoU >= 0.5 (as AP matches them); the others are
duplicates (their best part already taken), part fragments (box IoU 0.1-0.5 with a part) or background. The
parts' recall (any detection at IoU >= 0.5, any score) is given by box size, and by object (the PartNet model id
of each part); on a set of single objects also each object's PDet (the evaluator's, on that object's images) and
its detections' kinds per image. Not a test.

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


def box_iou(a: list[list[float]], b: list[list[float]]) -> np.ndarray:
    """IoU of each COCO box [x, y, w, h] of `a` with each of `b`: (len(a), len(b)), pycocotools' box IoU."""
    from pycocotools import mask as mask_utils

    if not a or not b:
        return np.zeros((len(a), len(b)))
    return np.asarray(mask_utils.iou(a, b, [0] * len(b)), dtype=np.float64).reshape(len(a), len(b))


def classify(gt_parts: list[dict[str, Any]], detections: list[dict[str, Any]]) -> list[str]:
    """The kind (KINDS) of each of one image's detections, in their order: matched by score as AP matches them
    (the evaluator's `greedy_match`, on boxes and across categories)."""
    from opdsynth.learn.evaluation.metrics import greedy_match

    kinds = ["background"] * len(detections)
    if not detections or not gt_parts:
        return kinds
    order = np.argsort([-d["score"] for d in detections], kind="mergesort")
    iou = box_iou([detections[i]["bbox"] for i in order], [g["bbox"] for g in gt_parts])
    for row, (i, j) in enumerate(zip(order, greedy_match(iou, MATCH_IOU), strict=True)):
        if j >= 0:
            kinds[i] = "part" if detections[i]["category_id"] == gt_parts[j]["category_id"] else "wrong_category"
        elif iou[row].max() >= MATCH_IOU:
            kinds[i] = "duplicate"
        elif iou[row].max() >= FRAGMENT_IOU:
            kinds[i] = "fragment"
    return kinds


def by_image(records: list[dict[str, Any]]) -> defaultdict[int, list[dict[str, Any]]]:
    """GT parts or detections grouped by their `image_id`."""
    grouped = defaultdict(list)
    for r in records:
        grouped[r["image_id"]].append(r)
    return grouped


def parts_found(parts: list[dict[str, Any]], detections: list[dict[str, Any]]) -> list[bool]:
    """For each of one image's GT parts: whether any detection (any score) overlaps it by box IoU >= 0.5."""
    if not parts or not detections:
        return [False] * len(parts)
    best = box_iou([g["bbox"] for g in parts], [d["bbox"] for d in detections]).max(axis=1)
    return [bool(b >= MATCH_IOU) for b in best]


def kind_counts(gt: dict[int, list], det: dict[int, list], image_ids: list[int], score: float) -> dict[str, int]:
    """How many of the detections scoring >= `score` on `image_ids` are of each kind (KINDS)."""
    counts = dict.fromkeys(KINDS, 0)
    for image_id in image_ids:
        for kind in classify(gt[image_id], [d for d in det[image_id] if d["score"] >= score]):
            counts[kind] += 1
    return counts


def readout(annotations: list[dict[str, Any]], image_ids: list[int], preds: list[dict[str, Any]], score: float):
    """Counts of one run's detections scoring >= `score` by kind, per image, and the parts' recall by size."""
    gt, det = by_image(annotations), by_image(preds)
    counts = kind_counts(gt, det, image_ids, score)
    found = []  # (size px, found at IoU >= 0.5 by any detection)
    for image_id in image_ids:
        found += [(float(np.sqrt(g["bbox"][2] * g["bbox"][3])), ok) for g, ok in zip(gt[image_id], parts_found(gt[image_id], det[image_id]), strict=True)]  # fmt: skip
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


def by_object(
    coco: dict[str, Any], preds: list[dict[str, Any]], score: float, gt=None
) -> dict[str, dict[str, Any]]:
    """Per PartNet model id (a part's `model_id` in a scene, its image's `opdsynth.model_id` otherwise): its GT
    parts and their recall (any detection at box IoU >= 0.5, any score). Where every image shows one object and `gt`
    (the split's GroundTruth) is given, also the object's images, its PDet (the evaluator on those images alone) and
    its detections scoring >= `score` by kind, per image."""
    from opdsynth.learn.evaluation.evaluator import EvalConfig, evaluate_predictions

    image_model = {im["id"]: (im.get("opdsynth") or {}).get("model_id") for im in coco["images"]}
    single = bool(image_model) and all(m is not None for m in image_model.values())
    gt_by_image, det = by_image(coco["annotations"]), by_image(preds)
    rows: dict[str, dict[str, Any]] = {}

    def row(model_id: Any, label: str | None) -> dict[str, Any]:
        return rows.setdefault(str(model_id), {"label": label, "gt_parts": 0, "found": 0, "images": []})

    labels = {im["id"]: im.get("label") for im in coco["images"]}
    in_rooms = {  # a room's objects' categories (its images' label is "Scene")
        o["model_id"]: o["category"]
        for im in coco["images"]
        for o in ((im.get("opdsynth") or {}).get("scene") or {}).get("objects", [])
    }
    for image_id, parts in gt_by_image.items():
        for g, ok in zip(parts, parts_found(parts, det[image_id]), strict=True):
            model_id = g.get("model_id", image_model.get(image_id))
            r = row(model_id, labels[image_id] if single else in_rooms.get(model_id))
            r["gt_parts"] += 1
            r["found"] += int(ok)
    if single:
        for image_id, model_id in image_model.items():
            row(model_id, labels[image_id])["images"].append(image_id)
    out = {}
    for model_id, r in rows.items():
        o = {"label": r["label"], "gt_parts": r["gt_parts"], "recall": 100.0 * r["found"] / r["gt_parts"] if r["gt_parts"] else None}  # fmt: skip
        if single and gt is not None:
            ids = r["images"]
            counts = kind_counts(gt_by_image, det, ids, score)
            mine = [p for i in ids for p in det[i]]
            o |= {
                "images": len(ids),
                "PDet": evaluate_predictions(gt.subset(ids), mine, EvalConfig(coco_metrics=False))["PDet"],
                "per_image": {k: v / max(len(ids), 1) for k, v in counts.items()},
            }
        out[model_id] = o
    return out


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
    objects = first.get("by_object") or {}
    single = any("PDet" in o for o in objects.values())

    def mean_of(model_id: str, key: str, kind: str | None = None) -> float | None:
        v = [
            (r["by_object"][model_id][key] if kind is None else r["by_object"][model_id][key][kind]) for r in runs
        ]
        v = [x for x in v if x is not None]
        return statistics.mean(v) if v else None

    order = sorted(objects, key=lambda m: (mean_of(m, "PDet" if single else "recall") or 0.0, m))
    lines += ["", "By object (the mean over the runs; fewest found first):", ""]
    if single:
        lines += [
            "| object | category | images | GT parts | PDet | recall | "
            + " | ".join(f"{k} / image" for k in ("part", "fragment", "background"))
            + " |",  # fmt: skip
            "|---|---|" + "---:|" * 7,
        ]
        for m in order:
            o = objects[m]
            cells = [_spread([mean_of(m, "PDet")]), _spread([mean_of(m, "recall")])]
            cells += [f"{mean_of(m, 'per_image', k):.2f}" for k in ("part", "fragment", "background")]
            lines.append(f"| {m} | {o['label']} | {o['images']} | {o['gt_parts']} | " + " | ".join(cells) + " |")
    else:
        lines += ["| object | category | GT parts | recall |", "|---|---|---:|---:|"]
        lines += [f"| {m} | {objects[m]['label']} | {objects[m]['gt_parts']} | {_spread([mean_of(m, 'recall')])} |" for m in order]  # fmt: skip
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
    from opdsynth.learn.evaluation.ground_truth import GroundTruth

    coco = read_annotations(annotation_path(args.eval_data, "test"))
    gt = GroundTruth.from_dir(args.eval_data, "test")
    image_ids = [im["id"] for im in coco["images"]]
    results: dict[str, Any] = {"eval_data": str(args.eval_data), "runs": {}}
    for run in args.runs:
        got = transfer.split_predictions(run, args.eval_data, args.device, 0)
        if got is None:
            raise SystemExit(f"error: {args.eval_data} has no test image")
        r = readout(coco["annotations"], image_ids, got[0], args.score)
        r["by_object"] = by_object(coco, got[0], args.score, gt)
        results["runs"][str(run)] = r
        transfer.say(f"{run}: " + ", ".join(f"{k} {v:.2f}" for k, v in r["per_image"].items()) + " per image")
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(results, indent=1) + "\n")
    args.out.with_suffix(".md").write_text(table(results))
    transfer.say(f"wrote {args.out} and {args.out.with_suffix('.md')}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
