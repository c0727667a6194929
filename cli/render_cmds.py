"""Render commands: render, merge, validate, make-backgrounds."""

from __future__ import annotations

from collections import Counter
from dataclasses import replace
from pathlib import Path

import typer
from rich.console import Console

from .errors import dataset_folder, output_folder
from .options import build_config, command, refuse_unread, select
from .output import Reporter, plain_table, say
from .render_options import RENDER_OPTIONS, read_names, rows_of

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


def _run_config(v: dict, kind: type):
    """The RunConfig of the parsed options, whose job is a `kind` (ObjectsJob | ScenesJob) of the render settings
    it reads; --views is the cameras per object or per scene state."""
    from opdsynth.batch.config import RunConfig, ScenesJob
    from opdsynth.render.plan import RenderConfig
    from opdsynth.render.randomize import randomize_config

    shard = _parse_shard(v["shard"])
    run = {"shard": shard, "merge": shard is None}
    looks = randomize_config(v["randomize"], v["randomize_file"], v["keep_exact_depth"], v["envmaps"])
    render = build_config(RenderConfig, select(rows_of(RenderConfig), read_names(kind)), v, randomize=looks)
    if kind is ScenesJob:
        own = {"config__render": render, "config__views": v["views"], "count": v["scenes"]}
    else:
        own = {"render": replace(render, views=v["views"])}
    job = build_config(kind, rows_of(kind), v, **own)
    return build_config(RunConfig, rows_of(RunConfig), v, job=job, **run)


@command(RENDER_OPTIONS)
def render_cmd(v: dict) -> None:
    """Render articulated objects (or rooms of them: --scenes N) to an OPD-compatible COCO dataset."""
    from opdsynth.batch.config import ObjectsJob, ScenesJob
    from opdsynth.batch.runner import Terminated, run_dataset, sigterm_raises

    kind = ScenesJob if v["scenes"] else ObjectsJob
    why = f"by a scene run (--scenes {v['scenes']})" if v["scenes"] else "by an object run (no --scenes)"
    refuse_unread(RENDER_OPTIONS, v, read_names(kind), why)
    cfg = _run_config(v, kind)
    output_folder("--out", v["out"])
    if v["scenes"] or v["randomize"] == "full":
        _build_look_cache()
    progress = RunProgress(kind.name)
    try:
        with sigterm_raises(), progress.reporter:
            report = run_dataset(cfg, progress.on_plan, progress.on_result)
    except (KeyboardInterrupt, Terminated) as e:
        raise typer.Exit(_stopped(v["out"], e)) from None
    _summary(report, cfg.out)
    if v["h5"] and cfg.merge:
        from opdsynth.dataset.h5export import export_h5

        say(console, f"h5: {', '.join(str(p) for p in export_h5(cfg.out))}")
    if report.failed:
        raise typer.Exit(1)


def _build_look_cache() -> None:
    """Scenes and `--randomize full` read textures, environment maps and shader folders that are made once and
    kept (render/look_cache.py): the first run makes them all, in a process of its own on every core, and says
    so."""
    import os
    import subprocess
    import sys

    from opdsynth.render import look_cache

    if look_cache.ready():
        return
    reporter = Reporter("look cache", "item", every=20, out=console)
    with reporter:
        reporter.message(f"building the look cache once: {look_cache.what()}")
        cmd = [sys.executable, "-m", "opdsynth.render.look_cache", "--workers", str(len(os.sched_getaffinity(0)))]
        with subprocess.Popen(cmd, stdout=subprocess.PIPE, text=True) as p:
            for line in p.stdout:
                count, _, name = line.strip().partition(" ")
                done, _, total = count.partition("/")
                if done.isdigit() and total.isdigit():
                    reporter.update(int(done), int(total), where=name)
        if p.returncode != 0:  # the run goes on: each renderer makes what it needs itself, as without the cache
            reporter.message(
                f"the look cache was not built (exit {p.returncode}); the renderers make it as they go"
            )


def _plural(kind: str) -> str:
    """A kind of task (dataset/runs.TASK_KINDS: object, scene) as a count of them is written: objects, scenes."""
    return f"{kind}s"


class RunProgress:
    """A run's progress (cli/output.Reporter: a bar on a terminal, plain lines elsewhere) and one line per
    finished scene or failed task. `kind`: its tasks' (object | scene)."""

    def __init__(self, kind: str):
        self.kind, self.images, self.done, self.total = kind, 0, 0, None
        self.reporter = Reporter(_plural(kind), kind, every=10, out=console)

    def on_plan(self, n_tasks: int, n_images: int) -> None:
        self.total = n_tasks
        self.reporter.message(f"rendering {n_tasks} {_plural(self.kind)}, up to {n_images} images")

    def on_result(self, r) -> None:
        from opdsynth.dataset.runs import SCENE

        self.done, self.images = self.done + 1, self.images + r.images
        name = f"{r.kind} {r.task_id}" + ("" if r.kind == SCENE else f" ({r.category})")
        if not r.ok:
            self.reporter.message(f"failed {name}: {r.error}")
        elif r.kind == SCENE:
            self.reporter.message(f"{name}: {r.images} images, {r.annotations} parts, {r.seconds:.1f} s")
        self.reporter.update(self.done, self.total, info=f"{self.images} images")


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
    args = [a for a in sys.argv[1:] if a != "--force"]  # resuming must not redo the complete tasks
    name = "Ctrl-C" if isinstance(e, KeyboardInterrupt) else "SIGTERM"
    say(
        console,
        ("stopped", "yellow"),
        f" by {name}: {complete} tasks complete in {out}; resume with: opdsynth {shlex.join(args)}",
    )
    return 130 if isinstance(e, KeyboardInterrupt) else 143


def _summary(report, out: Path) -> None:
    from opdsynth.assets.coverage import coverage_table

    done = report.rendered
    per = Counter()
    for r in done:
        per[(r.category, "tasks")] += 1
        per[(r.category, "images")] += r.images
        per[(r.category, "annotations")] += r.annotations
    cats = sorted({r.category for r in done})
    rows = [(c, per[(c, "tasks")], per[(c, "images")], per[(c, "annotations")]) for c in cats]
    rows.append(("total", len(done), sum(r.images for r in done), sum(r.annotations for r in done)))
    console.print(
        plain_table(("category", _plural(report.kind), "images", "annotations"), rows, title="render summary")
    )
    for r in report.left_out:
        say(console, (f"left out object {r.task_id}", "yellow"), f" ({r.category}): {r.error}")
    cov = coverage_table(report.coverage)
    console.print(plain_table(cov[0], cov[1:], title="coverage: objects found, kept, dropped by reason"))
    say(
        console,
        f"{len(done)} {_plural(report.kind)} rendered, {len(report.skipped)} already complete, {len(report.failed)} failed: "
        f"images per split {report.counts.images}; {report.seconds:.1f} s; report {report.report_path}",
    )
    for r in report.failed:
        say(console, "  ", (str(r.task_id), "red"), f" ({r.category}): {r.error}")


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
