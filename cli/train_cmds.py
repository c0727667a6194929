"""`opdsynth train`, `opdsynth evaluate`, `opdsynth predict`: parse, build a config, call the library."""

from __future__ import annotations

import time
from pathlib import Path

import typer
from rich.console import Console
from rich.markup import escape
from rich.progress import (
    BarColumn,
    MofNCompleteColumn,
    Progress,
    TextColumn,
    TimeElapsedColumn,
    TimeRemainingColumn,
)
from rich.table import Table

from .errors import output_file, output_folder

console = Console()
err_console = Console(stderr=True)

SHOWN_LOSSES = {
    "loss": "loss",
    "loss_classifier": "cls",
    "loss_mask": "mask",
    "loss_motion_type": "type",
    "loss_motion_axis": "axis",
    "loss_motion_origin": "orig",
    "loss_motion_extrinsic": "extr",
}


def _fail(error: Exception, code: int = 2) -> typer.Exit:
    """One `error:` line; exit 2 (bad input) unless told otherwise."""
    err_console.print(f"[bold red]error:[/] {escape(str(error))}", soft_wrap=True)
    return typer.Exit(code)


def _stopped(label: str, error: BaseException, code: int) -> typer.Exit:
    """One line for a run that stopped early (the library's message names the kept checkpoint) and how
    to continue it."""
    text = str(error) if str(error) else "stopped before the first step; no checkpoint was written yet"
    if (checkpoint := getattr(error, "checkpoint", None)) is not None:
        text += f"; rerun with --resume {checkpoint} to continue"
    err_console.print(f"[bold red]{label}:[/] {escape(text)}", soft_wrap=True)
    return typer.Exit(code)


def _clock(seconds: float | None) -> str:
    if seconds is None or seconds != seconds or seconds == float("inf"):
        return "-:--:--"
    s = int(round(seconds))
    return f"{s // 3600}:{s % 3600 // 60:02d}:{s % 60:02d}"


class Reporter:
    """Progress of a long loop: a rich bar on a terminal; anywhere else (a pipe, a file, CI) a plain line
    for the first and last update and then every `every` units or `seconds` seconds, whichever comes
    first: done/total, what it is at, seconds per unit, elapsed time and ETA. Text carrying user data
    goes out as plain text, never as rich markup."""

    def __init__(self, label: str, unit: str, every: int = 10, seconds: float = 30.0, out: Console = console):
        self.label, self.unit, self.every, self.seconds, self.console = label, unit, max(1, every), seconds, out
        self.terminal = out.is_terminal
        self._bar: Progress | None = None
        self._task = None
        self._t0: float | None = None
        self._done0 = 0
        self._last_done = 0
        self._last_time = 0.0

    def __enter__(self) -> Reporter:
        if self.terminal:
            self._bar = Progress(
                TextColumn("{task.description}", markup=False),
                BarColumn(),
                MofNCompleteColumn(),
                TimeElapsedColumn(),
                TimeRemainingColumn(),
                TextColumn("{task.fields[info]}", markup=False),
                console=self.console,
                transient=False,
            )
            self._bar.__enter__()
            self._task = self._bar.add_task(self.label, total=None, info="")
        return self

    def __exit__(self, *exc) -> None:
        if self._bar is not None:
            self._bar.__exit__(*exc)

    def message(self, text: str) -> None:
        target = self._bar.console if self._bar is not None else self.console
        target.print(text, markup=False, highlight=False, soft_wrap=True)
        target.file.flush()

    def update(self, done: int, total: int | None, where: str = "", info: str = "") -> None:
        now = time.monotonic()
        if self._t0 is None:  # the rate counts from the first update, so start-up costs are not in the ETA
            self._t0, self._done0, self._last_time = now, done, now
            first = True
        else:
            first = False
        elapsed = now - self._t0
        rate = elapsed / (done - self._done0) if done > self._done0 else None
        eta = rate * (total - done) if rate is not None and total is not None else None
        if self._bar is not None:
            self._bar.update(self._task, completed=done, total=total, description=where or self.label, info=info)
            return
        last = total is not None and done >= total
        if not (first or last or done - self._last_done >= self.every or now - self._last_time >= self.seconds):
            return
        self._last_done, self._last_time = done, now
        per = f"{rate:.2f} s/{self.unit}" if rate is not None else f"- s/{self.unit}"
        parts = [f"{self.label} {done}/{total if total is not None else '?'} {self.unit}s", where, info, per]
        parts.append(f"elapsed {_clock(elapsed)} ETA {_clock(eta) if eta is not None else '-:--:--'}")
        self.message(" | ".join(p for p in parts if p))


