"""Inspection commands: preview (a contact sheet), stats (the dataset tables), review-serve."""

from __future__ import annotations

from pathlib import Path

import typer
from rich.console import Console

from .errors import output_file, output_folder
from .output import say, stdout

console = Console(stderr=True)


def preview_cmd(
    root: Path = typer.Argument(..., metavar="DIR", help="A rendered dataset (the --out of `opdsynth render`)."),
    out: Path = typer.Option(..., "--out", help="The contact sheet PNG to write."),
    split: str = typer.Option("valid", "--split", help="train, valid or test."),
    n: int = typer.Option(16, "--n", help="How many images."),
    predictions: Path = typer.Option(
        None,
        "--predictions",
        help="Prediction records (JSON list) of this split: truth and prediction side by side.",
    ),
    seed: int = typer.Option(0, "--seed", help="Which images (same seed, same sheet)."),
    min_score: float = typer.Option(0.5, "--min-score", help="Predictions below this score are not drawn."),
    tile: int = typer.Option(256, "--tile", help="Tile size in pixels."),
    compare: list[Path] = typer.Option(
        None,
        "--compare",
        help="Datasets of the same images (e.g. --randomize full): colour and depth side by side.",
    ),
) -> None:
    """Draw images of a split with their part masks, labels and motion axes into one PNG."""
    from opdsynth.inspect.preview import CompareConfig, PreviewConfig, write_compare, write_preview

    if compare:
        result = write_compare(CompareConfig((root, *compare), output_file("--out", out), split, n, seed, tile))
        say(
            console,
            f"wrote {result.path}: {result.rows} x {result.cols} tiles, {result.width} x {result.height} px",
        )
        return
    result = write_preview(
        PreviewConfig(root, output_file("--out", out), split, n, seed, predictions, min_score, tile)
    )
    say(console, f"wrote {result.path}: {result.rows} x {result.cols} cells, {result.width} x {result.height} px")


def stats_cmd(
    root: Path = typer.Argument(..., metavar="DIR", help="A rendered dataset."),
    out_dir: Path = typer.Option(
        None, "--out-dir", help="Where stats.md, stats.json, compositions.png go (default: the dataset folder)."
    ),
) -> None:
    """OPD's dataset tables (objects, parts, images; part and motion types) and a part-composition chart."""
    from opdsynth.inspect.stats import stats_markdown, write_stats

    stats, paths = write_stats(root, out_dir if out_dir is None else output_folder("--out-dir", out_dir))
    say(stdout, stats_markdown(stats))
    say(console, "wrote " + ", ".join(str(p) for p in paths.values()))


def review_serve_cmd(
    review_dir: Path = typer.Argument(..., metavar="DIR", help="The folder of `relabel-parts --review DIR`."),
    port: int = typer.Option(8765, "--port", help="Port on 127.0.0.1 (0: any free port)."),
) -> None:
    """Serve the review page on 127.0.0.1; its save button then also writes DIR/overrides.json."""
    from opdsynth.inspect.review import OVERRIDES_NAME, serve_review

    def ready(url: str) -> None:
        say(console, f"review page: {url}  (saves go to {review_dir / OVERRIDES_NAME}; Ctrl-C stops)")

    try:
        serve_review(review_dir, port, on_ready=ready)  # bad input: errors.handle_errors' one line, exit 2
    except KeyboardInterrupt:  # how the page is stopped (its line says so); every save is already on disk
        pass


def register(app: typer.Typer) -> None:
    """Add this module's commands to the app."""
    app.command("preview")(preview_cmd)
    app.command("stats")(stats_cmd)
    app.command("review-serve")(review_serve_cmd)
