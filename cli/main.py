"""The `opdsynth` command: a thin Typer app. Each command group lives in its own module."""

from __future__ import annotations

import typer

from . import assets_cmds, inspect_cmds, render_cmds, train_cmds
from .errors import handle_all
from .output import say, stdout

app = typer.Typer(
    name="opdsynth",
    help="Synthetic data of openable parts (OPDSynth-style) and a bundled OpdRcnn trainer.",
    no_args_is_help=True,
    pretty_exceptions_enable=False,
)


def _version(show: bool) -> None:
    if show:
        from opdsynth import __version__

        say(stdout, f"opdsynth {__version__}")
        raise typer.Exit()


@app.callback()
def _root(
    version: bool = typer.Option(
        False, "--version", callback=_version, is_eager=True, help="Print the version (report.json's) and exit."
    ),
) -> None:
    """Synthetic data of openable parts (OPDSynth-style) and a bundled OpdRcnn trainer."""


for module in (assets_cmds, render_cmds, train_cmds, inspect_cmds):
    module.register(app)
handle_all(app)  # bad input: one `error:` line and exit 2 in every command


def main() -> None:
    app()


if __name__ == "__main__":
    main()
