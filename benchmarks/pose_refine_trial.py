"""OpdRcnn-O's test-time pose refinement from depth (opdsynth/learn/pose_refine.py), chosen on one set and
reported on others: each run's kept test-split predictions (as the model writes them, `transfer.split_predictions`)
are read out as written, with the axes snapped to object axes only, with the pose refined only, and refined then
snapped at every (gate, prior weight) of the grid; each with MostFreq on the same detections and pose. The grid
point chosen is the one with the best mean +MA over the runs on `--select-data`; the `--eval` sets are only
reported. Not a test.

    python benchmarks/pose_refine_trial.py out/transfer5k/runs/own out/transfer5k/runs/own_seed1 \
        out/transfer5k/runs/own_seed2 --train-data out/transfer/data_own --select-data out/transfer/data_own \
        --eval out/transfer/data_real --out out/readout/pose_refine.json

With `--flip keep,mean` each refined-and-snapped grid point is also read after the test-time flip
(`opdsynth/learn/tta.py`: the predictions on each image's mirror, kept beside the run by
`transfer.split_predictions(mirror=True)` as `predictions_<set>_mirror.json`, fused with the image's own before
the refinement; `keep` the image's scores, `mean` the two readings'), and the snapped axes with the flip alone;
the choice is among all refined-and-snapped variants.

Writes the JSON and a table beside it (`.md`): per variant and set, mean ± sd (min-max) over the runs of the
model's +MA, MostFreq's and the lead.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parent))

import transfer  # noqa: E402  (split_predictions, extrinsic_errors, RAW_MOTION, say, _spread)


def floats(text: str) -> list[float]:
    return [float(t) for t in text.split(",") if t.strip()]


def variants(gates: list[float], priors: list[float], flips: list[str] = ()) -> dict[str, tuple[Any, bool, Any]]:
    """name -> (PoseRefineConfig or None for no refinement, snap, FlipFuseConfig or None for no flip)."""
    from opdsynth.learn.pose_refine import PoseRefineConfig
    from opdsynth.learn.tta import FlipFuseConfig

    out: dict[str, tuple[Any, bool, Any]] = {"as written": (None, False, None), "snapped": (None, True, None)}
    base = PoseRefineConfig()
    out["refined (default)"] = (base, False, None)
    for score in flips:
        out[f"flip ({score}), snapped"] = (None, True, FlipFuseConfig(score=score))
    for gate in gates:
        for prior in priors:
            config = dataclasses.replace(base, gate_deg=gate, prior_weight=prior)
            out[f"refined, snapped: gate {gate:g}, prior {prior:g}"] = (config, True, None)
            for score in flips:
                name = f"flip ({score}), refined, snapped: gate {gate:g}, prior {prior:g}"
                out[name] = (config, True, FlipFuseConfig(score=score))
                if score != "keep":
                    name = f"flip ({score}, scores only), refined, snapped: gate {gate:g}, prior {prior:g}"
                    out[name] = (config, True, FlipFuseConfig(score=score, motion=False))
    return out


def score(run: Path, data: Path, train_gt, table: dict[str, tuple[Any, bool, Any]]) -> dict[str, dict[str, float]]:
    """Each variant's +MA, MostFreq's and PDet on one run's test-split predictions of `data`."""
    from opdsynth.learn.evaluation.baselines import run_baseline
    from opdsynth.learn.evaluation.evaluator import EvalConfig, evaluate_predictions
    from opdsynth.learn.pose_refine import refine_split_records
    from opdsynth.learn.predict import snap_axes
    from opdsynth.learn.tta import fuse_flip_split

    preds, gt = transfer.split_predictions(run, data, "cpu", 0, None, transfer.RAW_MOTION)[:2]
    config = EvalConfig(coco_metrics=False)
    fused: dict[Any, list[dict[str, Any]]] = {None: preds}
    refined: dict[Any, list[dict[str, Any]]] = {}
    mirrored: list[dict[str, Any]] | None = None  # read once, where a variant flips
    rows = {}
    for name, (refine, snap, flip) in table.items():
        if flip not in fused:
            if mirrored is None:
                mirrored = transfer.split_predictions(run, data, "cpu", 0, None, transfer.RAW_MOTION, mirror=True)[
                    0
                ]
            fused[flip] = fuse_flip_split(preds, mirrored, flip)
        records = fused[flip]
        if refine is not None:
            if (refine, flip) not in refined:
                refined[refine, flip] = refine_split_records(records, data, "test", refine)
            records = refined[refine, flip]
        if snap:
            records = snap_axes(records)
        own = evaluate_predictions(gt, records, config)
        most = evaluate_predictions(gt, run_baseline("mostfreq", records, gt, train_gt), config)
        rows[name] = {"PDet": own["PDet"], "PDet+MA": own["PDet+MA"], "MostFreq PDet+MA": most["PDet+MA"]}
        rows[name]["lead"] = rows[name]["PDet+MA"] - rows[name]["MostFreq PDet+MA"]
        pose = transfer.extrinsic_errors(records, gt) or {}
        within = pose.get("rotation_within_10deg")
        rows[name] |= {"pose_deg": pose.get("rotation_deg_median"), "pose_within_10": within and 100.0 * within}
    return rows


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("runs", nargs="+", type=Path)
    parser.add_argument("--train-data", type=Path, required=True, help="the runs' training data (MostFreq's)")
    parser.add_argument("--select-data", type=Path, required=True, help="its test split chooses the grid point")
    parser.add_argument("--eval", type=Path, action="append", default=[], help="a set only reported")
    parser.add_argument("--gate", type=floats, default=[15.0, 20.0, 30.0], help="gates (deg), comma-separated")
    parser.add_argument("--prior", type=floats, default=[0.02, 0.1, 0.5], help="prior weights, comma-separated")
    parser.add_argument("--flip", default="", help="test-time flip scores to add (keep,mean), comma-separated")
    parser.add_argument("--out", type=Path, required=True)
    args = parser.parse_args()

    from opdsynth.learn.evaluation.ground_truth import GroundTruth

    train_gt = GroundTruth.from_dir(args.train_data, "train")
    table = variants(args.gate, args.prior, [f for f in args.flip.split(",") if f])
    sets = {"select": args.select_data, **{f"eval {Path(e).name}": e for e in args.eval}}
    by_run: dict[str, dict[str, Any]] = {}
    for run in args.runs:
        by_run[str(run)] = {name: score(run, data, train_gt, table) for name, data in sets.items()}
        transfer.say(f"{run}: scored {len(table)} variants on {len(sets)} sets")
    grid = [name for name, (refine, snap, _) in table.items() if refine is not None and snap]
    mean_select = {n: sum(r["select"][n]["PDet+MA"] for r in by_run.values()) / len(by_run) for n in grid}
    chosen = max(grid, key=lambda n: mean_select[n])
    results = {
        "runs": [str(r) for r in args.runs],
        "train_data": str(args.train_data),
        "sets": {k: str(v) for k, v in sets.items()},
        "chosen": chosen,
        "by_run": by_run,
    }
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(results, indent=1) + "\n")
    md = args.out.with_suffix(".md")
    md.write_text(markdown(results, table))
    transfer.say(f"chosen on {args.select_data}'s test split: {chosen}; wrote {args.out} and {md}")
    return 0


def markdown(results: dict[str, Any], table: dict[str, tuple[Any, bool, Any]]) -> str:
    runs = list(results["by_run"].values())
    lines = [
        f"{len(runs)} runs ({', '.join(results['runs'])}); MostFreq from {results['train_data']}; chosen on the "
        f"select set's test split ({results['sets']['select']}): **{results['chosen']}**",
        "",
        "| variant | set | PDet | +MA | MostFreq +MA | lead | pose err (deg, median) | poses within 10 deg (%) |",
        "|---|---|---:|---:|---:|---:|---:|---:|",
    ]
    for name in table:
        for s in results["sets"]:
            cells = [
                transfer._spread([r[s][name][m] for r in runs]) for m in ("PDet", "PDet+MA", "MostFreq PDet+MA")
            ]
            cells += [
                transfer._spread([r[s][name][m] for r in runs]) for m in ("lead", "pose_deg", "pose_within_10")
            ]
            mark = "**" if name == results["chosen"] else ""
            lines.append(f"| {mark}{name}{mark} | {s} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


if __name__ == "__main__":
    raise SystemExit(main())
