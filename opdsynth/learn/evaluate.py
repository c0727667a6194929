"""`opdsynth evaluate` as a library call: predictions from a checkpoint or a file (or the GT detections
for a baseline), optionally with their motion replaced by a baseline, then all metrics."""

from __future__ import annotations

import json
from collections.abc import Callable
from pathlib import Path
from typing import Any

from opdsynth.dataset.reader import load_predictions
from opdsynth.learn.configs import EvaluateConfig
from opdsynth.learn.evaluation.baselines import BASELINES, gt_detections, run_baseline
from opdsynth.learn.evaluation.evaluator import evaluate_predictions
from opdsynth.learn.evaluation.ground_truth import GroundTruth


def run_evaluation(config: EvaluateConfig, progress: Callable[[int, int], None] | None = None) -> dict[str, Any]:
    if config.checkpoint is not None and config.predictions is not None:
        raise ValueError("give either a checkpoint or a prediction file, not both")
    if config.baseline is not None and config.baseline not in BASELINES:
        raise ValueError(f"unknown baseline {config.baseline!r}; valid baselines: {', '.join(BASELINES)}")
    gt = GroundTruth.from_dir(config.data_dir, config.split)
    if config.checkpoint is not None:
        from opdsynth.learn.predict import PredictConfig, predict_split

        preds = predict_split(
            PredictConfig(
                config.data_dir,
                config.checkpoint,
                config.split,
                device=config.device,
                batch_size=config.batch_size,
                num_workers=config.num_workers,
                nms_iou=config.nms_iou,
                pose_refine=config.pose_refine,
                axis_snap=config.axis_snap,
                test_flip=config.test_flip,
            ),
            progress,
        )
        source = f"checkpoint {config.checkpoint}"
    elif config.predictions is not None:
        preds = load_predictions(config.predictions)
        source = f"predictions {Path(config.predictions)}"
    elif config.baseline is not None:
        preds = gt_detections(gt)
        source = "ground-truth detections"
    else:
        raise ValueError("nothing to evaluate: give a checkpoint, a prediction file or a baseline")
    if config.baseline is not None:
        train_gt = GroundTruth.from_dir(config.data_dir, "train") if config.baseline == "mostfreq" else None
        preds = run_baseline(config.baseline, preds, gt, train_gt, config.seed)
        source = f"{config.baseline} on {source}"
    result = evaluate_predictions(gt, preds, config.metrics)
    result["source"] = source
    result["split"] = config.split
    if config.out is not None:
        Path(config.out).parent.mkdir(parents=True, exist_ok=True)
        Path(config.out).write_text(json.dumps(result, indent=2))
    return result
