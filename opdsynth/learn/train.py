"""Train OpdRcnn-C / OpdRcnn-O on an opdsynth dataset (the paper's schedule, torchvision-shaped loop).

`train(TrainConfig(...), progress=callback)` writes into `out_dir`:
  checkpoint.pt   one dict: model, optimizer, scheduler, step, stage, config, model_config (with the
                  channel mean/std of the training split), rng state; rewritten every `checkpoint_every`
                  steps and at the end. `resume` continues from it.
  stage1_best.pt  with `stages=2`: the best detection-only weights, the start of stage 2, as a weights-only
                  checkpoint (model, model_config, channel statistics, config, step, stage 1): `opdsynth
                  evaluate`/`predict` read it like checkpoint.pt; `resume` refuses it (no optimizer state).
  log.csv         one row per step: step, stage, lr, seconds (the step), data_seconds (waiting for the
                  batch), loss and every loss term.
  valid.csv       one row per evaluation on the valid subset: step, stage, purpose (select | curve), images,
                  seconds, the part and motion metrics, and whether it became the stage-1 best.
Validation is bounded: a fixed, seeded subset of the valid split (`select_images`), at most
`select_max` evaluations per run, never closer than `select_every` steps (see `validation_steps`).
The library never prints; progress goes to the callback as `TrainProgress`, `ValidationDone` and
`TrainStatus` events. A loader worker that dies raises `LoaderWorkerDied` and Ctrl-C `TrainInterrupted`;
both name the last checkpoint, which is kept (files are written whole or not at all).

`train` reads as its steps: `_set_up`, then `_train_stage` per stage, which runs `_step` (`_losses`, the
optimizer step), `_validate` (`_score`) and `_save_checkpoint` when due.
"""

from __future__ import annotations

import dataclasses
import math
import signal
import time
from collections import deque
from collections.abc import Callable, Collection, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import torch

from opdsynth.children import held_signals
from opdsynth.learn.configs import TrainConfig
from opdsynth.learn.data import (
    Augmentation,
    OpdDataset,
    collate,
    compute_channel_stats,
    default_num_workers,
    gt_extrinsics,
)
from opdsynth.learn.model.heads import (
    EXTRINSIC_LEVELS,
    EXTRINSIC_NORMS,
    EXTRINSIC_ROTATIONS,
    check_look_at_poses,
)
from opdsynth.learn.model.opdrcnn import (
    MODELS,
    OpdRcnn,
    OpdRcnnConfig,
    build_opdrcnn,
    checkpoint_file,
    checkpoint_stats,
    input_stats,
    load_pretrained,
    pretrained_path,
    read_checkpoint,
    resolve_device,
)
from opdsynth.learn.run_io import VALID_METRICS, CsvLog, ValidSubset, save_atomic

# OpdRcnnConfig fields that only weigh or shape a loss (no parameter, no prediction): a resumed run takes them from
# its command, as it takes the schedule; the rest of the model (backbone, widths, heads) is the checkpoint's
RESUMED_LOSS_FIELDS = ("motion_weights", "extrinsic_weight", "extrinsic_beta", "axis_loss", "near_miss_fraction")
# TrainConfig fields that make the model (its parameters, what it reads, how it was started): a resumed run takes
# them from its checkpoint (`model_config`, `pretrained` from `config`); a caller's other value is refused
RESUMED_MODEL_FIELDS = (
    "model", "input", "backbone", "pretrained", "trainable_layers", "representation_size",
    "box_batch_size_per_image", "mask_head_channels", "fpn_channels", "anchor_sizes", "state_head",
    "input_scale", "extrinsic_rotation", "extrinsic_norm", "extrinsic_level",
)  # fmt: skip
DETECTION_LOSSES = ("loss_classifier", "loss_box_reg", "loss_mask", "loss_objectness", "loss_rpn_box_reg")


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


