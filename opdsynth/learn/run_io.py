"""What a training run writes besides its model, and the valid subset it scores: `save_atomic` (a file
is whole or absent, even when the run is killed mid-write), `CsvLog` (log.csv and valid.csv, trimmed to
the checkpoint's step on resume) and `ValidSubset` (a fixed, seeded subset of the valid split)."""

from __future__ import annotations

import csv
from pathlib import Path
from typing import Any

import numpy as np
import torch

from opdsynth.dataset.reader import annotation_path, load_coco
from opdsynth.learn.data import OpdDataset
from opdsynth.learn.evaluation.evaluator import EvalConfig, evaluate_predictions
from opdsynth.learn.evaluation.ground_truth import GroundTruth
from opdsynth.learn.model.opdrcnn import OpdRcnn
from opdsynth.learn.predict import predict_dataset

VALID_METRICS = ("PDet", "PDet+M", "PDet+MA", "PDet+MAO", "MDet", "MDet+MA", "MDet+MAO")


def save_atomic(path: Path, payload: dict[str, Any]) -> None:
    tmp = path.with_suffix(".tmp")
    torch.save(payload, tmp)
    tmp.replace(path)


class CsvLog:
    """One CSV of rows; on resume it keeps the rows up to the checkpoint's step (later ones are redone)."""

    def __init__(self, path: Path, keep_until: int | None) -> None:
        self.path = path
        self.fields: list[str] | None = None
        if keep_until is not None and path.is_file():
            with path.open() as f:
                reader = csv.DictReader(f)
                self.fields = list(reader.fieldnames or []) or None
                rows = [r for r in reader if int(r["step"]) <= keep_until]
            path.unlink()
            if self.fields is not None:
                with path.open("w", newline="") as f:
                    writer = csv.DictWriter(f, self.fields)
                    writer.writeheader()
                    writer.writerows(rows)
        elif path.exists():
            path.unlink()

    def write(self, row: dict[str, Any]) -> None:
        if self.fields is None:
            self.fields = list(row)
            with self.path.open("w", newline="") as f:
                csv.writer(f).writerow(self.fields)
        with self.path.open("a", newline="") as f:
            csv.DictWriter(f, self.fields, extrasaction="ignore").writerow(row)


class ValidSubset:
    """The fixed, seeded subset of `max_images` of the valid split and its GT, built once per run; called
    with a model, its VALID_METRICS on the subset. `available` is False without a valid split."""

    def __init__(
        self,
        data_dir: Path,
        input: str,
        seed: int,
        max_images: int,
        device: torch.device,
        batch_size: int = 2,
        num_workers: int | None = None,
    ) -> None:
        self.device, self.batch_size, self.num_workers = device, batch_size, num_workers
        valid_file = annotation_path(data_dir, "valid")
        self.available = valid_file.is_file() and bool(load_coco(valid_file).anns)
        self.indices: list[int] = []
        if not self.available:
            return
        self.dataset = OpdDataset(data_dir, "valid", input)
        n = len(self.dataset)
        rng = np.random.default_rng(seed)
        self.indices = sorted(int(i) for i in rng.choice(n, size=min(max_images, n), replace=False))
        full = GroundTruth.from_dir(data_dir, "valid")
        self.gt = full.subset(self.dataset.image_ids[i] for i in self.indices)

    def __call__(self, model: OpdRcnn) -> dict[str, float | None]:
        # each image read once: the test-time flip is the checkpoint's reading, not the training's (the stage-1
        # best is chosen alike with it on or off)
        predictions = predict_dataset(
            model,
            self.dataset,
            self.device,
            batch_size=self.batch_size,
            indices=self.indices,
            num_workers=self.num_workers,
            test_flip=False,
        )
        result = evaluate_predictions(self.gt, predictions, EvalConfig(coco_metrics=False))
        return {k: result[k] for k in VALID_METRICS}
