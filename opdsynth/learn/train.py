"""Train OpdRcnn-C / OpdRcnn-O on an opdsynth dataset (the paper's schedule, torchvision-shaped loop).

`train(TrainConfig(...), progress=callback)` writes into `out_dir`:
  checkpoint.pt   one dict: model, optimizer, scheduler, step, stage, config, model_config (with the
                  channel mean/std of the training split), rng state; rewritten every `checkpoint_every`
                  steps and at the end. `resume` continues from it.
  stage1_best.pt  with `stages=2`: the best detection-only weights, the start of stage 2.
  log.csv         one row per step: step, stage, lr, seconds (the step), data_seconds (waiting for the
                  batch), loss and every loss term.
  valid.csv       one row per evaluation on the valid subset: step, stage, purpose (select | curve), images,
                  seconds, the part and motion metrics, and whether it became the stage-1 best.
Validation is bounded: a fixed, seeded subset of the valid split (`select_images`), at most
`select_max` evaluations per run, never closer than `select_every` steps (see `validation_steps`).
The library never prints; progress goes to the callback as `TrainProgress`, `ValidationDone` and
`TrainStatus` events.
"""

from __future__ import annotations

import csv
import dataclasses
import math
import time
from collections import deque
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch

from opdsynth.dataset.reader import (
    Augmentation,
    OpdDataset,
    annotation_path,
    collate,
    compute_channel_stats,
    default_num_workers,
    load_coco,
)
from opdsynth.learn.evaluation.evaluator import EvalConfig, evaluate_predictions
from opdsynth.learn.evaluation.ground_truth import GroundTruth
from opdsynth.learn.model.opdrcnn import (
    MODELS,
    OpdRcnn,
    OpdRcnnConfig,
    build_opdrcnn,
    load_pretrained,
    pretrained_path,
    resolve_device,
)
from opdsynth.learn.predict import predict_dataset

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
    optimizer: str = "sgd"  # sgd (OPD's, with momentum) | adamw (converges in far fewer steps from scratch)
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
    device: str = "auto"  # auto: CUDA when available
    amp: bool | None = None  # automatic mixed precision; None: on with CUDA
    seed: int = 0
    resume: Path | None = None
    checkpoint_every: int = 500
    max_seconds: float | None = None  # stop (checkpoint, last validation) after the step that passes it
    select_images: int = 200  # the seeded subset of the valid split that validation evaluates
    select_max: int = 10  # evaluations per run at most
    select_every: int = 100  # steps between two evaluations at least
    valid_curve: bool = False  # also evaluate in stage 2 / a one-stage run (a learning curve; same cap)
    select_window: int = 20  # moving window of the training detection loss (no valid split)
    augment: bool = True
    num_workers: int | None = None  # data loader processes; None: automatic (default_num_workers)
    stats_max_images: int = 500
    trainable_layers: int | None = None  # None: 3 with pretrained weights, else 5
    representation_size: int = 1024
    box_batch_size_per_image: int = 256
    mask_head_channels: tuple[int, ...] = (256, 256, 256, 256)  # Mask R-CNN's; (128, 128) for CPU work
    fpn_channels: int = 256  # torchvision's; 128 for CPU work
    # RPN anchor sizes in px, one per FPN level: OPD's. Halving them for 128 px renders (parts often under 16 px)
    # did worse on the transfer benchmark's own objects: valid PDet 3.2 against 10.1 after 2,100 steps.
    anchor_sizes: tuple[int, ...] = (16, 32, 64, 128, 192)


@dataclass(frozen=True)
class TrainProgress:
    step: int  # steps done, 1-based
    total_steps: int
    stage: int
    lr: float
    losses: dict[str, float]
    seconds_per_step: float  # this step, data wait included
    data_seconds: float = 0.0  # of which waiting for the batch


@dataclass(frozen=True)
class ValidationDone:
    step: int
    stage: int
    purpose: str  # select | curve
    images: int
    seconds: float
    metrics: dict[str, float | None]
    best: bool  # became the stage-1 best


@dataclass(frozen=True)
class TrainStatus:
    message: str


