"""Options declared once, as rows (`Opt`), turned into a Typer command's parameters (`command_with`), grouped in
--help by panel; and the check that refuses a flag the chosen path does not read (`unread_flags`)."""

from __future__ import annotations

import functools
import inspect
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import typer


@dataclass(frozen=True)
class Opt:
    name: str  # the Python name: the key of the values dict the command body gets
    type: Any
    default: Any  # ... : required
    flag: str
    help: str
    panel: str
    reads: str | None = None  # the kind of run that reads it (e.g. "objects", "scenes"); None: every kind
    into: str | None = None  # "config.field" it sets (`fields_for`); None: the command reads it itself

    def parameter(self) -> inspect.Parameter:
        option = typer.Option(self.default, self.flag, help=self.help, rich_help_panel=self.panel)
        return inspect.Parameter(self.name, inspect.Parameter.KEYWORD_ONLY, default=option, annotation=self.type)


def command_with(options: Sequence[Opt], body: Callable[[typer.Context, dict[str, Any]], None]) -> Callable:
    """A Typer command whose parameters are `options` (and the context); it calls `body(ctx, values)`."""

    @functools.wraps(body)
    def command(ctx: typer.Context, **values: Any) -> None:
        body(ctx, values)

    ctx_param = inspect.Parameter("ctx", inspect.Parameter.POSITIONAL_OR_KEYWORD, annotation=typer.Context)
    command.__signature__ = inspect.Signature([ctx_param, *(o.parameter() for o in options)])
    command.__annotations__ = {"ctx": typer.Context, **{o.name: o.type for o in options}}
    del command.__wrapped__  # Typer reads the signature above, not body's
    return command


def given(ctx: typer.Context, name: str) -> bool:
    """Whether the user set option `name` (on the command line or through the environment), not its default."""
    source = ctx.get_parameter_source(name)  # click's ParameterSource (typer 0.2x carries its own click: by name)
    return source is not None and source.name not in ("DEFAULT", "DEFAULT_MAP")


def unread_flags(ctx: typer.Context, options: Sequence[Opt], kind: str) -> list[str]:
    """The flags the user set that a run of `kind` does not read."""
    return [o.flag for o in options if o.reads is not None and o.reads != kind and given(ctx, o.name)]


def fields_for(config: str, options: Sequence[Opt], values: dict[str, Any]) -> dict[str, Any]:
    """The fields of `config` (the part before the dot of each option's `into`) that the parsed values set."""
    out = {}
    for o in options:
        if o.into is not None and o.into.split(".")[0] == config:
            out[o.into.split(".")[1]] = values[o.name]
    return out
