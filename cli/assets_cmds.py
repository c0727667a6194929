"""Asset commands: make-objects, relabel-parts, doctor."""

from __future__ import annotations

from pathlib import Path

import typer
from rich.console import Console
from rich.table import Table

console = Console(stderr=True)


def parse_ids(text: str | None) -> list[int] | None:
    """'7179,20279' or '7179 20279' -> ints; None or 'all' -> None (every object)."""
    if text is None or text.strip() in ("", "all"):
        return None
    try:
        return [int(t) for t in text.replace(",", " ").split()]
    except ValueError:
        raise typer.BadParameter(f"{text!r}: expected integer model ids separated by commas, or 'all'") from None


def make_objects_cmd(
    count: int = typer.Option(11, "--count", "-n", help="How many objects (categories cycle through all 11)."),
    seed: int = typer.Option(0, "--seed", help="Same seed, same bytes."),
    out: Path = typer.Option(..., "--out", help="Folder that receives one PartNet-Mobility folder per object."),
    categories: str = typer.Option(None, "--categories", help="Comma-separated subset of the 11 categories."),
) -> None:
    """Write procedural objects in the PartNet-Mobility format."""
    from opdsynth.procedural import make_objects

    cats = [c.strip() for c in categories.split(",")] if categories else None
    try:
        objs = make_objects(count, seed, out, cats)
    except ValueError as e:
        raise typer.BadParameter(str(e)) from None
    table = Table("model", "category", "openable parts", "distractors")
    for o in objs:
        table.add_row(
            str(o.model_id),
            o.category,
            ", ".join(f"{p.link_name}:{p.label}" for p in o.parts),
            str(len(o.distractor_links)),
        )
    console.print(table)
    console.print(f"wrote {len(objs)} objects to {out}")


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
    from opdsynth.relabel import relabel_parts

    def report(name: str, error: str | None) -> None:
        if error:
            console.print(f"[red]skipped {name}[/red]: {error}")

    try:
        manifest = relabel_parts(data_root, parse_ids(objects), overrides, label_table, seed, on_object=report)
    except ValueError as e:
        console.print(f"[red]error[/red]: {e}")
        raise typer.Exit(2) from None
    written = manifest.save(out)
    typer.echo(manifest.table_markdown())
    for o in manifest.objects:
        for f in o.flags:
            console.print(f"[yellow]flag[/yellow] {o.model_id}: {f}")
    for n in manifest.notes:
        console.print(f"[yellow]note[/yellow]: {n}")
    console.print("wrote " + ", ".join(str(p) for p in written))
    if review is not None:
        from opdsynth.inspect.review import write_review_page

        def rendered(model_id, error) -> None:
            console.print(f"review: {model_id}" + (f" [red]failed[/red]: {error}" if error else " rendered"))

        page = write_review_page(manifest, review, on_object=rendered)
        console.print(f"review page: {page}")
    if manifest.failures:
        raise typer.Exit(1)


def doctor_cmd(
    no_render: bool = typer.Option(False, "--no-render", help="Skip the tiny test render."),
) -> None:
    """Check that rendering can work here, and say how to fix what is missing."""
    from opdsynth.doctor import run_doctor

    report = run_doctor(render=not no_render)
    table = Table("check", "status", "detail", "fix")
    for c in report.checks:
        status = "[green]ok[/green]" if c.ok else ("[red]FAIL[/red]" if c.fatal else "[yellow]warn[/yellow]")
        table.add_row(c.name, status, c.detail, "" if c.ok else (c.fix or ""))
    Console().print(table)
    if not report.can_render:
        Console().print("[red]rendering cannot work here[/red]: run the fixes above")
        raise typer.Exit(1)


def register(app: typer.Typer) -> None:
    app.command("make-objects")(make_objects_cmd)
    app.command("relabel-parts")(relabel_parts_cmd)
    app.command("doctor")(doctor_cmd)