TrainEvent = TrainProgress | ValidationDone | TrainStatus
_OPTIMIZERS = {
    "sgd": lambda params, c: torch.optim.SGD(params, lr=c.lr, momentum=c.momentum, weight_decay=c.weight_decay),
    "adamw": lambda params, c: torch.optim.AdamW(params, lr=c.lr, weight_decay=c.weight_decay),
}
OPTIMIZERS = tuple(_OPTIMIZERS)
VALID_METRICS = ("PDet", "PDet+M", "PDet+MA", "PDet+MAO", "MDet", "MDet+MA", "MDet+MAO")


@dataclass(frozen=True)
class TrainResult:
    checkpoint: Path
    steps: int  # done (fewer than asked when max_seconds stopped the run)
    final_losses: dict[str, float]
    stage1_best: dict[str, Any] | None


class NonFiniteLossError(RuntimeError):
    pass


def _check(config: TrainConfig) -> None:
    if config.model not in MODELS:
        raise ValueError(f"unknown model {config.model!r}; valid models: {', '.join(MODELS)}")
    if config.optimizer not in OPTIMIZERS:
        raise ValueError(f"unknown optimizer {config.optimizer!r}; valid optimizers: {', '.join(OPTIMIZERS)}")
    if config.stages not in (1, 2):
        raise ValueError(f"stages must be 1 or 2, got {config.stages}")
    if config.steps < config.stages:
        raise ValueError(f"steps ({config.steps}) must be at least the number of stages ({config.stages})")
    if config.batch_size < 1:
        raise ValueError(f"batch_size must be >= 1, got {config.batch_size}")
    for name in ("select_images", "select_max", "select_every"):
        if getattr(config, name) < 1:
            raise ValueError(f"{name} must be >= 1, got {getattr(config, name)}")
    resolve_device(config.device)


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


def spaced_steps(length: int, min_interval: int, max_points: int) -> list[int]:
    """At most `max_points` steps of 1..length, the last one `length`, evenly spaced and never closer than
    `min_interval` apart."""
    if length < 1 or max_points < 1:
        return []
    interval = max(min_interval, math.ceil(length / max_points), 1)
    points = list(range(interval, length, interval))[: max_points - 1]
    if points and length - points[-1] < min_interval:
        points.pop()
    return [*points, length]


def validation_steps(config: TrainConfig) -> list[tuple[int, int, str]]:
    """(global step after which to evaluate, stage, purpose) of a run: with two stages, stage-1 model
    selection ('select'); with `valid_curve`, the later stage too ('curve'), the cap shared in proportion
    to the stages' lengths. At most `select_max` in all, never closer than `select_every` steps."""
    plan = _stage_plan(config)
    if not config.valid_curve:
        if config.stages == 1:
            return []
        _, first, n = plan[0]
        return [(first + s, 1, "select") for s in spaced_steps(n, config.select_every, config.select_max)]
    budget = [config.select_max]
    if len(plan) == 2:
        first_share = max(1, min(config.select_max - 1, round(config.select_max * plan[0][2] / config.steps)))
        budget = [first_share, config.select_max - first_share]
    out = []
    for (stage, first, n), m in zip(plan, budget, strict=True):
        purpose = "select" if config.stages == 2 and stage == 1 else "curve"
        out += [(first + s, stage, purpose) for s in spaced_steps(n, config.select_every, m)]
    return out


def _batches(
    dataset: OpdDataset, config: TrainConfig, seed: int, device: torch.device
) -> Iterator[tuple[list, list]]:
    generator = torch.Generator().manual_seed(seed)
    workers = default_num_workers(device) if config.num_workers is None else config.num_workers
    loader = torch.utils.data.DataLoader(
        dataset,
        batch_size=config.batch_size,
        shuffle=True,
        generator=generator,
        collate_fn=collate,
        num_workers=workers,
        persistent_workers=workers > 0,
        prefetch_factor=4 if workers > 0 else None,
        pin_memory=device.type == "cuda",
        drop_last=len(dataset) >= config.batch_size,
    )
    while True:
        yield from loader


def _to_device(images: list, targets: list, device: torch.device) -> tuple[list, list]:
    return (
        [i.to(device, non_blocking=True) for i in images],
        [{k: v.to(device, non_blocking=True) for k, v in t.items()} for t in targets],
    )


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
        mask_head_channels=tuple(config.mask_head_channels),
        fpn_channels=config.fpn_channels,
        anchor_sizes=tuple(config.anchor_sizes),
    )


