"""`opdsynth train`, `opdsynth evaluate`, `opdsynth predict`: parse, build a config, call the library."""

from __future__ import annotations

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


def _fail(error: Exception) -> typer.Exit:
    err_console.print(f"[bold red]error:[/] {escape(str(error))}", soft_wrap=True)
    return typer.Exit(1)


def _progress() -> Progress:
    return Progress(
        TextColumn("[bold]{task.description}"),
        BarColumn(),
        MofNCompleteColumn(),
        TimeElapsedColumn(),
        TimeRemainingColumn(),
        TextColumn("{task.fields[info]}"),
        console=console,
        transient=False,
    )


def train(
    data: Path = typer.Option(..., "--data", help="dataset directory (opdsynth format)"),
    out: Path = typer.Option(..., "--out", help="run directory: checkpoint.pt, log.csv"),
    model: str = typer.Option("opdrcnn-c", help="opdrcnn-c | opdrcnn-o"),
    input: str = typer.Option("rgb", "--input", help="rgb | depth | rgbd"),
    steps: int = typer.Option(1000, help="training steps (both stages together)"),
    batch_size: int = typer.Option(2, help="images per step"),
    lr: float = typer.Option(0.001, help="base learning rate (SGD)"),
    stages: int = typer.Option(
        2,
        help="2 (the paper): detection only, then all losses from the best detection weights; 1: all losses from the start",
    ),
    device: str = typer.Option("cpu", help="cpu | cuda"),
    backbone: str = typer.Option("resnet50", help="resnet50 (paper) | resnet18 | resnet34 | resnet101"),
    pretrained: str = typer.Option(
        "none", help="none | coco | imagenet (torchvision cache) | PATH; never downloads"
    ),
    resume: Path | None = typer.Option(None, help="checkpoint (or run directory) to continue"),
    motion_weights: tuple[float, float, float] = typer.Option((1.0, 8.0, 8.0), help="type, axis, origin"),
    extrinsic_weight: float = typer.Option(15.0, help="OpdRcnn-O extrinsic loss weight"),
    state_head: bool = typer.Option(False, help="also predict open/closed (motion.isClosed)"),
    grad_clip: float | None = typer.Option(None, help="clip the gradient norm (off by default, as OPD)"),
    warmup_steps: int = typer.Option(500, help="linear warm-up steps (capped to the stage's steps)"),
    checkpoint_every: int = typer.Option(500, help="steps between checkpoints"),
    augment: bool = typer.Option(True, help="random flip, brightness and contrast"),
    num_workers: int = typer.Option(0, help="data loader workers"),
    seed: int = typer.Option(0),
) -> None:
    """Train OpdRcnn-C or OpdRcnn-O."""
    from opdsynth.train import NonFiniteLossError, TrainConfig
    from opdsynth.train import train as run_train

    config = TrainConfig(
        data_dir=data,
        out_dir=out,
        model=model,
        input=input,
        backbone=backbone,
        pretrained=pretrained,
        steps=steps,
        batch_size=batch_size,
        lr=lr,
        stages=stages,
        motion_weights=motion_weights,
        extrinsic_weight=extrinsic_weight,
        state_head=state_head,
        device=device,
        seed=seed,
        resume=resume,
        grad_clip=grad_clip,
        warmup_steps=warmup_steps,
        checkpoint_every=checkpoint_every,
        augment=augment,
        num_workers=num_workers,
    )
    with _progress() as bar:
        task = bar.add_task("train", total=steps, info="")

        def report(p) -> None:
            info = " ".join(f"{short}={p.losses[k]:.3f}" for k, short in SHOWN_LOSSES.items() if k in p.losses)
            bar.update(task, completed=p.step, description=f"stage {p.stage}", info=f"lr={p.lr:.2e} {info}")

        try:
            result = run_train(config, progress=report)
        except (ValueError, FileNotFoundError, NonFiniteLossError) as error:
            raise _fail(error) from error
    console.print(f"checkpoint: {result.checkpoint}")
    if result.stage1_best:
        b = result.stage1_best
        console.print(f"stage 2 started from step {b['step']} ({b['metric']} {b['score']:.3f})")


def _print_results(result: dict) -> None:
    from opdsynth.evaluation.evaluator import MOTION_METRICS, PART_METRICS

    def fmt(x) -> str:
        return "-" if x is None else f"{x:.1f}"

    table = Table(title=f"{result['source']} ({result['split']})")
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
    device: str = typer.Option("cpu"),
    seed: int = typer.Option(0, help="RandMot's seed"),
) -> None:
    """Part- and motion-averaged mAP (OPD's PDet, +M, +MA, +MAO, MDet, +MA, +MAO) and COCO AP."""
    from opdsynth.evaluation.evaluator import EvaluateConfig, run_evaluation

    config = EvaluateConfig(
        data_dir=data,
        split=split,
        checkpoint=checkpoint,
        predictions=predictions,
        baseline=baseline,
        out=out,
        device=device,
        seed=seed,
    )
    try:
        if checkpoint is None:
            result = run_evaluation(config)
        else:
            with _progress() as bar:
                task = bar.add_task("predict", total=None, info="")
                result = run_evaluation(config, lambda done, total: bar.update(task, completed=done, total=total))
    except (ValueError, FileNotFoundError, KeyError) as error:
        raise _fail(error) from error
    _print_results(result)
    if out is not None:
        console.print(f"metrics: {out}")


def predict(
    image: Path | None = typer.Argument(None, help="one RGB image to draw (else --data/--split)"),
    checkpoint: Path = typer.Option(..., help="checkpoint.pt or run directory"),
    out: Path = typer.Option(..., "--out", help="FILE.json for a split, FILE.png for an image"),
    data: Path | None = typer.Option(None, "--data", help="dataset directory"),
    split: str = typer.Option("test"),
    depth: Path | None = typer.Option(None, help="depth PNG (mm) of IMAGE, for depth/rgbd models"),
    device: str = typer.Option("cpu"),
    batch_size: int = typer.Option(2),
    fov: float = typer.Option(50.0, help="vertical field of view of IMAGE (degrees), to project axes"),
    score_threshold: float = typer.Option(0.5, help="parts drawn on IMAGE"),
) -> None:
    """Predict openable parts and motions: a COCO-results JSON for a split, or a drawn PNG for IMAGE."""
    from opdsynth.predict import PredictConfig, PredictImageConfig, predict_image, predict_split

    try:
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
            console.print(f"{len(records)} parts drawn into {out}")
            return
        if data is None:
            raise ValueError("give IMAGE or --data DIR (with --split)")
        config = PredictConfig(
            data_dir=data, checkpoint=checkpoint, split=split, out=out, device=device, batch_size=batch_size
        )
        with _progress() as bar:
            task = bar.add_task("predict", total=None, info="")
            records = predict_split(config, lambda done, total: bar.update(task, completed=done, total=total))
    except (ValueError, FileNotFoundError) as error:
        raise _fail(error) from error
    console.print(f"{len(records)} predictions written to {out}")


def register(app: typer.Typer) -> None:
    """Add this module's commands to the app."""
    app.command("train")(train)
    app.command("evaluate")(evaluate)
    app.command("predict")(predict)
