"""Where OpdRcnn-O's motion accuracy goes: one trained run's predictions read out with the predicted camera pose
as written, its rotation block made a rotation (the nearest one, SVD), the object-frame axis snapped to the
nearest object axis, and the GT pose (a diagnostic: what the motion head reaches if the pose were right).
MostFreq is scored on the same detections with the same pose variants beside each. Two oracle rows: each
matched detection given its GT part's motion in the object frame, mapped to the camera by the predicted pose
(`oracle`: what a motion head that is right in the object frame reaches with that pose; a model's own axis can
score above it where its errors undo the pose's) or by the GT pose (`oracle_gt_pose`: every matched detection
right, +MA = PDet: the bound of any motion on these detections). Not a test.

    python benchmarks/motion_readout.py out/transfer/runs/own out/transfer/runs/own_seed1 \
        --train-data out/transfer/data_own --eval-data out/transfer/data_real --out out/readout/own.json

Each run's test-split predictions are those `transfer.split_predictions` keeps in the run folder
(`predictions_<eval folder>.json`, reused while the checkpoint is unchanged).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parent))

import transfer  # noqa: E402  (METRICS, say)

VARIANTS = ("as_written", "rotation", "snap", "rotation_snap", "gt_pose", "gt_pose_snap")
VARIANTS += ("oracle", "oracle_gt_pose")  # the GT part's motion on the same detections, by each pose
# the pose refined by the depth (pose_refine.refine_split_records), then the axis snapped too: the cpu preset's
# test-time motion since 2026-12-25 (what transfer.py scores)
VARIANTS += ("refined", "refined_snap")
OBJECT_VARIANTS = ("as_written", "refined_snap", "gt_pose", "gt_pose_snap")  # the model's rows per object
POSES = ("as_written", "rotation", "refined", "gt_pose")  # MostFreq's pose variants


def matched_annotations(preds: list[dict[str, Any]], gt, config) -> dict[int, dict[str, Any]]:
    """The GT annotation each detection is matched to as PDet matches it (per image and category, by score, mask
    IoU >= the threshold), keyed by the detection's index in `preds`; unmatched detections are absent."""
    from opdsynth.learn.evaluation.evaluator import match_predictions

    m = match_predictions(gt, preds, lambda a: a["category_id"], lambda d: d["category_id"], config)
    return {int(i): gt.coco.anns[int(a)] for i, a in zip(m.det_index, m.gt_ann_id, strict=True) if a >= 0}


def readout(
    preds: list[dict[str, Any]], gt, variant: str, matched: dict[int, dict[str, Any]] | None = None
) -> list[dict[str, Any]]:
    """Predictions with their motion mapped back to the object frame by the pose they were written with, then to
    the camera by the variant's pose (and snapped first for the *_snap variants); `extrinsic` set to that pose.
    The oracle variants take a matched detection's motion from its GT part (`matched`: matched_annotations)."""
    import numpy as np

    from opdsynth.dataset.reader import extrinsic_matrix, motion_cam
    from opdsynth.dataset.records import col_major, matrix4_from_col_major
    from opdsynth.learn.evaluation.metrics import nearest_rotation
    from opdsynth.learn.predict import snap_to_object_axis

    if variant.startswith("oracle") and matched is None:
        raise ValueError(f"readout variant {variant!r} needs the detections' matched annotations")
    out = []
    for index, p in enumerate(preds):
        t_pred = matrix4_from_col_major(p["extrinsic"], "a prediction's extrinsic")
        a, t = t_pred[:3, :3], t_pred[:3, 3]
        axis_w = a @ np.asarray(p["motion"]["axis"])
        origin_w = a @ np.asarray(p["motion"]["origin"]) + t
        motion_type = p["motion"]["type"]
        ann = matched.get(index) if variant.startswith("oracle") else None
        if ann is not None:  # the GT part's motion, camera frame -> object frame by the GT pose
            t_gt = extrinsic_matrix(gt.coco.imgs[p["image_id"]])
            axis_gt, origin_gt = (np.asarray(v, dtype=np.float64) for v in motion_cam(ann["motion"]))
            axis_w = t_gt[:3, :3] @ axis_gt
            origin_w = t_gt[:3, :3] @ origin_gt + t_gt[:3, 3]
            motion_type = ann["motion"]["type"]
        if variant.endswith("snap"):
            axis_w = snap_to_object_axis(axis_w)
        if variant.startswith("gt_pose") or variant == "oracle_gt_pose":
            pose = extrinsic_matrix(gt.coco.imgs[p["image_id"]])
        elif variant.startswith("rotation"):
            pose = t_pred.copy()
            pose[:3, :3] = nearest_rotation(a)
        else:
            pose = t_pred
        inv = np.linalg.pinv(pose[:3, :3])
        axis_c = inv @ axis_w
        origin_c = inv @ (origin_w - pose[:3, 3])
        motion = dict(
            p["motion"],
            type=motion_type,
            axis=(axis_c / max(np.linalg.norm(axis_c), 1e-12)).tolist(),
            origin=origin_c.tolist(),
        )
        out.append(dict(p, motion=motion, extrinsic=col_major(pose)))
    return out


