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

from .errors import dataset_folder, output_folder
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
    randomize: str = typer.Option(
        "none", "--randomize", help="none | light | full (light, materials, sensor depth); labels never change."
    ),
    randomize_file: Path = typer.Option(None, "--randomize-file", help="JSON ranges over the --randomize preset."),
    keep_exact_depth: bool = typer.Option(
        False, "--keep-exact-depth", help="With depth noise, also write the exact depth to depth_exact/."
    ),
    envmaps: Path = typer.Option(
        None, "--envmaps", help="Folder of environment maps (.ktx, lat-long images) for --randomize full."
    ),
    shader: str = typer.Option("default", "--shader", help="default (raster) | rt (ray tracing: a GPU feature)."),
    spp: int = typer.Option(2, "--spp", help="Ray-tracing samples per pixel (--shader rt)."),
    scenes: int = typer.Option(0, "--scenes", help="Render N rooms of 2-5 of the objects instead."),
    flavour: str = typer.Option("opd", "--flavour", help="Scenes: opd (OPD's loader) | opdmulti (OPDMulti's)."),
    camera: str = typer.Option(None, "--camera", help="Scenes: default (--size square) | opdmulti (256 x 192)."),
    min_part_frac: float = typer.Option(
        None, "--min-part-frac", help="Scenes: share of the image a part needs (default 0.005; opdmulti 0.05)."
    ),
) -> None:
    """Render articulated objects to an OPD-compatible COCO dataset."""
    from opdsynth.batch.runner import RunConfig, Terminated, run_render, sigterm_raises
    from opdsynth.render.plan import RenderConfig
    from opdsynth.render.randomize import randomize_config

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
            randomize=randomize_config(randomize, randomize_file, keep_exact_depth, envmaps),
            shader=shader,
            spp=spp,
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
        error(console, e)
        raise typer.Exit(2) from None
    output_folder("--out", out)
    if scenes:
        _render_scenes(cfg, scenes, flavour, camera, min_part_frac, h5)
        return
    if (flavour, camera, min_part_frac) != ("opd", None, None):
        error(console, "--flavour, --camera and --min-part-frac are options of --scenes N")
        raise typer.Exit(2)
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
        with sigterm_raises(), progress:
            report = run_render(cfg, on_plan, on_result)
    except (ValueError, RuntimeError) as e:
        error(console, e)
        raise typer.Exit(2) from None
    except (KeyboardInterrupt, Terminated) as e:
        raise typer.Exit(_stopped(out, e)) from None
    _summary(report)
    if h5 and cfg.merge:
        from opdsynth.dataset.h5export import export_h5

        say(console, f"h5: {', '.join(str(p) for p in export_h5(out))}")
    if report.failed:
        raise typer.Exit(1)