def _image_progress(reporter: Reporter):
    return lambda done, total: reporter.update(done, total)


def _int_list(option: str, value: str) -> tuple[int, ...]:
    """A comma-separated option's integers; a ValueError names the option and the value."""
    try:
        return tuple(int(t) for t in value.split(","))
    except ValueError:
        raise ValueError(f"{option}: comma-separated integers, got {value!r}") from None


def train(
    data: Path = typer.Option(..., "--data", help="dataset directory (opdsynth format)"),
    out: Path = typer.Option(..., "--out", help="run directory: checkpoint.pt, log.csv, valid.csv"),
    model: str = typer.Option("opdrcnn-c", help="opdrcnn-c | opdrcnn-o"),
    input: str = typer.Option("rgb", "--input", help="rgb | depth | rgbd"),
    steps: int = typer.Option(1000, help="training steps (both stages together)"),
    batch_size: int = typer.Option(2, help="images per step"),
    lr: float = typer.Option(0.001, help="base learning rate"),
    optimizer: str = typer.Option("sgd", help="sgd (OPD's, momentum 0.9) | adamw (from scratch: far fewer steps)"),
    stages: int = typer.Option(
        2,
        help="2 (the paper): detection only, then all losses from the best detection weights; 1: all losses from the start",
    ),
    device: str = typer.Option("auto", help="auto (CUDA when available) | cpu | cuda | cuda:N"),
    amp: bool | None = typer.Option(None, "--amp/--no-amp", help="mixed precision (default: on with CUDA)"),
    backbone: str = typer.Option("resnet50", help="resnet50 (paper) | resnet18 | resnet34 | resnet101"),
    pretrained: str = typer.Option(
        "none", help="none | coco | imagenet (torchvision cache) | PATH; never downloads"
    ),
    fpn_channels: int = typer.Option(256, help="FPN width (256: torchvision's; 64-128 for CPU work)"),
    mask_head_channels: str = typer.Option(
        "256,256,256,256", help="mask head convolution widths (Mask R-CNN's; e.g. 64,64 for CPU work)"
    ),
    anchor_sizes: str | None = typer.Option(
        None, help="RPN anchor sizes in px, one per FPN level (default: OPD's 16,32,64,128,192)"
    ),
    representation_size: int = typer.Option(1024, help="box head width (1024; e.g. 256 for CPU work)"),
    box_batch_size: int = typer.Option(256, help="RoIs sampled per image for the box, mask and motion heads"),
    resume: Path | None = typer.Option(None, help="checkpoint (or run directory) to continue"),
    motion_weights: tuple[float, float, float] = typer.Option((1.0, 8.0, 8.0), help="type, axis, origin"),
    extrinsic_weight: float = typer.Option(15.0, help="OpdRcnn-O extrinsic loss weight"),
    state_head: bool = typer.Option(False, help="also predict open/closed (motion.isClosed)"),
    grad_clip: float | None = typer.Option(None, help="clip the gradient norm (off by default, as OPD)"),
    warmup_steps: int = typer.Option(500, help="linear warm-up steps (capped to the stage's steps)"),
    checkpoint_every: int = typer.Option(500, help="steps between checkpoints"),
    max_minutes: float | None = typer.Option(
        None, help="stop after this many minutes (checkpoint and, with --valid-curve, a last validation)"
    ),
    select_images: int = typer.Option(200, help="valid images (a fixed, seeded subset) that validation evaluates"),
    select_max: int = typer.Option(10, help="validations per run at most"),
    select_every: int = typer.Option(100, help="steps between two validations at least"),
    valid_curve: bool = typer.Option(False, help="also validate in stage 2 / a one-stage run (learning curve)"),
    augment: bool = typer.Option(True, help="random flip, brightness and contrast"),
    num_workers: int | None = typer.Option(
        None, help="data loader processes (default: half the cores, 1+ on CUDA)"
    ),
    log_every: int = typer.Option(10, help="without a terminal: a progress line every N steps (or 30 s)"),
    seed: int = typer.Option(0),
) -> None:
    """Train OpdRcnn-C or OpdRcnn-O."""
    from opdsynth.learn.train import (
        LoaderWorkerDied,
        NonFiniteLossError,
        TrainConfig,
        TrainProgress,
        TrainStatus,
        ValidationDone,
    )
    from opdsynth.learn.train import train as run_train

    try:
        output_folder("--out", out)
        mask_widths = _int_list("--mask-head-channels", mask_head_channels)
        anchors = None if anchor_sizes is None else _int_list("--anchor-sizes", anchor_sizes)
        config = TrainConfig(
            data_dir=data,
            out_dir=out,
            model=model,
            input=input,
            backbone=backbone,
            pretrained=pretrained,
            fpn_channels=fpn_channels,
            mask_head_channels=mask_widths,
            **({} if anchors is None else {"anchor_sizes": anchors}),
            representation_size=representation_size,
            box_batch_size_per_image=box_batch_size,
            steps=steps,
            batch_size=batch_size,
            lr=lr,
            optimizer=optimizer,
            stages=stages,
            motion_weights=motion_weights,
            extrinsic_weight=extrinsic_weight,
            state_head=state_head,
            device=device,
            amp=amp,
            seed=seed,
            resume=resume,
            grad_clip=grad_clip,
            warmup_steps=warmup_steps,
            checkpoint_every=checkpoint_every,
            max_seconds=None if max_minutes is None else 60.0 * max_minutes,
            select_images=select_images,
            select_max=select_max,
            select_every=select_every,
            valid_curve=valid_curve,
            augment=augment,
            num_workers=num_workers,
        )
        with Reporter("train", "step", every=log_every) as reporter:

            def report(event) -> None:
                if isinstance(event, TrainStatus):
                    reporter.message(event.message)
                elif isinstance(event, ValidationDone):
                    shown = "  ".join(
                        f"{k} {'-' if v is None else f'{v:.1f}'}" for k, v in event.metrics.items() if "+" not in k
                    )
                    reporter.message(
                        f"validation after step {event.step} ({event.purpose}): {shown} on {event.images} valid "
                        f"images in {event.seconds:.1f} s{' (new best)' if event.best else ''}"
                    )
                elif isinstance(event, TrainProgress):
                    p = event
                    info = " ".join(
                        f"{short} {p.losses[k]:.3f}" for k, short in SHOWN_LOSSES.items() if k in p.losses
                    )
                    reporter.update(p.step, p.total_steps, f"stage {p.stage}", f"lr {p.lr:.2e} {info}")

            result = run_train(config, progress=report)
    except (ValueError, FileNotFoundError, NonFiniteLossError) as error:
        raise _fail(error, 1 if isinstance(error, NonFiniteLossError) else 2) from error
    except LoaderWorkerDied as error:
        raise _stopped("error", error, 1) from None
    except KeyboardInterrupt as error:  # Ctrl-C: set-up (no checkpoint yet) or TrainInterrupted
        raise _stopped("interrupted", error, 130) from None
    console.print(f"checkpoint: {result.checkpoint} ({result.steps} steps)", markup=False, highlight=False)
    if result.stage1_best:
        b = result.stage1_best
        score = "" if b["score"] is None else f" {b['score']:.3f}"
        console.print(
            f"stage 2 started from step {b['step']} ({b['metric']}{score})", markup=False, soft_wrap=True
        )