def pose_errors(preds: list[dict[str, Any]], gt) -> dict[str, Any]:
    """The predicted camera pose against the GT one (`transfer.extrinsic_errors`), as the pose table reads it:
    median rotation, azimuth, elevation and roll errors (degrees), the % of images within 10 degrees and the median
    translation error (m)."""
    e = transfer.extrinsic_errors(preds, gt)
    if e is None:
        return {"images": 0}
    return {
        "images": e["images"],
        "rotation_deg": e["rotation_deg_median"],
        "azimuth_deg": e["azimuth_deg_median"],
        "elevation_deg": e["elevation_deg_median"],
        "roll_deg": e["roll_deg_median"],
        "within_10_deg": 100.0 * e["rotation_within_10deg"],
        "translation_m": e["centre_m_median"],
    }


def train_motions(train_gt) -> dict[str, dict[str, int]]:
    """Per part category of the training split: annotations by motion type and object axis (the largest
    component of `axis_obj`), e.g. `{"door": {"rotation z": 2616, ...}}`: what MostFreq picks its mode from."""
    from collections import Counter

    import numpy as np

    from opdsynth.dataset.records import CATEGORY_NAMES

    counts: dict[str, Counter] = {}
    for ann in train_gt.coco.anns.values():
        m = ann["motion"]
        axis = "xyz"[int(np.argmax(np.abs(np.asarray(m["axis_obj"], dtype=np.float64))))]
        counts.setdefault(CATEGORY_NAMES.get(ann["category_id"], str(ann["category_id"])), Counter())[
            f"{m['type']} {axis}"
        ] += 1
    return {c: dict(n.most_common()) for c, n in sorted(counts.items())}


