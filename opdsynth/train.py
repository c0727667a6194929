"""Train OpdRcnn-C / OpdRcnn-O on an opdsynth dataset (the paper's schedule, torchvision-shaped loop).

`train(TrainConfig(...), progress=callback)` writes into `out_dir`:
  checkpoint.pt   one dict: model, optimizer, scheduler, step, stage, config, model_config (with the
                  channel mean/std of the training split), rng state; rewritten every `checkpoint_every`
                  steps and at the end. `resume` continues from it.
  stage1_best.pt  with `stages=2`: the best detection-only weights, the start of stage 2.
  log.csv         one row per step: step, stage, lr, seconds, loss and every loss term.
The library never prints; progress goes to the callback.
"""

from __future__ import annotations

import csv
import dataclasses
import time
from collections import deque
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch

from opdsynth.data_loading import (
    Augmentation,
    OpdDataset,
    annotation_path,
    collate,
    compute_channel_stats,
    load_coco,
)
from opdsynth.model.opdrcnn import MODELS, OpdRcnn, OpdRcnnConfig, build_opdrcnn, load_pretrained, pretrained_path

DETECTION_LOSSES = ("loss_classifier", "loss_box_reg", "loss_mask", "loss_objectness", "loss_rpn_box_reg")


@dataclass(frozen=True)
class TrainConfig:
    data_dir: Path
    out_dir: Path
    model: str = "opdrcnn-c"
    input: str = "rgb"
    backbone: str = "resnet50"
    pretrained: str = "none"  # none | coco | imagenet | PATH (never downloaded)
    steps: int = 1000
    batch_size: int = 2
    lr: float = 0.001
    momentum: float = 0.9
    weight_decay: float = 1e-4
    grad_clip: float | None = None  # max gradient norm; None: no clipping (OPD's default)
    warmup_steps: int = 500
    warmup_factor: float = 0.001
    lr_decay_at: tuple[float, float] = (0.6, 0.8)  # fractions of a stage's steps, x0.1 each
    stages: int = 2  # the paper: detection only, then all losses from the best detection weights; 1: all at once
    motion_weights: tuple[float, float, float] = (1.0, 8.0, 8.0)
    extrinsic_weight: float = 15.0
    state_head: bool = False
    device: str = "cpu"
    seed: int = 0
    resume: Path | None = None
    checkpoint_every: int = 500
    select_every: int = 0  # stage-1 selection interval; 0: a tenth of stage 1
    select_window: int = 20  # moving window of the training detection loss (no valid split)
    augment: bool = True
    num_workers: int = 0
    stats_max_images: int = 500
    trainable_layers: int | None = None  # None: 3 with pretrained weights, else 5
    representation_size: int = 1024
    box_batch_size_per_image: int = 256


@dataclass(frozen=True)
class TrainProgress:
    step: int  # steps done, 1-based
    total_steps: int
    stage: int
    lr: float
    losses: dict[str, float]
    seconds_per_step: float


@dataclass(frozen=True)
class TrainResult:
    checkpoint: Path
    steps: int
    final_losses: dict[str, float]
    stage1_best: dict[str, Any] | None


class NonFiniteLossError(RuntimeError):
    pass


def _check(config: TrainConfig) -> None:
    if config.model not in MODELS:
        raise ValueError(f"unknown model {config.model!r}; valid models: {', '.join(MODELS)}")
    if config.stages not in (1, 2):
        raise ValueError(f"stages must be 1 or 2, got {config.stages}")
    if config.steps < config.stages:
        raise ValueError(f"steps ({config.steps}) must be at least the number of stages ({config.stages})")
    if config.batch_size < 1:
        raise ValueError(f"batch_size must be >= 1, got {config.batch_size}")
    if config.device.startswith("cuda") and not torch.cuda.is_available():
        raise ValueError(f"device {config.device!r} asked for but CUDA is not available; use --device cpu")


def lr_factor(step: int, stage_steps: int, config: TrainConfig) -> float:
    """detectron2's WarmupMultiStepLR: linear warm-up over min(warmup, steps), x0.1 at 60% and 80%."""
    warmup = min(config.warmup_steps, stage_steps)
    factor = 1.0
    if step < warmup:
        alpha = step / warmup
        factor = config.warmup_factor * (1 - alpha) + alpha
    milestones = [int(f * stage_steps) for f in config.lr_decay_at]
    return factor * 0.1 ** sum(step >= m for m in milestones)