def _optimizer(model: OpdRcnn, config: TrainConfig, stage_steps: int):
    params = [p for p in model.parameters() if p.requires_grad]
    optimizer = _OPTIMIZERS[config.optimizer](params, config)  # the name is checked by _check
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


class _Validator:
    """The fixed, seeded subset of the valid split and its GT, built once per run."""

    def __init__(self, config: TrainConfig, device: torch.device) -> None:
        self.config = config
        self.device = device
        valid_file = annotation_path(config.data_dir, "valid")
        self.available = valid_file.is_file() and bool(load_coco(valid_file).anns)
        self.indices: list[int] = []
        if not self.available:
            return
        self.dataset = OpdDataset(config.data_dir, "valid", config.input)
        n = len(self.dataset)
        rng = np.random.default_rng(config.seed)
        self.indices = sorted(int(i) for i in rng.choice(n, size=min(config.select_images, n), replace=False))
        full = GroundTruth.from_dir(config.data_dir, "valid")
        self.gt = full.subset(self.dataset.image_ids[i] for i in self.indices)

    def __call__(self, model: OpdRcnn) -> dict[str, float | None]:
        predictions = predict_dataset(
            model,
            self.dataset,
            self.device,
            batch_size=max(2, self.config.batch_size),
            indices=self.indices,
            num_workers=self.config.num_workers,
        )
        result = evaluate_predictions(self.gt, predictions, EvalConfig(coco_metrics=False))
        return {k: result[k] for k in VALID_METRICS}


def _describe(config: TrainConfig, device: torch.device, amp: bool, n_train: int, validator, points) -> str:
    workers = default_num_workers(device) if config.num_workers is None else config.num_workers
    text = (
        f"{config.steps} steps ({config.stages} stage{'s' if config.stages == 2 else ''}) of batch "
        f"{config.batch_size} on {n_train} training images; {config.model} {config.input} {config.backbone}; "
        f"device {device}, {workers} loader workers, mixed precision {'on' if amp else 'off'}"
    )
    if not points:
        return text + "; no validation"
    if not validator.available:
        return text + "; no valid split: stage-1 selection by the training detection loss"
    steps = ", ".join(str(s) for s, _, _ in points)
    return text + f"; validation on {len(validator.indices)} valid images after steps {steps}"