def _render_scenes(
    cfg, count: int, flavour: str, camera: str | None, min_part_frac: float | None, h5: bool
) -> None:
    """--scenes N: rooms of several of the resolved objects (opdsynth/scenes/), one task per scene through the
    same executors as objects (--workers, --executor, --shard, --force, --timeout); complete scenes are skipped."""
    import json

    from opdsynth.assets.coverage import CoverageRow, coverage_table
    from opdsynth.batch.runner import Terminated, run_scenes, sigterm_raises
    from opdsynth.scenes.pipeline import scene_report_path
    from opdsynth.scenes.plan import SceneConfig

    def on_scene(r) -> None:
        if r.skipped:
            return
        if not r.ok:
            say(console, (f"failed scene {r.model_id}", "red"), f": {r.error}")
            return
        say(console, f"scene {r.model_id}: {r.images} images, {r.annotations} parts, {r.seconds:.1f} s")

    try:
        scene_cfg = SceneConfig(
            render=cfg.render, views=cfg.render.views, flavour=flavour, camera=camera, min_part_frac=min_part_frac
        )
        with sigterm_raises():
            results = run_scenes(cfg, scene_cfg, count, progress=on_scene)
    except (ValueError, RuntimeError) as e:
        error(console, e)
        raise typer.Exit(2) from None
    except (KeyboardInterrupt, Terminated) as e:
        raise typer.Exit(_stopped(cfg.out, e)) from None
    report = json.loads(scene_report_path(cfg.out, cfg.shard).read_text())
    for f in (f for f in report["failures"] if "model_id" in f):
        say(console, (f"left out object {f['model_id']}", "yellow"), f" ({f['category']}): {f['error']}")
    rows = [CoverageRow(c, v["found"], v["kept"], v["dropped"]) for c, v in report["coverage"]["per_category"].items()]  # fmt: skip
    cov = coverage_table(rows)
    console.print(plain_table(cov[0], cov[1:], title="coverage: objects found, kept, dropped by reason"))
    done = [r for r in results if r.ok and not r.skipped]
    failed = [r for r in results if not r.ok]
    say(
        console,
        f"{len(done)} scenes rendered, {sum(r.skipped for r in results)} already complete, {len(failed)} failed: "
        f"{sum(r.images for r in done)} images, {sum(r.annotations for r in done)} annotations in {cfg.out}",
    )
    if h5 and cfg.merge:
        from opdsynth.dataset.h5export import export_h5

        say(console, f"h5: {', '.join(str(p) for p in export_h5(cfg.out))}")
    if failed:
        raise typer.Exit(1)


def _stopped(out: Path, e: BaseException) -> int:
    """Ctrl-C or SIGTERM (the workers are already stopped): one line saying what is complete and the command
    that resumes; the exit code of the signal, 130 or 143."""
    import shlex
    import signal
    import sys

    from opdsynth.dataset.writer import DatasetPaths, shard_files

    try:
        signal.signal(signal.SIGINT, signal.SIG_IGN)  # a second Ctrl-C while this prints: no traceback
    except ValueError:
        pass  # not the main thread (an embedding caller): signals are not ours to change there
    complete = len(shard_files(DatasetPaths(out)))  # a shard, written last and atomically, marks one complete
    args = [a for a in sys.argv[1:] if a != "--force"]  # resuming must not redo the complete objects
    name = "Ctrl-C" if isinstance(e, KeyboardInterrupt) else "SIGTERM"
    say(
        console,
        ("stopped", "yellow"),
        f" by {name}: {complete} objects complete in {out}; resume with: opdsynth {shlex.join(args)}",
    )
    return 130 if isinstance(e, KeyboardInterrupt) else 143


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
    from opdsynth.dataset.obj_info import merge_obj_info
    from opdsynth.dataset.writer import merge_shards

    counts = merge_shards(dataset_folder(out, need="shards"))
    merge_obj_info(out)  # scenes: obj_info.json from obj_info/ (nothing for objects)
    say(console, f"merged: images per split {counts.images}, annotations per split {counts.annotations}")


def validate_cmd(
    out: Path = typer.Argument(..., help="Dataset folder to check."),
    data_root: Path = typer.Option(
        None, "--data-root", help="Scenes: re-render every image from these objects and compare each mask."
    ),
) -> None:
    """Check a dataset; exit non-zero with a list of problems."""
    from opdsynth.dataset.validate import validate_dataset

    if not (out / "shards").is_dir():  # a partial dataset gets its list of problems; no dataset, one line
        dataset_folder(out)
    ok, problems = validate_dataset(out)
    if data_root is not None:
        from opdsynth.assets.relabel import relabel_parts
        from opdsynth.scenes.check import check_scene_renders

        records = {r.model_id: r for r in relabel_parts(data_root).objects}
        problems += check_scene_renders(out, records, data_root)
        ok = not problems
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

    paths = make_room_backgrounds(output_folder("--out", out), count, seed, size)
    say(console, f"wrote {len(paths)} backgrounds to {out}")


def register(app: typer.Typer) -> None:
    app.command("render")(render_cmd)
    app.command("merge")(merge_cmd)
    app.command("validate")(validate_cmd)
    app.command("make-backgrounds")(make_backgrounds_cmd)