@dataclass(frozen=True)
class TrainResult:
    checkpoint: Path
    steps: int  # done (fewer than asked when max_seconds stopped the run)
    final_losses: dict[str, float]
    stage1_best: dict[str, Any] | None


class NonFiniteLossError(RuntimeError):
    pass


_WORKER_DIED = "DataLoader worker (pid"  # how torch's RuntimeError names a loader process that died
_HELD_WHILE_SAVING = (signal.SIGINT, signal.SIGTERM, signal.SIGCHLD)  # torch checks its workers on SIGCHLD


class _StoppedRun:
    """A run that stopped before its end; `checkpoint` (None: none written yet) holds step `checkpoint_step`."""

    def __init__(self, cause: str, done: int, checkpoint: Path | None, checkpoint_step: int) -> None:
        kept = (
            f"the last checkpoint (step {checkpoint_step}) is kept: {checkpoint}"
            if checkpoint is not None
            else "no checkpoint was written yet"
        )
        super().__init__(f"stopped after step {done} ({cause.strip().rstrip('.')}); {kept}")
        self.cause, self.done, self.checkpoint, self.checkpoint_step = cause, done, checkpoint, checkpoint_step


class LoaderWorkerDied(_StoppedRun, RuntimeError):
    """A data loader worker process died (killed by a signal, out of memory, ...)."""


class TrainInterrupted(_StoppedRun, KeyboardInterrupt):
    """Ctrl-C (SIGINT) during the steps."""


def _check(config: TrainConfig) -> None:
    if config.model not in MODELS:
        raise ValueError(f"unknown model {config.model!r}; valid models: {', '.join(MODELS)}")
    if config.optimizer not in OPTIMIZERS:
        raise ValueError(f"unknown optimizer {config.optimizer!r}; valid optimizers: {', '.join(OPTIMIZERS)}")
    # the extrinsic head's options: each a valid value, and off its default only for OpdRcnn-O (which has the head)
    for field_name, valid, default in (
        ("extrinsic_rotation", EXTRINSIC_ROTATIONS, "free"),
        ("extrinsic_norm", EXTRINSIC_NORMS, "batch"),
        ("extrinsic_level", tuple(EXTRINSIC_LEVELS), "p2"),
    ):
        value = getattr(config, field_name)
        if value not in valid:
            raise ValueError(f"unknown {field_name} {value!r}; valid: {', '.join(valid)}")
        if value != default and config.model != "opdrcnn-o":
            raise ValueError(
                f"{field_name} {value!r} is OpdRcnn-O's (its camera pose); model {config.model!r} has no extrinsic head"
            )
    if config.stages not in (1, 2):
        raise ValueError(f"stages must be 1 or 2, got {config.stages}")
    if config.steps < config.stages:
        raise ValueError(f"steps ({config.steps}) must be at least the number of stages ({config.stages})")
    if config.batch_size < 1:
        raise ValueError(f"batch_size must be >= 1, got {config.batch_size}")
    if not 0.0 < config.nms_iou <= 1.0:
        raise ValueError(f"nms_iou (--nms-iou) must be in (0, 1], got {config.nms_iou}")
    # the test-time motion settings, checked where the model's config checks them (before any work)
    OpdRcnnConfig(
        model=config.model, input=config.input, pose_refine=config.pose_refine, axis_snap=config.axis_snap
    )
    for name in ("select_images", "select_max", "select_every"):
        if getattr(config, name) < 1:
            raise ValueError(f"{name} must be >= 1, got {getattr(config, name)}")
    resolve_device(config.device)


