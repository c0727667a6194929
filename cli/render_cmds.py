"""Render commands: render, merge, validate, make-backgrounds."""

from __future__ import annotations

import os
from collections import Counter
from pathlib import Path

import typer
from rich.console import Console
from rich.progress import (
    BarColumn,
    MofNCompleteColumn,
    Progress,
    TextColumn,
    TimeElapsedColumn,
    TimeRemainingColumn,
)

from .output import error, plain_table, say

console = Console(stderr=True)


def _parse_shard(text: str | None) -> tuple[int, int] | None:
    if not text:
        return None
    try:
        i, n = (int(v) for v in text.split("/"))
    except ValueError:
        raise typer.BadParameter(f"--shard {text!r}: expected I/N, e.g. 0/4") from None
    if not 0 <= i < n:
        raise typer.BadParameter(f"--shard {text!r}: need 0 <= I < N")
    return i, n


def render_cmd(
    out: Path = typer.Option(..., "--out", help="Dataset folder to write."),
    data_root: Path = typer.Option(None, "--data-root", help="Folder of PartNet-Mobility objects."),
    manifest: Path = typer.Option(None, "--manifest", help="Manifest from relabel-parts (default: relabel now)."),
    objects: str = typer.Option("demo", "--objects", help="'demo' (opdsynth's own objects), 'all', or ids."),
    seed: int = typer.Option(0, "--seed"),
    workers: int = typer.Option(
        len(os.sched_getaffinity(0)), "--workers", help="Renderer processes; 0 = this process."
    ),
    executor: str = typer.Option("local", "--executor", help="local | ray"),
    ray_address: str = typer.Option(None, "--ray-address", help="Existing Ray cluster (default: start one)."),
    shard: str = typer.Option(None, "--shard", help="I/N: render the I-th of N slices of the objects (0-based)."),
    backgrounds: Path = typer.Option(None, "--backgrounds", help="Colour (+ _d depth) images; default: bundled."),
    views: int = typer.Option(5, "--views"),
    random_states: int = typer.Option(3, "--random-states"),
    backgrounds_per_image: int = typer.Option(4, "--backgrounds-per-image"),
    size: int = typer.Option(256, "--size"),
    supersample: int = typer.Option(1, "--supersample", help="Render RGB at N x size and downscale."),
    resample_views: bool = typer.Option(False, "--resample-views", help="New cameras for every state."),
    min_part_pixels: int = typer.Option(20, "--min-part-pixels"),
    rle: bool = typer.Option(False, "--rle", help="RLE masks instead of polygons."),
    demo_count: int = typer.Option(11, "--demo-count", help="Objects made for --objects demo."),
    timeout: float = typer.Option(900.0, "--timeout", help="Seconds per object before its worker is stopped."),
    force: bool = typer.Option(False, "--force", help="Re-render objects that are already complete."),
    max_mesh_mb: float = typer.Option(1024.0, "--max-mesh-mb", help="Skip objects whose meshes are larger."),
    encode_threads: int = typer.Option(2, "--encode-threads", help="PNG encoder threads per worker; 0 = inline."),
    h5: bool = typer.Option(False, "--h5", help="Also write the OPD h5 layout."),
    randomize_fixed_links: bool = typer.Option(
        False,
        "--randomize-fixed-links",
        help="Turn knobs, dials and wheels (continuous joints) to a seeded angle per object instead of 0.",
    ),
) -> None:
    """Render articulated objects to an OPD-compatible COCO dataset."""
    from opdsynth.batch.runner import RunConfig, run_render
    from opdsynth.render.plan import RenderConfig

    try:
        rcfg = RenderConfig(
            size=size,
            views=views,
            random_states=random_states,
            backgrounds_per_image=backgrounds_per_image,
            supersample=supersample,
            resample_views_per_state=resample_views,
            min_part_pixels=min_part_pixels,
            rle=rle,
            max_mesh_mb=max_mesh_mb,
            encode_threads=encode_threads,
            randomize_fixed_links=randomize_fixed_links,
        )
        cfg = RunConfig(
            out=out,
            render=rcfg,
            data_root=data_root,
            manifest=manifest,
            objects=objects,
            seed=seed,
            workers=workers,
            executor=executor,
            ray_address=ray_address,
            shard=_parse_shard(shard),
            backgrounds=backgrounds,
            force=force,
            timeout_s=timeout,
            demo_count=demo_count,
            merge=_parse_shard(shard) is None,
        )
    except ValueError as e:
        raise typer.BadParameter(str(e)) from None
    progress = Progress(
        TextColumn("[bold]{task.description}"),
        BarColumn(),
        MofNCompleteColumn(),
        TextColumn("{task.fields[images]} images {task.fields[rate]}"),
        TimeElapsedColumn(),
        TimeRemainingColumn(),
        console=console,
    )
    state = {"task": None, "images": 0, "t0": None}

    def on_plan(n_objects: int, n_images: int) -> None:
        import time

        state["t0"] = time.perf_counter()
        state["task"] = progress.add_task("objects", total=n_objects, images=0, rate="")
        say(console, f"rendering {n_objects} objects, up to {n_images} images")

    def on_result(r) -> None:
        import time

        state["images"] += r.images
        rate = state["images"] / max(time.perf_counter() - state["t0"], 1e-9)
        progress.update(state["task"], advance=1, images=state["images"], rate=f"({rate:.1f}/s)")
        if not r.ok:
            say(progress.console, (f"failed {r.model_id}", "red"), f" ({r.category}): {r.error}")

    try:
        with progress:
            report = run_render(cfg, on_plan, on_result)
    except (ValueError, RuntimeError) as e:
        error(console, e)
        raise typer.Exit(2) from None
    _summary(report)
    if h5 and cfg.merge:
        from opdsynth.dataset.h5export import export_h5

        say(console, f"h5: {', '.join(str(p) for p in export_h5(out))}")
    if report.failed:
        raise typer.Exit(1)