def by_object(gt, preds: list[dict[str, Any]], config) -> dict[str, dict[str, Any]]:
    """Per test object and part category (`MODEL/category`): the GT parts, the matched detections (mask IoU >=
    0.5, as PDet) and the percentage of those with the right motion type and the axis within the threshold (+MA
    counts, before the AP)."""
    from opdsynth.dataset.records import CATEGORY_NAMES
    from opdsynth.learn.evaluation.evaluator import match_predictions

    model_of = {i: int(gt.coco.imgs[i].get("opdsynth", {}).get("model_id") or -1) for i in gt.image_ids}

    def group(record):  # one group per (object, category): matching stays within it, as within a category
        return model_of[record["image_id"]] * 100 + int(record["category_id"])

    m = match_predictions(gt, preds, group, group, config)
    out = {}
    for g in sorted(g for g, n in m.num_gt.items() if n):  # detections of a category the object lacks: none
        hit = m.matched & (m.group == g)
        n = int(hit.sum())
        out[f"{g // 100}/{CATEGORY_NAMES.get(g % 100, g % 100)}"] = {
            "gt": m.num_gt[g],
            "matched": n,
            "type_axis_ok": float(100.0 * (hit & m.type_ok & m.axis_ok).sum() / n) if n else None,  # percent
        }
    return out


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("runs", nargs="+", type=Path)
    parser.add_argument(
        "--train-data", type=Path, required=True, help="the runs' training data (MostFreq's statistics)"
    )
    parser.add_argument("--eval-data", type=Path, required=True)
    parser.add_argument("--out", type=Path, required=True)
    parser.add_argument("--device", default="cpu")
    args = parser.parse_args()

    from opdsynth.learn.evaluation.baselines import mostfreq, motion_statistics
    from opdsynth.learn.evaluation.evaluator import EvalConfig, evaluate_predictions
    from opdsynth.learn.evaluation.ground_truth import GroundTruth
    from opdsynth.learn.pose_refine import refine_split_records

    gt = GroundTruth.from_dir(args.eval_data, "test")
    train_gt = GroundTruth.from_dir(args.train_data, "train")
    config = EvalConfig(coco_metrics=False)
    stats = motion_statistics(train_gt)  # MostFreq's modes, for every run and pose
    results: dict[str, Any] = {
        "eval_data": str(args.eval_data),
        "train_data": str(args.train_data),
        "train_motions": train_motions(train_gt),
        "runs": {},
    }
    for run in args.runs:
        kept = transfer.split_predictions(run, args.eval_data, args.device, 0, None, transfer.RAW_MOTION)
        preds = kept[0]  # kept beside the run, as the model writes them
        if not preds or preds[0].get("extrinsic") is None:
            raise SystemExit(f"error: {run}: predictions carry no extrinsic (an OpdRcnn-O run is needed)")
        matched = matched_annotations(preds, gt, config)
        read = {v: readout(preds, gt, v, matched) for v in VARIANTS if not v.startswith("refined")}
        refined = refine_split_records(preds, args.eval_data, "test")
        read |= {"refined": readout(refined, gt, "as_written"), "refined_snap": readout(refined, gt, "snap")}
        base = {v: mostfreq(read[v], gt, stats) for v in POSES}  # MostFreq on the same detections and pose
        rows = {f"model/{v}": evaluate_predictions(gt, read[v], config) for v in VARIANTS}
        rows |= {f"MostFreq/{v}": evaluate_predictions(gt, base[v], config) for v in POSES}
        rows = {k: {m: r[m] for m in transfer.METRICS} for k, r in rows.items()}
        results["runs"][str(run)] = rows
        results.setdefault("pose", {})[str(run)] = pose_errors(preds, gt)
        results.setdefault("pose_refined", {})[str(run)] = pose_errors(refined, gt)
        results.setdefault("by_object", {})[str(run)] = {
            **{f"model/{v}": by_object(gt, read[v], config) for v in OBJECT_VARIANTS},
            **{f"MostFreq/{v}": by_object(gt, base[v], config) for v in ("as_written", "refined", "gt_pose")},
        }
        transfer.say(f"{run}: " + ", ".join(f"{k} +MA {v['PDet+MA']:.1f}" for k, v in rows.items()))
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(results, indent=1) + "\n")
    md = args.out.with_suffix(".md")
    md.write_text(markdown(results))
    transfer.say(f"wrote {args.out} and {md}")
    return 0


def markdown(results: dict[str, Any]) -> str:
    """The readout's tables and the training split's motions, from its results JSON."""
    motions = "; ".join(
        f"{c}: " + ", ".join(f"{k} {n}" for k, n in counts.items())
        for c, counts in results["train_motions"].items()
    )
    return (
        readout_table(results)
        + "\n"
        + object_table(results)
        + "\n"
        + pose_table(results)
        + f"\nThe training split's motions (annotations by type and object axis; MostFreq takes each mode): {motions}\n"
    )