def unread_fields(config: TrainConfig) -> dict[str, str]:
    """The fields a run of `config` does not read, each with why: the extrinsic head's loss and augmentation
    options without OpdRcnn-O, the mirrored extrinsic without augmentation, stage-1 options with one stage, the
    validation subset where nothing is validated."""
    unread: dict[str, str] = {}
    if config.model != "opdrcnn-o":
        for name in ("extrinsic_weight", "extrinsic_beta", "extrinsic_in_stage1", "mirror_extrinsic"):
            unread[name] = f"by model {config.model!r}, which has no extrinsic head (OpdRcnn-O's)"
    if not config.augment:
        unread.setdefault("mirror_extrinsic", "without augmentation (no image is flipped)")
    if config.stages == 1:
        unread.setdefault("extrinsic_in_stage1", "with one stage (every loss trains from the first step)")
        if not config.valid_curve:
            for name in ("select_images", "select_max", "select_every"):
                unread[name] = "with one stage and no --valid-curve (nothing is validated)"
    return unread


def refuse_unread_asked(config: TrainConfig, asked: Collection[str]) -> None:
    """A ValueError naming each field in `asked` (a command line's typed options) off its default that a run of
    `config` does not read (`unread_fields`): a flag is refused, never silently dropped."""
    defaults = {f.name: f.default for f in dataclasses.fields(TrainConfig)}
    bad = [
        f"--{k.replace('_', '-')} {getattr(config, k)!r} is not read {why}"
        for k, why in unread_fields(config).items()
        if k in asked and _comparable(getattr(config, k)) != _comparable(defaults[k])
    ]
    if bad:
        raise ValueError("; ".join(bad) + ": drop it, or choose the path that reads it")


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
        batches = iter(loader)  # with persistent workers, the same worker processes every pass
        while True:
            try:
                batch = next(batches)
            except StopIteration:
                break
            except Exception as error:
                died = _dead_worker_error(batches, error)
                if died is None:
                    raise
                raise died from error
            yield batch


def _dead_worker_error(batches, error: Exception) -> RuntimeError | None:
    """torch's own wording for an error of `batches` that came from a loader worker that died (None: it did not).
    torch names a dead worker itself when it sees it first; a worker killed while it handed over a batch can also
    surface as a broken pipe or a shared-memory file gone (OSError, EOFError), seen before the process is reaped."""
    if isinstance(error, RuntimeError) and str(error).startswith(_WORKER_DIED):
        return None
    dead = []
    for worker in getattr(batches, "_workers", []):  # torch's multiprocessing iterator; none with num_workers 0
        if worker.exitcode is None and isinstance(error, (OSError, EOFError)):
            worker.join(timeout=1.0)  # a killed process may take a moment to be reaped
        if worker.exitcode not in (None, 0):
            dead.append(str(worker.pid))
    return (
        RuntimeError(f"DataLoader worker (pid(s) {', '.join(dead)}) exited unexpectedly ({error})")
        if dead
        else None
    )


def _to_device(images: list, targets: list, device: torch.device) -> tuple[list, list]:
    return (
        [i.to(device, non_blocking=True) for i in images],
        [{k: v.to(device, non_blocking=True) for k, v in t.items()} for t in targets],
    )


def _model_config(config: TrainConfig, mean, std) -> OpdRcnnConfig:
    pretrained = config.pretrained != "none"
    mean, std = input_stats(config.input, tuple(mean), tuple(std), config.pretrained)
    return OpdRcnnConfig(
        model=config.model,
        input=config.input,
        backbone=config.backbone,
        channel_mean=mean,
        channel_std=std,
        motion_weights=tuple(config.motion_weights),
        extrinsic_weight=config.extrinsic_weight,
        extrinsic_beta=config.extrinsic_beta,
        extrinsic_rotation=config.extrinsic_rotation,
        extrinsic_norm=config.extrinsic_norm,
        extrinsic_level=config.extrinsic_level,
        axis_loss=config.axis_loss,
        state_head=config.state_head,
        frozen_bn=pretrained,
        trainable_layers=(3 if pretrained else 5) if config.trainable_layers is None else config.trainable_layers,
        representation_size=config.representation_size,
        box_batch_size_per_image=config.box_batch_size_per_image,
        near_miss_fraction=float(config.near_miss_fraction),
        nms_thresh=float(config.nms_iou),
        pose_refine=config.pose_refine,
        axis_snap=bool(config.axis_snap),
        test_flip=bool(config.test_flip),
        mask_head_channels=tuple(config.mask_head_channels),
        fpn_channels=config.fpn_channels,
        anchor_sizes=tuple(config.anchor_sizes),
        input_scale=float(config.input_scale),
    )


