"""Printing user data safely: paths, URDF names, labels and error texts are plain text, never rich markup.

A path such as `[/data/images/texture_0.jpg]` in an error is markup to rich (a closing tag) and crashed a whole
render batch. Every CLI message goes through `say` (styled labels, plain values) or `plain_table`; the progress of a
long loop through `Reporter`.
"""

from __future__ import annotations

import time
from collections.abc import Sequence

from rich.console import Console
from rich.progress import (
    BarColumn,
    MofNCompleteColumn,
    Progress,
    TextColumn,
    TimeElapsedColumn,
    TimeRemainingColumn,
)
from rich.table import Table
from rich.text import Text

stdout = Console()  # results and progress; errors go to errors.console (stderr)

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


def _clock(seconds: float | None) -> str:
    if seconds is None or seconds != seconds or seconds == float("inf"):
        return "-:--:--"
    s = int(round(seconds))
    return f"{s // 3600}:{s % 3600 // 60:02d}:{s % 60:02d}"


class Reporter:
    """Progress of a long loop: a rich bar on a terminal; anywhere else (a pipe, a file, CI) a plain line
    for the first and last update and then every `every` units or `seconds` seconds, whichever comes
    first: done/total, what it is at, seconds per unit, elapsed time and ETA. Text carrying user data
    goes out as plain text, never as rich markup."""

    def __init__(self, label: str, unit: str, every: int = 10, seconds: float = 30.0, out: Console = stdout):
        self.label, self.unit, self.every, self.seconds, self.console = label, unit, max(1, every), seconds, out
        self.terminal = out.is_terminal
        self._bar: Progress | None = None
        self._task = None
        self._t0: float | None = None
        self._done0 = 0
        self._last_done = 0
        self._last_time = 0.0

    def __enter__(self) -> Reporter:
        if self.terminal:
            self._bar = Progress(
                TextColumn("{task.description}", markup=False),
                BarColumn(),
                MofNCompleteColumn(),
                TimeElapsedColumn(),
                TimeRemainingColumn(),
                TextColumn("{task.fields[info]}", markup=False),
                console=self.console,
                transient=False,
            )
            self._bar.__enter__()
            self._task = self._bar.add_task(self.label, total=None, info="")
        return self

    def __exit__(self, *exc) -> None:
        if self._bar is not None:
            self._bar.__exit__(*exc)

    def message(self, text: str) -> None:
        target = self._bar.console if self._bar is not None else self.console
        say(target, text)
        target.file.flush()

    def update(self, done: int, total: int | None, where: str = "", info: str = "") -> None:
        now = time.monotonic()
        if self._t0 is None:  # the rate counts from the first update, so start-up costs are not in the ETA
            self._t0, self._done0, self._last_time = now, done, now
            first = True
        else:
            first = False
        elapsed = now - self._t0
        rate = elapsed / (done - self._done0) if done > self._done0 else None
        eta = rate * (total - done) if rate is not None and total is not None else None
        if self._bar is not None:
            self._bar.update(self._task, completed=done, total=total, description=where or self.label, info=info)
            return
        last = total is not None and done >= total
        if not (first or last or done - self._last_done >= self.every or now - self._last_time >= self.seconds):
            return
        self._last_done, self._last_time = done, now
        per = f"{rate:.2f} s/{self.unit}" if rate is not None else f"- s/{self.unit}"
        parts = [f"{self.label} {done}/{total if total is not None else '?'} {self.unit}s", where, info, per]
        parts.append(f"elapsed {_clock(elapsed)} ETA {_clock(eta) if eta is not None else '-:--:--'}")
        self.message(" | ".join(p for p in parts if p))
