"""Asset commands: make-objects, relabel-parts, doctor."""

from __future__ import annotations

from pathlib import Path

import typer
from rich.console import Console
from rich.text import Text

from .errors import exit_with, output_file, output_folder
from .output import plain_table, say, stdout

console = Console(stderr=True)


def parse_ids(text: str | None) -> list[int] | None:
    """'7179,20279' or '7179 20279' -> ints; None or 'all' -> None (every object)."""
    if text is None or text.strip() in ("", "all"):
        return None
    try:
        return [int(t) for t in text.replace(",", " ").split()]
    except ValueError:
        raise ValueError(f"--objects {text!r}: expected integer model ids separated by commas, or 'all'") from None


def make_objects_cmd(
    count: int = typer.Option(11, "--count", "-n", help="How many objects (categories cycle through all 11)."),
    seed: int = typer.Option(0, "--seed", help="Same seed, same bytes."),
    out: Path = typer.Option(..., "--out", help="Folder that receives one PartNet-Mobility folder per object."),
    categories: str = typer.Option(None, "--categories", help="Comma-separated subset of the 11 categories."),
) -> None:
    """Write procedural objects in the PartNet-Mobility format."""
    from opdsynth.assets.procedural import make_objects

    cats = [c.strip() for c in categories.split(",")] if categories else None
    objs = make_objects(count, seed, output_folder("--out", out), cats)
    rows = [
        (o.model_id, o.category, ", ".join(f"{p.link_name}:{p.label}" for p in o.parts), len(o.distractor_links))
        for o in objs
    ]
    console.print(plain_table(("model", "category", "openable parts", "distractors"), rows))
    say(console, f"wrote {len(objs)} objects to {out}")


def relabel_parts_cmd(
    data_root: Path = typer.Option(..., "--data-root", help="Folder of PartNet-Mobility object folders."),
    objects: str = typer.Option(None, "--objects", help="Model ids (comma-separated) or 'all'."),
    overrides: Path = typer.Option(None, "--overrides", help="Reviewer decisions to merge (pass two)."),
    out: Path = typer.Option(Path("assets_manifest/manifest.json"), "--out", help="Manifest JSON to write."),
    label_table: Path = typer.Option(None, "--label-table", help="Per-category raw label table."),
    seed: int = typer.Option(0, "--seed", help="Seed of the object-level split."),
    review: Path = typer.Option(None, "--review", help="Also write a browser review page into this folder."),
) -> None:
    """Map raw PartNet labels to drawer/door/lid, find closed states, split by object, write the manifest."""
    from opdsynth.assets.relabel import relabel_parts

    def report(name: str, problem: str | None) -> None:
        if problem:
            say(console, (f"skipped {name}", "red"), ": ", problem)

    output_file("--out", out)
    if review is not None:
        output_folder("--review", review)
    manifest = relabel_parts(data_root, parse_ids(objects), overrides, label_table, seed, on_object=report)
    written = manifest.save(out)
    say(stdout, manifest.table_markdown())
    for o in manifest.objects:
        for f in o.flags:
            say(console, ("flag", "yellow"), f" {o.model_id}: ", f)
    for n in manifest.notes:
        say(console, ("note", "yellow"), ": ", n)
    say(console, "wrote " + ", ".join(str(p) for p in written))
    if review is not None:
        _write_review(manifest, review)
    if manifest.failures:
        raise typer.Exit(1)  # each failure is named above ("skipped ...")


def _write_review(manifest, review: Path) -> None:
    from opdsynth.inspect.review import write_review_page

    def rendered(model_id, problem) -> None:
        say(console, f"review: {model_id} ", *((("failed", "red"), f": {problem}") if problem else ("rendered",)))

    page = write_review_page(manifest, review, on_object=rendered)
    say(console, f"review page: {page}")


def doctor_cmd(
    no_render: bool = typer.Option(False, "--no-render", help="Skip the tiny test render."),
) -> None:
    """Check that rendering can work here, and say how to fix what is missing."""
    from opdsynth.doctor import run_doctor

    report = run_doctor(render=not no_render)
    rows = []
    for c in report.checks:
        status = Text("ok", "green") if c.ok else (Text("FAIL", "red") if c.fatal else Text("warn", "yellow"))
        rows.append((c.name, status, c.detail, "" if c.ok else (c.fix or "")))
    stdout.print(plain_table(("check", "status", "detail", "fix"), rows))
    if not report.can_render:
        raise exit_with("rendering cannot work here: run the fixes above", 1)


def register(app: typer.Typer) -> None:
    app.command("make-objects")(make_objects_cmd)
    app.command("relabel-parts")(relabel_parts_cmd)
    app.command("doctor")(doctor_cmd)
