"""The `opdsynth` command: a thin Typer app. Each command group lives in its own module."""

from __future__ import annotations

import typer

from . import assets_cmds, inspect_cmds, render_cmds, train_cmds
from .errors import handle_all

app = typer.Typer(
    name="opdsynth",
    help="Synthetic data of openable parts (OPDSynth-style) and a bundled OpdRcnn trainer.",
    no_args_is_help=True,
    pretty_exceptions_enable=False,
)

for module in (assets_cmds, render_cmds, train_cmds, inspect_cmds):
    module.register(app)
handle_all(app)  # bad input: one `error:` line and exit 2 in every command


def main() -> None:
    app()


if __name__ == "__main__":
    main()
