"""Printing user data safely: paths, URDF names, labels and error texts are plain text, never rich markup.

A path such as `[/data/images/texture_0.jpg]` in an error is markup to rich (a closing tag) and crashed a whole
render batch. Every CLI message goes through `say` (styled labels, plain values) or `plain_table`.
"""

from __future__ import annotations

from collections.abc import Sequence

from rich.console import Console
from rich.table import Table
from rich.text import Text

Piece = str | tuple[str, str]  # plain text, or (text, style)


def line(*pieces: Piece) -> Text:
    """One line from plain strings and (text, style) pairs; no piece is parsed as markup."""
    return Text.assemble(*pieces)


def say(console: Console, *pieces: Piece) -> None:
    console.print(line(*pieces), soft_wrap=True)


def error(console: Console, message: object) -> None:
    say(console, ("error", "red"), ": ", str(message))


def plain_table(headers: Sequence[str], rows: Sequence[Sequence[object]], title: str | None = None) -> Table:
    """A rich table whose cells are plain text (a Text per cell), styled only by the caller's headers."""
    table = Table(*headers, title=title)
    for row in rows:
        table.add_row(*(cell if isinstance(cell, Text) else Text(str(cell)) for cell in row))
    return table