def _stage_plan(config: TrainConfig) -> list[tuple[int, int, int]]:
    """(stage, first global step, number of steps)."""
    if config.stages == 1:
        return [(1, 0, config.steps)]
    first = config.steps // 2
    return [(1, 0, first), (2, first, config.steps - first)]


def _batches(dataset: OpdDataset, config: TrainConfig, seed: int) -> Iterator[tuple[list, list]]:
    generator = torch.Generator().manual_seed(seed)
    loader = torch.utils.data.DataLoader(
        dataset,
        batch_size=config.batch_size,
        shuffle=True,
        generator=generator,
        collate_fn=collate,
        num_workers=config.num_workers,
        drop_last=len(dataset) >= config.batch_size,
    )
    while True:
        yield from loader


def _to_device(images: list, targets: list, device: str) -> tuple[list, list]:
    return [i.to(device) for i in images], [{k: v.to(device) for k, v in t.items()} for t in targets]


def _model_config(config: TrainConfig, mean, std) -> OpdRcnnConfig:
    pretrained = config.pretrained != "none"
    return OpdRcnnConfig(
        model=config.model,
        input=config.input,
        backbone=config.backbone,
        channel_mean=tuple(mean),
        channel_std=tuple(std),
        motion_weights=tuple(config.motion_weights),
        extrinsic_weight=config.extrinsic_weight,
        state_head=config.state_head,
        frozen_bn=pretrained,
        trainable_layers=config.trainable_layers or (3 if pretrained else 5),
        representation_size=config.representation_size,
        box_batch_size_per_image=config.box_batch_size_per_image,
    )


def _optimizer(model: OpdRcnn, config: TrainConfig, stage_steps: int):
    params = [p for p in model.parameters() if p.requires_grad]
    optimizer = torch.optim.SGD(params, lr=config.lr, momentum=config.momentum, weight_decay=config.weight_decay)
    scheduler = torch.optim.lr_scheduler.LambdaLR(optimizer, lambda s: lr_factor(s, stage_steps, config))
    return optimizer, scheduler


def _save(path: Path, payload: dict[str, Any]) -> None:
    tmp = path.with_suffix(".tmp")
    torch.save(payload, tmp)
    tmp.replace(path)


def _config_dict(config: TrainConfig) -> dict[str, Any]:
    return {k: str(v) if isinstance(v, Path) else v for k, v in dataclasses.asdict(config).items()}


class _CsvLog:
    """log.csv; on resume it keeps the rows up to the checkpoint's step (later ones are redone)."""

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


def _valid_pdet(model: OpdRcnn, config: TrainConfig) -> float:
    from opdsynth.evaluation.evaluator import EvalConfig, GroundTruth, evaluate_predictions
    from opdsynth.predict import predict_dataset

    was_training = model.training
    predictions = predict_dataset(model, OpdDataset(config.data_dir, "valid", config.input), config.device)
    model.train(was_training)
    result = evaluate_predictions(
        GroundTruth.from_dir(config.data_dir, "valid"), predictions, EvalConfig(coco_metrics=False)
    )
    return result["PDet"] or 0.0