def train(config: TrainConfig, progress: Callable[[TrainEvent], None] | None = None) -> TrainResult:
    _check(config)
    device = resolve_device(config.device)
    amp = device.type == "cuda" if config.amp is None else bool(config.amp)
    amp_dtype = torch.float16 if device.type == "cuda" else torch.bfloat16

    def emit(event: TrainEvent) -> None:
        if progress is not None:
            progress(event)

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
        emit(TrainStatus(f"channel statistics of up to {config.stats_max_images} training images"))
        mean, std = compute_channel_stats(config.data_dir, "train", config.input, config.stats_max_images)
        model_config = _model_config(config, mean, std)
    model = build_opdrcnn(model_config)
    if ckpt is not None:
        model.load_state_dict(ckpt["model"])
        torch.set_rng_state(ckpt["rng_state"])
    elif (path := pretrained_path(config.pretrained, config.backbone)) is not None:
        load_pretrained(model, path)
    model.to(device).train()
    scaler = torch.amp.GradScaler("cuda", enabled=amp and device.type == "cuda")
    if ckpt is not None and ckpt.get("scaler"):
        scaler.load_state_dict(ckpt["scaler"])

    aug = Augmentation(mirror_motion=config.model == "opdrcnn-c") if config.augment else None
    dataset = OpdDataset(config.data_dir, "train", config.input, aug)
    if len(dataset) == 0:
        raise ValueError(f"the train split of {config.data_dir} has no images")
    start = int(ckpt["step"]) if ckpt else 0
    if start >= config.steps:
        raise ValueError(f"the checkpoint has already done {start} of {config.steps} steps; raise --steps")
    validator = _Validator(config, device)
    points = validation_steps(config)
    at_step = {step: (stage, purpose) for step, stage, purpose in points}
    only_candidate = sum(p == "select" for _, _, p in points) == 1 and not config.valid_curve
    emit(TrainStatus(_describe(config, device, amp, len(dataset), validator, points)))
    log = _CsvLog(out / "log.csv", keep_until=start if ckpt is not None else None)
    vlog = _CsvLog(out / "valid.csv", keep_until=start if ckpt is not None else None)
    best: dict[str, Any] | None = ckpt.get("stage1_best") if ckpt else None
    best_state = None
    losses_f: dict[str, float] = {}
    batches = _batches(dataset, config, config.seed + start, device)

    def validate(done: int, stage: int, purpose: str, window: deque[float]) -> None:
        nonlocal best, best_state
        metrics: dict[str, float | None] | None = None
        seconds = 0.0
        if purpose == "select" and only_candidate:
            score, metric = None, "the only candidate: stage 1 is shorter than two selection intervals"
        elif validator.available:
            tic = time.perf_counter()
            metrics = validator(model)
            model.train()
            seconds = time.perf_counter() - tic
            score, metric = metrics["PDet"] or 0.0, "valid PDet"
        else:
            score, metric = -sum(window) / max(len(window), 1), "-train det loss"
        is_best = False
        if purpose == "select" and (best is None or best["score"] is None or score > best["score"]):
            is_best = True
            best = {"score": score, "step": done, "metric": metric}
            best_state = {k: v.detach().to("cpu", copy=True) for k, v in model.state_dict().items()}
            _save(out / "stage1_best.pt", best_state)
        if metrics is not None:
            images = len(validator.indices)
            vlog.write(
                {"step": done, "stage": stage, "purpose": purpose, "images": images, "seconds": round(seconds, 3)}
                | {k: metrics[k] for k in VALID_METRICS}
                | {"best": int(is_best)}
            )
            emit(ValidationDone(done, stage, purpose, images, seconds, metrics, is_best))

    t_start = time.perf_counter()
    done = start
    try:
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
            detection_only = config.stages == 2 and stage == 1
            for step in range(max(start, first), first + n):
                tic = time.perf_counter()
                images, targets = _to_device(*next(batches), device)
                data_seconds = time.perf_counter() - tic
                with torch.autocast(device.type, dtype=amp_dtype, enabled=amp):
                    loss_dict = model(images, targets)
                loss_dict = {k: v.float() for k, v in loss_dict.items()}
                for name, value in loss_dict.items():
                    if not torch.isfinite(value):
                        raise NonFiniteLossError(f"non-finite loss at step {step + 1}: {name} = {value.item()}")
                total = sum(
                    v for k, v in loss_dict.items() if not (detection_only and k.startswith("loss_motion_"))
                )
                lr = optimizer.param_groups[0]["lr"]
                optimizer.zero_grad(set_to_none=True)
                scaler.scale(total).backward()
                if config.grad_clip is not None:
                    scaler.unscale_(optimizer)
                    torch.nn.utils.clip_grad_norm_(model.parameters(), config.grad_clip)
                scaler.step(optimizer)
                scaler.update()
                scheduler.step()
                losses_f = {"loss": total.item(), **{k: v.item() for k, v in sorted(loss_dict.items())}}
                seconds = time.perf_counter() - tic
                log.write(
                    {
                        "step": step + 1,
                        "stage": stage,
                        "lr": lr,
                        "seconds": round(seconds, 4),
                        "data_seconds": round(data_seconds, 4),
                        **losses_f,
                    }
                )
                window.append(sum(losses_f.get(k, 0.0) for k in DETECTION_LOSSES))
                done = step + 1
                stop = config.max_seconds is not None and time.perf_counter() - t_start >= config.max_seconds
                stop = stop and done < config.steps
                if done in at_step:
                    validate(done, *at_step[done], window)
                elif stop and config.valid_curve:
                    validate(done, stage, "curve", window)
                if done % config.checkpoint_every == 0 or done == config.steps or stop:
                    _save(
                        out / "checkpoint.pt",
                        {
                            "model": model.state_dict(),
                            "optimizer": optimizer.state_dict(),
                            "scheduler": scheduler.state_dict(),
                            "scaler": scaler.state_dict(),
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
                emit(TrainProgress(done, config.steps, stage, lr, losses_f, seconds, data_seconds))
                if stop:
                    emit(TrainStatus(f"time limit of {config.max_seconds:.0f} s: stopped after step {done}"))
                    break
            if done < first + n:  # stopped by the time limit
                break
    finally:
        batches.close()  # stops the loader's worker processes
    return TrainResult(out / "checkpoint.pt", done, losses_f, best)