def _optimizer(model: OpdRcnn, config: TrainConfig, stage_steps: int):
    params = [p for p in model.parameters() if p.requires_grad]
    optimizer = _OPTIMIZERS[config.optimizer](params, config)  # the name is checked by _check
    scheduler = torch.optim.lr_scheduler.LambdaLR(optimizer, lambda s: lr_factor(s, stage_steps, config))
    return optimizer, scheduler


def _config_dict(config: TrainConfig) -> dict[str, Any]:
    return {k: str(v) if isinstance(v, Path) else v for k, v in dataclasses.asdict(config).items()}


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


@dataclass
class _Run:
    """What one training run carries from step to step."""

    config: TrainConfig
    out: Path
    emit: Callable[[TrainEvent], None]
    device: torch.device
    amp: bool
    model: OpdRcnn
    model_config: OpdRcnnConfig
    scaler: torch.amp.GradScaler
    resumed: dict[str, Any] | None  # the checkpoint the run continues
    start: int  # steps done before this run
    validator: ValidSubset
    at_step: dict[int, tuple[int, str]]  # global step -> (stage, purpose) of a validation
    log: CsvLog
    vlog: CsvLog
    batches: Iterator[tuple[list, list]]
    best: dict[str, Any] | None  # score, step and metric of the stage-1 best
    kept: tuple[Path | None, int]  # the last checkpoint written (or resumed from) and its step
    best_state: dict[str, torch.Tensor] | None = None
    done: int = 0
    losses: dict[str, float] = field(default_factory=dict)
    t_start: float = field(default_factory=time.perf_counter)  # the time limit counts from here

    @property
    def amp_dtype(self) -> torch.dtype:
        return torch.float16 if self.device.type == "cuda" else torch.bfloat16

    @property
    def only_candidate(self) -> bool:
        """A single stage-1 selection point: taken without evaluating the valid split."""
        select = sum(purpose == "select" for _, purpose in self.at_step.values())
        return select == 1 and not self.config.valid_curve


def train(
    config: TrainConfig,
    progress: Callable[[TrainEvent], None] | None = None,
    asked: Collection[str] | None = None,
) -> TrainResult:
    """Set up, train each stage of the plan from where the run is, and return where it ended. A loader
    worker that dies raises `LoaderWorkerDied`, Ctrl-C `TrainInterrupted`; the last checkpoint stays.

    With `resume`, the model's fields (`RESUMED_MODEL_FIELDS`) are the checkpoint's; `asked` names the fields
    the caller chose (a command line's typed options; None: those not at their default), and one of them asked
    at another value than the checkpoint's is refused (ValueError) before any work."""
    resume_file, resumed = _resume(config)
    if resumed is not None:
        config = resumed_config(config, resumed, asked)
    _check(config)
    if asked is not None:  # a caller's own choice that this run would not read
        refuse_unread_asked(config, asked)
    run = _set_up(config, progress or (lambda event: None), resume_file, resumed)
    try:
        for stage, first, n in _stage_plan(config):
            if first + n > run.start and not _train_stage(run, stage, first, n):
                break  # stopped by the time limit
    except KeyboardInterrupt:
        raise TrainInterrupted("Ctrl-C", run.done, *run.kept) from None
    except RuntimeError as error:
        if not str(error).startswith(_WORKER_DIED):
            raise
        raise LoaderWorkerDied(str(error).strip(), run.done, *run.kept) from None
    finally:
        run.batches.close()  # stops the loader's worker processes
    return TrainResult(run.out / "checkpoint.pt", run.done, run.losses, run.best)