def train(config: TrainConfig, progress: Callable[[TrainProgress], None] | None = None) -> TrainResult:
    _check(config)
    out = Path(config.out_dir)
    out.mkdir(parents=True, exist_ok=True)
    torch.manual_seed(config.seed)
    ckpt = None
    if config.resume is not None:
        path = Path(config.resume)
        path = path / "checkpoint.pt" if path.is_dir() else path
        if not path.is_file():
            raise FileNotFoundError(f"--resume checkpoint not found: {path}")
        ckpt = torch.load(path, map_location="cpu", weights_only=True)
        model_config = OpdRcnnConfig.from_dict(ckpt["model_config"])
    else:
        mean, std = compute_channel_stats(config.data_dir, "train", config.input, config.stats_max_images)
        model_config = _model_config(config, mean, std)
    model = build_opdrcnn(model_config)
    if ckpt is not None:
        model.load_state_dict(ckpt["model"])
        torch.set_rng_state(ckpt["rng_state"])
    elif (path := pretrained_path(config.pretrained, config.backbone)) is not None:
        load_pretrained(model, path)
    model.to(config.device).train()

    aug = Augmentation(mirror_motion=config.model == "opdrcnn-c") if config.augment else None
    dataset = OpdDataset(config.data_dir, "train", config.input, aug)
    if len(dataset) == 0:
        raise ValueError(f"the train split of {config.data_dir} has no images")
    valid_file = annotation_path(config.data_dir, "valid")
    has_valid = valid_file.is_file() and bool(load_coco(valid_file).anns)
    start = int(ckpt["step"]) if ckpt else 0
    if start >= config.steps:
        raise ValueError(f"the checkpoint has already done {start} of {config.steps} steps; raise --steps")
    log = _CsvLog(out / "log.csv", keep_until=start if ckpt is not None else None)
    best: dict[str, Any] | None = ckpt.get("stage1_best") if ckpt else None
    best_state = None
    losses_f: dict[str, float] = {}
    batches = _batches(dataset, config, config.seed + start)

    for stage, first, n in _stage_plan(config):
        if first + n <= start:
            continue
        optimizer, scheduler = _optimizer(model, config, n)
        if ckpt is not None and ckpt["stage"] == stage:
            optimizer.load_state_dict(ckpt["optimizer"])
            scheduler.load_state_dict(ckpt["scheduler"])
        elif stage == 2:
            state = best_state or torch.load(out / "stage1_best.pt", map_location="cpu", weights_only=True)
            model.load_state_dict(state)
        window: deque[float] = deque(maxlen=config.select_window)
        every = config.select_every or max(1, n // 10)
        for step in range(max(start, first), first + n):
            tic = time.perf_counter()
            images, targets = _to_device(*next(batches), config.device)
            loss_dict = model(images, targets)
            for name, value in loss_dict.items():
                if not torch.isfinite(value):
                    raise NonFiniteLossError(f"non-finite loss at step {step + 1}: {name} = {value.item()}")
            detection_only = config.stages == 2 and stage == 1
            total = sum(v for k, v in loss_dict.items() if not (detection_only and k.startswith("loss_motion_")))
            lr = optimizer.param_groups[0]["lr"]
            optimizer.zero_grad(set_to_none=True)
            total.backward()
            if config.grad_clip is not None:
                torch.nn.utils.clip_grad_norm_(model.parameters(), config.grad_clip)
            optimizer.step()
            scheduler.step()
            seconds = time.perf_counter() - tic
            losses_f = {"loss": total.item(), **{k: v.item() for k, v in sorted(loss_dict.items())}}
            log.write({"step": step + 1, "stage": stage, "lr": lr, "seconds": round(seconds, 4), **losses_f})
            window.append(sum(losses_f.get(k, 0.0) for k in DETECTION_LOSSES))
            done = step + 1
            if config.stages == 2 and stage == 1 and ((done - first) % every == 0 or done == first + n):
                score = _valid_pdet(model, config) if has_valid else -sum(window) / len(window)
                if best is None or score > best["score"]:
                    best = {
                        "score": score,
                        "step": done,
                        "metric": "valid PDet" if has_valid else "-train det loss",
                    }
                    best_state = {k: v.detach().to("cpu", copy=True) for k, v in model.state_dict().items()}
                    _save(out / "stage1_best.pt", best_state)
            if done % config.checkpoint_every == 0 or done == config.steps:
                _save(
                    out / "checkpoint.pt",
                    {
                        "model": model.state_dict(),
                        "optimizer": optimizer.state_dict(),
                        "scheduler": scheduler.state_dict(),
                        "step": done,
                        "stage": stage,
                        "config": _config_dict(config),
                        "model_config": model_config.to_dict(),
                        "channel_mean": list(model_config.mean),
                        "channel_std": list(model_config.std),
                        "stage1_best": best,
                        "rng_state": torch.get_rng_state(),
                    },
                )
            if progress is not None:
                progress(TrainProgress(done, config.steps, stage, lr, losses_f, seconds))
    return TrainResult(out / "checkpoint.pt", config.steps, losses_f, best)