ROW_TEXT = {
    "as_written": "the predicted pose as written (the benchmark's number)",
    "rotation": "its rotation block made the nearest rotation",
    "snap": "the object-frame axis snapped to the nearest object axis",
    "rotation_snap": "both",
    "gt_pose": "the GT pose (diagnostic)",
    "gt_pose_snap": "the GT pose, the axis snapped (diagnostic)",
    "oracle": "oracle: the GT part's object-frame motion, mapped by the predicted pose",
    "oracle_gt_pose": "oracle: the GT part's motion and the GT pose (every matched detection right)",
    "refined": "the pose refined by the depth",
    "refined_snap": "the pose refined by the depth, the axis snapped (the cpu preset's)",
}


def readout_table(results: dict[str, Any]) -> str:
    """Mean ± sd (min-max) over the runs of each row: PDet, +MA, +MAO."""
    runs = list(results["runs"].values())
    lines = [
        f"{len(runs)} runs ({', '.join(results['runs'])}), test split of {results['eval_data']}",
        "",
        "| method | motion read out with | PDet | +MA | +MAO |",
        "|---|---|---:|---:|---:|",
    ]
    for name in runs[0]:
        method, variant = name.split("/")
        cells = [transfer._spread([r[name][m] for r in runs]) for m in ("PDet", "PDet+MA", "PDet+MAO")]
        lines.append(
            f"| {'OpdRcnn-O' if method == 'model' else method} | {ROW_TEXT[variant]} | " + " | ".join(cells) + " |"
        )
    return "\n".join(lines) + "\n"


def pose_table(results: dict[str, Any]) -> str:
    """Per run: the predicted camera pose's errors (medians over the test images with a detection)."""
    lines = [
        "The predicted camera pose per run (medians over the test images with a detection; azimuth, elevation and"
        " roll of the nearest rotation against the GT's, in the renderer's convention):",
        "",
        "| run | images | rotation (deg) | azimuth | elevation | roll | within 10 deg (%) | translation (m) |",
        "|---|---:|---:|---:|---:|---:|---:|---:|",
    ]
    keys = ("rotation_deg", "azimuth_deg", "elevation_deg", "roll_deg", "within_10_deg")
    for kind, label in (("pose", "predicted"), ("pose_refined", "refined by the depth")):
        for run, e in results.get(kind, {}).items():
            if not e["images"]:
                lines.append(f"| {run}, {label} | 0 | - | - | - | - | - | - |")
                continue
            cells = [f"{e[k]:.1f}" for k in keys]
            lines.append(
                f"| {run}, {label} | {e['images']} | " + " | ".join(cells) + f" | {e['translation_m']:.2f} |"
            )
    return "\n".join(lines) + "\n"


def object_table(results: dict[str, Any]) -> str:
    """Per test object: matched detections and the share with the right type and axis, mean ± sd over runs."""
    runs = list(results["by_object"].values())
    keys = list(runs[0]["model/as_written"])
    rows = list(runs[0])
    lines = [
        "Per test object and category: GT parts, matched detections and, of those, the % with the right type"
        " and the axis within 10 degrees (mean ± sd (min-max) over the runs)",
        "",
        "| method | motion read out with | " + " | ".join(keys) + " |",
        "|---|---|" + "---:|" * len(keys),
        "| GT parts / matched | | "
        + " | ".join(
            f"{runs[0]['model/as_written'][k]['gt']} / "
            + transfer._spread([r["model/as_written"][k]["matched"] for r in runs])
            for k in keys
        )
        + " |",
    ]
    for name in rows:
        method, variant = name.split("/")
        cells = []
        for k in keys:
            values = [r[name][k]["type_axis_ok"] for r in runs if r[name][k]["type_axis_ok"] is not None]
            cells.append(transfer._spread(values) if values else "-")
        lines.append(
            f"| {'OpdRcnn-O' if method == 'model' else method} | {ROW_TEXT[variant]} | " + " | ".join(cells) + " |"
        )
    return "\n".join(lines) + "\n"


if __name__ == "__main__":
    raise SystemExit(main())