def _set_up(
    config: TrainConfig,
    emit: Callable[[TrainEvent], None],
    resume_file: Path | None,
    resumed: dict[str, Any] | None,
) -> _Run:
    """The model (new or resumed), its data, the validation plan and the run's files."""
    device = resolve_device(config.device)
    amp = device.type == "cuda" if config.amp is None else bool(config.amp)
    out = Path(config.out_dir)
    out.mkdir(parents=True, exist_ok=True)
    torch.manual_seed(config.seed)
    model, model_config = _build_model(config, resumed, emit)
    model.to(device).train()
    scaler = torch.amp.GradScaler("cuda", enabled=amp and device.type == "cuda")
    if resumed is not None and resumed.get("scaler"):
        scaler.load_state_dict(resumed["scaler"])
    dataset = _train_dataset(config)
    start = int(resumed["step"]) if resumed else 0
    if start >= config.steps:
        raise ValueError(f"the checkpoint has already done {start} of {config.steps} steps; raise --steps")
    validator = ValidSubset(
        config.data_dir, config.input, config.seed, config.select_images, device, max(2, config.batch_size),
        config.num_workers,
    )  # fmt: skip
    points = validation_steps(config)
    emit(TrainStatus(_describe(config, device, amp, len(dataset), validator, points)))
    keep_until = start if resumed is not None else None
    return _Run(
        config=config,
        out=out,
        emit=emit,
        device=device,
        amp=amp,
        model=model,
        model_config=model_config,
        scaler=scaler,
        resumed=resumed,
        start=start,
        validator=validator,
        at_step={step: (stage, purpose) for step, stage, purpose in points},
        log=CsvLog(out / "log.csv", keep_until),
        vlog=CsvLog(out / "valid.csv", keep_until),
        batches=_batches(dataset, config, config.seed + start, device),
        best=resumed.get("stage1_best") if resumed else None,
        kept=(resume_file, start),
        done=start,
    )


def _resume(config: TrainConfig) -> tuple[Path | None, dict[str, Any] | None]:
    """The checkpoint file `resume` names (a file or a run directory) and its contents; (None, None) without."""
    if config.resume is None:
        return None, None
    path = checkpoint_file(config.resume)
    checkpoint = read_checkpoint(path, what="--resume checkpoint")
    if "optimizer" not in checkpoint:
        raise ValueError(
            f"--resume {path}: the file holds weights only (the stage-1 best of step {checkpoint.get('step')}), not "
            f"a run's state; resume from the run's checkpoint.pt, evaluate or predict with this file, or start a new "
            f"run from its weights with --pretrained {path}"
        )
    return path, checkpoint


def _comparable(value: Any) -> Any:
    return tuple(value) if isinstance(value, list | tuple) else value


def resumed_config(config: TrainConfig, checkpoint: dict[str, Any], asked: Collection[str] | None) -> TrainConfig:
    """`config` with the model's fields of a checkpoint: what built its model (`model_config`), else (`pretrained`,
    or a field added since) what its `config` records, else the default; a recorded None that the model resolved
    (trainable_layers None, built as 3) stays None. A field in `asked` (None: every field not at its default) at a
    value that is neither the kept nor the built one is a ValueError naming each, with the built value."""
    defaults = {f.name: f.default for f in dataclasses.fields(TrainConfig)}
    built, saved = checkpoint["model_config"], checkpoint.get("config", {})

    def kept_value(k: str) -> Any:
        if k in built and not (k in saved and saved[k] is None):
            return _comparable(built[k])
        return _comparable(saved.get(k, defaults[k]))

    kept = {k: kept_value(k) for k in RESUMED_MODEL_FIELDS}
    shown = {k: _comparable(built[k]) if k in built else kept[k] for k in RESUMED_MODEL_FIELDS}
    if asked is None:
        asked = {k for k in RESUMED_MODEL_FIELDS if _comparable(getattr(config, k)) != _comparable(defaults[k])}
    differ = [
        f"{k} {getattr(config, k)!r} (the checkpoint's: {shown[k]!r})"
        for k in RESUMED_MODEL_FIELDS
        if k in asked and _comparable(getattr(config, k)) not in (kept[k], shown[k])
    ]
    if differ:
        raise ValueError(
            f"--resume {config.resume}: a resumed run keeps its checkpoint's model; asked for {'; '.join(differ)}: "
            "drop those options, or train a new run in another --out"
        )
    return dataclasses.replace(config, **kept)