def _summary(report) -> None:
    from opdsynth.assets.coverage import coverage_table

    done = [r for r in report.results if r.ok and not r.skipped]
    skipped = [r for r in report.results if r.skipped]
    per = Counter()
    for r in done:
        per[(r.category, "objects")] += 1
        per[(r.category, "images")] += r.images
        per[(r.category, "annotations")] += r.annotations
    rows = [
        (cat, per[(cat, "objects")], per[(cat, "images")], per[(cat, "annotations")])
        for cat in sorted({r.category for r in done})
    ]
    rows.append(("total", len(done), sum(r.images for r in done), sum(r.annotations for r in done)))
    console.print(plain_table(("category", "objects", "images", "annotations"), rows, title="render summary"))
    cov = coverage_table(report.coverage)
    console.print(plain_table(cov[0], cov[1:], title="coverage: objects found, kept, dropped by reason"))
    say(
        console,
        f"{len(done)} rendered, {len(skipped)} already complete, {len(report.failed)} failed; "
        f"images per split {report.counts}; {report.seconds:.1f} s; report {report.report_path}",
    )
    for r in report.failed:
        say(console, "  ", (str(r.model_id), "red"), f" ({r.category}): {r.error}")


def merge_cmd(out: Path = typer.Argument(..., help="Dataset folder whose shards/ to merge.")) -> None:
    """Rebuild annotations/MotionNet_*.json and urdf-attr.json from the per-object shards."""
    from opdsynth.dataset.writer import merge_shards

    counts = merge_shards(out)
    say(console, f"merged: images per split {counts.images}, annotations per split {counts.annotations}")


def validate_cmd(out: Path = typer.Argument(..., help="Dataset folder to check.")) -> None:
    """Check a dataset; exit non-zero with a list of problems."""
    from opdsynth.dataset.validate import validate_dataset

    ok, problems = validate_dataset(out)
    for p in problems:
        say(console, ("problem", "red"), ": ", p)
    say(console, "dataset is valid" if ok else f"{len(problems)} problem(s)")
    if not ok:
        raise typer.Exit(1)


def make_backgrounds_cmd(
    out: Path = typer.Option(Path("backgrounds"), "--out"),
    count: int = typer.Option(12, "--count"),
    seed: int = typer.Option(0, "--seed"),
    size: int = typer.Option(384, "--size"),
) -> None:
    """Regenerate the bundled RGB-D room backgrounds with SAPIEN."""
    from opdsynth.render.backgrounds import make_room_backgrounds

    paths = make_room_backgrounds(out, count, seed, size)
    say(console, f"wrote {len(paths)} backgrounds to {out}")


def register(app: typer.Typer) -> None:
    app.command("render")(render_cmd)
    app.command("merge")(merge_cmd)
    app.command("validate")(validate_cmd)
    app.command("make-backgrounds")(make_backgrounds_cmd)
