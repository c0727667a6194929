"""Test-time NMS IoU, chosen on a validation split: each run's checkpoint predicts the --select-data split (valid
by default) and the test split of every --eval set once per IoU of --iou (`opdsynth evaluate --nms-iou`: a
lower-scoring detection of a category that overlaps a kept one by more than the IoU is dropped; OPD's 0.5), and
each is scored with MostFreq beside it (on the same detections). The IoU chosen is the one with the best mean
PDet on the selection split over the runs; the evaluation sets are only reported. Not a test.

    python benchmarks/nms_trial.py out/transfer/runs/own out/transfer/runs/own_seed1 out/transfer/runs/own_seed2 \
        --select-data out/transfer/data_own --eval out/transfer/data_real --out out/readout/nms_own.json

Writes the JSON and a table beside it (`.md`): per IoU, the mean ± sd (min-max) over the runs.
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import time
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parent))

import transfer  # noqa: E402  (say, _spread)

METRICS = ("PDet", "PDet+MA")


def score_split(model, data: Path, split: str, train_gt, device, max_images: int | None = None) -> dict[str, Any]:
    """One model's predictions on `split` of `data` (all of it, or a subset of `max_images` seeded by 0), scored,
    with MostFreq's +MA on the same detections."""

    from opdsynth.learn.data import OpdDataset
    from opdsynth.learn.evaluation.baselines import run_baseline
    from opdsynth.learn.evaluation.evaluator import EvalConfig, evaluate_predictions
    from opdsynth.learn.evaluation.ground_truth import GroundTruth
    from opdsynth.learn.predict import predict_dataset

    gt = GroundTruth.from_dir(data, split)
    dataset = OpdDataset(data, split, model.config.input)
    indices = transfer.seeded_subset(len(dataset), max_images, 0)
    if indices is not None:
        gt = gt.subset(dataset.image_ids[i] for i in indices)
    tic = time.perf_counter()
    preds = predict_dataset(model, dataset, device, indices=indices)
    seconds = time.perf_counter() - tic
    config = EvalConfig(coco_metrics=False)
    own = evaluate_predictions(gt, preds, config)
    most = evaluate_predictions(gt, run_baseline("mostfreq", preds, gt, train_gt), config)
    return {
        "images": len(gt.image_ids),
        "detections": len(preds),
        "predict_seconds": seconds,
        **{m: own[m] for m in METRICS},
        "MostFreq PDet+MA": most["PDet+MA"],
    }


def chosen_iou(results: dict[str, Any], select: str) -> float:
    """The IoU whose mean PDet on the selection split over the runs is the highest (the lower IoU on a tie)."""
    ious = sorted({float(i) for r in results["runs"].values() for i in r})
    return max(
        ious, key=lambda i: (statistics.mean(r[str(i)][select]["PDet"] for r in results["runs"].values()), -i)
    )


def table(results: dict[str, Any]) -> str:
    runs = list(results["runs"].values())
    sets = list(runs[0][next(iter(runs[0]))])
    select, chosen = sets[0], results["chosen_iou"]
    head = [f"{s}: PDet" if i == 0 else f"{s}: PDet | +MA (MostFreq)" for i, s in enumerate(sets)]
    lines = [
        f"Test-time NMS IoU over {len(runs)} runs, mean ± sd (min-max); chosen on {select} (its best mean PDet): "
        f"**{chosen:g}**.",
        "",
        "| NMS IoU | " + " | ".join(head) + " |",
        "|---:|" + "---:|" * (1 + 2 * (len(sets) - 1)),
    ]
    for iou in sorted(runs[0], key=float):
        cells = []
        for i, s in enumerate(sets):
            cells.append(transfer._spread([r[iou][s]["PDet"] for r in runs]))
            if i:
                ma = statistics.mean(r[iou][s]["PDet+MA"] for r in runs)
                mf = statistics.mean(r[iou][s]["MostFreq PDet+MA"] for r in runs)
                cells.append(f"{ma:.1f} ({mf:.1f})")
        mark = " (chosen)" if float(iou) == chosen else ""
        lines.append(f"| {float(iou):g}{mark} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("runs", nargs="+", type=Path, help="run folders (or checkpoint.pt files)")
    parser.add_argument("--select-data", type=Path, required=True, help="the data whose --select-split chooses")
    parser.add_argument("--select-split", default="valid", choices=("train", "valid", "test"))
    parser.add_argument("--select-images", type=int, default=None, help="a seeded subset of the selection split")
    parser.add_argument("--eval", type=Path, action="append", default=[], help="a set whose test split is scored")
    parser.add_argument("--train-data", type=Path, default=None, help="MostFreq's training split (default: --select-data's)")  # fmt: skip
    parser.add_argument("--iou", default="0.3,0.4,0.5", help="comma-separated NMS IoUs in (0, 1]")
    parser.add_argument("--out", type=Path, required=True)
    parser.add_argument("--device", default="cpu")
    args = parser.parse_args()
    try:
        ious = sorted({float(t) for t in args.iou.split(",")})
    except ValueError:
        parser.error(f"--iou {args.iou!r}: expected comma-separated numbers")
    if not all(0.0 < i <= 1.0 for i in ious):
        parser.error(f"--iou {args.iou!r}: each must be in (0, 1]")
    if args.select_images is not None and args.select_images < 1:
        parser.error(f"--select-images {args.select_images}: need 1 or more")

    from opdsynth.learn.evaluation.ground_truth import GroundTruth
    from opdsynth.learn.model.opdrcnn import model_from_checkpoint, read_checkpoint, resolve_device

    device = resolve_device(args.device)
    train_gt = GroundTruth.from_dir(args.train_data or args.select_data, "train")
    sets = [
        (f"{args.select_data.name} {args.select_split}", args.select_data, args.select_split, args.select_images)
    ]
    sets += [(f"{d.name} test", d, "test", None) for d in args.eval]
    if len({name for name, *_ in sets}) != len(sets):
        parser.error("--select-data and --eval name the same set twice")
    results: dict[str, Any] = {"select": sets[0][0], "sets": {n: str(d) for n, d, *_ in sets}, "runs": {}}
    for run in args.runs:
        ckpt = read_checkpoint(run)
        per_iou = {}
        for iou in ious:
            model = model_from_checkpoint(ckpt, device, iou)
            per_iou[str(iou)] = {
                name: score_split(model, d, split, train_gt, device, n) for name, d, split, n in sets
            }
            transfer.say(f"{run} NMS {iou:g}: " + ", ".join(f"{n} PDet {r['PDet']:.1f}" for n, r in per_iou[str(iou)].items()))  # fmt: skip
        results["runs"][str(run)] = per_iou
    results["chosen_iou"] = chosen_iou(results, sets[0][0])
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(results, indent=1) + "\n")
    args.out.with_suffix(".md").write_text(table(results))
    transfer.say(f"chosen NMS IoU {results['chosen_iou']:g}; wrote {args.out} and {args.out.with_suffix('.md')}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