def _build_model(
    config: TrainConfig, resumed: dict[str, Any] | None, emit: Callable[[TrainEvent], None]
) -> tuple[OpdRcnn, OpdRcnnConfig]:
    """The resumed model (and its RNG state), or a new one on the training split's channel statistics. The
    pretrained file is found (and a checked one's sha256 verified) once, before the statistics are gathered."""
    path = None if resumed is not None else pretrained_path(config.pretrained, config.backbone)
    if resumed is not None:  # the checkpoint's model; the losses, like the schedule, are this command's
        losses = {k: getattr(config, k) for k in RESUMED_LOSS_FIELDS}
        losses["motion_weights"] = tuple(losses["motion_weights"])
        losses["nms_thresh"] = float(config.nms_iou)  # test-time: the command's too
        losses |= {
            "pose_refine": config.pose_refine,
            "axis_snap": bool(config.axis_snap),
            "test_flip": bool(config.test_flip),
        }
        model_config = dataclasses.replace(OpdRcnnConfig.from_dict(resumed["model_config"]), **losses)
    elif (stats := checkpoint_stats(config.pretrained, config.input)) is not None:
        emit(TrainStatus(f"starting from {config.pretrained}: its channel statistics"))
        model_config = _model_config(config, *stats)  # a PATH: input_stats keeps them
    else:
        emit(TrainStatus(f"channel statistics of up to {config.stats_max_images} training images"))
        mean, std = compute_channel_stats(config.data_dir, "train", config.input, config.stats_max_images)
        model_config = _model_config(config, mean, std)
    model = build_opdrcnn(model_config)
    if resumed is not None:
        model.load_state_dict(resumed["model"])
        torch.set_rng_state(resumed["rng_state"])
    elif path is not None:  # what of the file the model took, said (a file of another model loads in part)
        kept = load_pretrained(model, path)
        skipped = kept["skipped"]
        emit(
            TrainStatus(
                f"pretrained {path}: {len(kept['loaded'])} of the model's {len(model.state_dict())} tensors loaded; "
                + (f"{len(skipped)} of the file's not (other shapes or names: {', '.join(skipped[:3])}"
                   f"{', ...' if len(skipped) > 3 else ''})" if skipped else "every tensor of the file used")
            )
        )  # fmt: skip
    return model, model_config


def _train_dataset(config: TrainConfig) -> OpdDataset:
    world = config.model == "opdrcnn-o"
    mirror = not world or config.mirror_extrinsic
    aug = Augmentation(mirror_motion=mirror, mirror_extrinsic=world and mirror) if config.augment else None
    dataset = OpdDataset(config.data_dir, "train", config.input, aug)
    if len(dataset) == 0:
        raise ValueError(f"the train split of {config.data_dir} has no images")
    if world and config.extrinsic_rotation == "look_at":  # a head that cannot express the GT poses is refused
        check_look_at_poses(*gt_extrinsics(dataset))
    return dataset