def _print_results(result: dict) -> None:
    from opdsynth.learn.evaluation.evaluator import MOTION_METRICS, PART_METRICS

    def fmt(x) -> str:
        return "-" if x is None else f"{x:.1f}"

    table = Table(title=escape(f"{result['source']} ({result['split']})"))
    for name in ("", *PART_METRICS, *MOTION_METRICS):
        table.add_column(name, justify="right")
    table.add_row("all", *(fmt(result[k]) for k in PART_METRICS), *(fmt(result[k]) for k in MOTION_METRICS))
    for cat, row in result["per_category"].items():
        table.add_row(
            f"{cat} ({row['num_gt']})", *(fmt(row[k]) for k in PART_METRICS), *[""] * len(MOTION_METRICS)
        )
    for mtype, row in result["per_motion_type"].items():
        table.add_row(
            f"{mtype} ({row['num_gt']})", *[""] * len(PART_METRICS), *(fmt(row[k]) for k in MOTION_METRICS)
        )
    console.print(table)
    e = result["errors"]
    console.print(
        f"mean axis error {fmt(e['axis_deg_mean'])} deg over {e['num_axis']} typed matches; "
        f"mean origin error {e['origin_mean'] if e['origin_mean'] is None else round(e['origin_mean'], 3)}"
        f" x diagonal over {e['num_origin']}"
    )
    for kind, ap in result.get("coco", {}).items():
        console.print(f"COCO {kind}: AP {fmt(ap['AP'])}  AP50 {fmt(ap['AP50'])}  AP75 {fmt(ap['AP75'])}")