def _train_stage(run: _Run, stage: int, first: int, n: int) -> bool:
    """The steps of one stage from where the run is, each logged, validated and checkpointed when due.
    False when the time limit stopped the run inside the stage."""
    config = run.config
    optimizer, scheduler = _start_stage(run, stage, n)
    window: deque[float] = deque(maxlen=config.select_window)  # the training detection loss
    detection_only = config.stages == 2 and stage == 1
    for step in range(max(run.start, first), first + n):
        lr, seconds, data_seconds = _step(run, optimizer, scheduler, step, detection_only)
        row = {"step": step + 1, "stage": stage, "lr": lr, "seconds": round(seconds, 4)}
        run.log.write(row | {"data_seconds": round(data_seconds, 4), **run.losses})
        window.append(sum(run.losses.get(k, 0.0) for k in DETECTION_LOSSES))
        run.done = step + 1
        stop = _out_of_time(run)
        if run.done in run.at_step:
            _validate(run, *run.at_step[run.done], window)
        elif stop and config.valid_curve:
            _validate(run, stage, "curve", window)
        if run.done % config.checkpoint_every == 0 or run.done == config.steps or stop:
            _save_checkpoint(run, optimizer, scheduler, stage)
        run.emit(TrainProgress(run.done, config.steps, stage, lr, run.losses, seconds, data_seconds))
        if stop:
            run.emit(TrainStatus(f"time limit of {config.max_seconds:.0f} s: stopped after step {run.done}"))
            break
    return run.done >= first + n


def _start_stage(run: _Run, stage: int, n: int) -> tuple[torch.optim.Optimizer, Any]:
    """The stage's optimizer and schedule: the resumed ones in the checkpoint's stage; stage 2 starts
    from the stage-1 best weights."""
    optimizer, scheduler = _optimizer(run.model, run.config, n)
    if run.resumed is not None and run.resumed["stage"] == stage:
        optimizer.load_state_dict(run.resumed["optimizer"])
        scheduler.load_state_dict(run.resumed["scheduler"])
    elif stage == 2:
        state = run.best_state or _stage1_best_weights(run.out / "stage1_best.pt")
        run.model.load_state_dict(state)
    return optimizer, scheduler


def _step(run: _Run, optimizer, scheduler, step: int, detection_only: bool) -> tuple[float, float, float]:
    """One optimizer step on the next batch; sets `run.losses`. (learning rate, seconds, data seconds)"""
    tic = time.perf_counter()
    images, targets = _to_device(*next(run.batches), run.device)
    data_seconds = time.perf_counter() - tic
    loss_dict = _losses(run, images, targets, step)
    total = sum(v for k, v in loss_dict.items() if not (detection_only and _motion_term(k, run.config)))
    lr = optimizer.param_groups[0]["lr"]
    optimizer.zero_grad(set_to_none=True)
    run.scaler.scale(total).backward()
    if run.config.grad_clip is not None:
        run.scaler.unscale_(optimizer)
        torch.nn.utils.clip_grad_norm_(run.model.parameters(), run.config.grad_clip)
    run.scaler.step(optimizer)
    run.scaler.update()
    scheduler.step()
    run.losses = {"loss": total.item(), **{k: v.item() for k, v in sorted(loss_dict.items())}}
    return lr, time.perf_counter() - tic, data_seconds


def _motion_term(key: str, config: TrainConfig) -> bool:
    """Whether a loss term is one that stage 1 (detection only) leaves out: the motion terms, and the extrinsic
    unless `extrinsic_in_stage1` (an image-level head that needs no detection)."""
    if key == "loss_motion_extrinsic" and config.extrinsic_in_stage1:
        return False
    return key.startswith("loss_motion_")


def _losses(run: _Run, images: list, targets: list, step: int) -> dict[str, torch.Tensor]:
    """The model's float32 loss terms; a non-finite one stops the run."""
    with torch.autocast(run.device.type, dtype=run.amp_dtype, enabled=run.amp):
        loss_dict = run.model(images, targets)
    loss_dict = {k: v.float() for k, v in loss_dict.items()}
    for name, value in loss_dict.items():
        if not torch.isfinite(value):
            raise NonFiniteLossError(f"non-finite loss at step {step + 1}: {name} = {value.item()}")
    return loss_dict