def evaluate(
    data: Path = typer.Option(..., "--data", help="dataset directory"),
    split: str = typer.Option("test", help="train | valid | test"),
    checkpoint: Path | None = typer.Option(None, help="predict with this checkpoint, then evaluate"),
    predictions: Path | None = typer.Option(None, help="a prediction JSON (opdsynth predict)"),
    baseline: str | None = typer.Option(
        None,
        help="randmot | mostfreq: replace the motion of the detections "
        "(of --predictions/--checkpoint, else the GT boxes)",
    ),
    out: Path | None = typer.Option(None, "--out", help="write all metrics as JSON"),
    device: str = typer.Option("auto", help="auto (CUDA when available) | cpu | cuda"),
    batch_size: int = typer.Option(4, help="images per forward pass (with --checkpoint)"),
    num_workers: int | None = typer.Option(None, help="image reader processes (default: automatic)"),
    seed: int = typer.Option(0, help="RandMot's seed"),
) -> None:
    """Part- and motion-averaged mAP (OPD's PDet, +M, +MA, +MAO, MDet, +MA, +MAO) and COCO AP."""
    from opdsynth.learn.evaluate import EvaluateConfig, run_evaluation

    if out is not None:
        output_file("--out", out)
    config = EvaluateConfig(
        data_dir=data,
        split=split,
        checkpoint=checkpoint,
        predictions=predictions,
        baseline=baseline,
        out=out,
        device=device,
        seed=seed,
        batch_size=batch_size,
        num_workers=num_workers,
    )
    try:
        if checkpoint is None:
            result = run_evaluation(config)
        else:
            with Reporter("predict", "image", every=50) as reporter:
                result = run_evaluation(config, _image_progress(reporter))
    except (ValueError, FileNotFoundError, KeyError) as error:
        raise _fail(error) from error
    _print_results(result)
    if out is not None:
        console.print(f"metrics: {out}", markup=False, highlight=False)


def predict(
    image: Path | None = typer.Argument(None, help="one RGB image to draw (else --data/--split)"),
    checkpoint: Path = typer.Option(..., help="checkpoint.pt or run directory"),
    out: Path = typer.Option(..., "--out", help="FILE.json for a split, FILE.png for an image"),
    data: Path | None = typer.Option(None, "--data", help="dataset directory"),
    split: str = typer.Option("test"),
    depth: Path | None = typer.Option(None, help="depth PNG (mm) of IMAGE, for depth/rgbd models"),
    device: str = typer.Option("auto", help="auto (CUDA when available) | cpu | cuda"),
    batch_size: int = typer.Option(4, help="images per forward pass"),
    num_workers: int | None = typer.Option(None, help="image reader processes (default: automatic)"),
    fov: float = typer.Option(50.0, help="vertical field of view of IMAGE (degrees), to project axes"),
    score_threshold: float = typer.Option(0.5, help="parts drawn on IMAGE"),
) -> None:
    """Predict openable parts and motions: a COCO-results JSON for a split, or a drawn PNG for IMAGE."""
    from opdsynth.learn.predict import PredictConfig, PredictImageConfig, predict_image, predict_split

    try:
        output_file("--out", out)
        if image is not None:
            records = predict_image(
                PredictImageConfig(
                    image=image,
                    checkpoint=checkpoint,
                    out=out,
                    depth=depth,
                    device=device,
                    fov_deg=fov,
                    score_threshold=score_threshold,
                )
            )
            console.print(f"{len(records)} parts drawn into {out}", markup=False, highlight=False)
            return
        if data is None:
            raise ValueError("give IMAGE or --data DIR (with --split)")
        config = PredictConfig(
            data_dir=data,
            checkpoint=checkpoint,
            split=split,
            out=out,
            device=device,
            batch_size=batch_size,
            num_workers=num_workers,
        )
        with Reporter("predict", "image", every=50) as reporter:
            records = predict_split(config, _image_progress(reporter))
    except (ValueError, FileNotFoundError) as error:
        raise _fail(error) from error
    console.print(f"{len(records)} predictions written to {out}", markup=False, highlight=False)


def register(app: typer.Typer) -> None:
    """Add this module's commands to the app."""
    app.command("train")(train)
    app.command("evaluate")(evaluate)
    app.command("predict")(predict)