def _out_of_time(run: _Run) -> bool:
    limit = run.config.max_seconds
    return limit is not None and time.perf_counter() - run.t_start >= limit and run.done < run.config.steps


def _validate(run: _Run, stage: int, purpose: str, window: deque[float]) -> None:
    """Score the model after `run.done` steps; a 'select' point may make it the stage-1 best."""
    metrics, seconds, score, metric = _score(run, purpose, window)
    best = run.best
    is_best = purpose == "select" and (best is None or best["score"] is None or score > best["score"])
    if is_best:
        run.best = {"score": score, "step": run.done, "metric": metric}
        run.best_state = {k: v.detach().to("cpu", copy=True) for k, v in run.model.state_dict().items()}
        _write_stage1_best(run)
    if metrics is not None:
        images = len(run.validator.indices)
        run.vlog.write(
            {"step": run.done, "stage": stage, "purpose": purpose, "images": images, "seconds": round(seconds, 3)}
            | {k: metrics[k] for k in VALID_METRICS}
            | {"best": int(is_best)}
        )
        run.emit(ValidationDone(run.done, stage, purpose, images, seconds, metrics, is_best))


def _write_stage1_best(run: _Run) -> None:
    """stage1_best.pt: the best stage-1 weights with what `opdsynth evaluate` needs to build their model."""
    save_atomic(
        run.out / "stage1_best.pt",
        {
            "model": run.best_state,
            "step": run.done,
            "stage": 1,
            "config": _config_dict(run.config),
            "model_config": run.model_config.to_dict(),
            "channel_mean": list(run.model_config.mean),
            "channel_std": list(run.model_config.std),
            "stage1_best": run.best,
        },
    )


def _stage1_best_weights(path: Path) -> dict[str, torch.Tensor]:
    """The weights of a stage1_best.pt: a weights-only checkpoint, or (runs before 2026-12-25) a bare state dict."""
    saved = torch.load(path, map_location="cpu", weights_only=True)
    return saved["model"] if isinstance(saved.get("model"), dict) else saved


def _score(
    run: _Run, purpose: str, window: deque[float]
) -> tuple[dict[str, float | None] | None, float, float | None, str]:
    """(metrics on the valid subset or None, their seconds, the selection score, what the score is)"""
    if purpose == "select" and run.only_candidate:
        return None, 0.0, None, "the only candidate: stage 1 is shorter than two selection intervals"
    if not run.validator.available:
        return None, 0.0, -sum(window) / max(len(window), 1), "-train det loss"
    tic = time.perf_counter()
    metrics = run.validator(run.model)
    run.model.train()
    return metrics, time.perf_counter() - tic, metrics["PDet"] or 0.0, "valid PDet"


def _save_checkpoint(run: _Run, optimizer, scheduler, stage: int) -> None:
    """checkpoint.pt, written whole, and `run.kept` naming it: Ctrl-C, SIGTERM and a dead loader worker's SIGCHLD
    wait until both are done, so the stop line never names an older step than the file on disk holds."""
    path = run.out / "checkpoint.pt"
    with held_signals(_HELD_WHILE_SAVING):
        _write_checkpoint(run, path, optimizer, scheduler, stage)
        run.kept = (path, run.done)


def _write_checkpoint(run: _Run, path: Path, optimizer, scheduler, stage: int) -> None:
    save_atomic(
        path,
        {
            "model": run.model.state_dict(),
            "optimizer": optimizer.state_dict(),
            "scheduler": scheduler.state_dict(),
            "scaler": run.scaler.state_dict(),
            "step": run.done,
            "stage": stage,
            "config": _config_dict(run.config),
            "model_config": run.model_config.to_dict(),
            "channel_mean": list(run.model_config.mean),
            "channel_std": list(run.model_config.std),
            "stage1_best": run.best,
            "rng_state": torch.get_rng_state(),
        },
    )
