"""Command options declared once: a table of `Opt` rows, each naming a config field, its flag, help and help panel.

The field's type and default come from the config dataclass (nested dataclasses by a dotted field, `"model.lr"`),
so a config field is written in two places only: the dataclass and its row. From the table:

- `command(options, config_class)(run)` gives the Typer command: one parameter per row (typer's
  `rich_help_panel` groups them in `--help`), and calls `run(values)` with the parsed values by option name
  (and under `GIVEN` the names of the options typed on the command line);
- `build_config(config_class, options, values, **fixed)` builds the config from those values (a row's `convert`
  turns a CLI value into the field's, e.g. minutes into seconds; None keeps the config's own default);
- `unread_flags(options, values, read)` names the flags that were set (differ from their default) but that the
  chosen path does not read, for one `error:` line (`refuse_unread`).

Types: anything Typer takes (int, float, str, Path, `X | None`, fixed tuples); a bool gives `--x/--no-x`; an
enum-like string lists its `choices` in the help and is checked by the library, whose error names the valid ones.
"""

from __future__ import annotations

import dataclasses
import functools
import inspect
import typing
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import typer

REQUIRED = ...  # a row whose option must be given
GIVEN = "__given__"  # key of the parsed values: the option names typed on the command line
_FROM_CONFIG = object()  # type or default: the config field's


@dataclass(frozen=True)
class Opt:
    name: str  # parameter name and key of the parsed values
    help: str
    panel: str | None = None  # the --help group
    field: str | None | object = _FROM_CONFIG  # dotted config field; default: `name`; None: no config field
    flag: str | None = None  # default: --name-with-dashes; "--x/--no-x" for an optional bool
    type: Any = _FROM_CONFIG
    default: Any = _FROM_CONFIG
    convert: Callable[[Any], Any] | None = None  # CLI value -> config value
    choices: Sequence[str] = ()
    argument: bool = False  # positional
    metavar: str | None = None
    of: type | None = None  # the config class of `field`, when not the command's

    @property
    def config_field(self) -> str | None:
        return self.name if self.field is _FROM_CONFIG else self.field  # type: ignore[return-value]

    @property
    def flag_name(self) -> str:
        return self.flag or "--" + self.name.replace("_", "-")

    @property
    def flag_label(self) -> str:
        """The flag as a user writes it (the positive one of a --x/--no-x pair; the metavar of an argument)."""
        if self.argument:
            return self.metavar or self.name.upper()
        return self.flag_name.split("/")[0]


def _field_of(config_class: type, path: str) -> tuple[Any, Any]:
    """(type, default) of a dotted field of a dataclass; the default is REQUIRED when the field has none."""
    cls: Any = config_class
    parts = path.split(".")
    for i, part in enumerate(parts):
        fields = {f.name: f for f in dataclasses.fields(cls)}
        if part not in fields:
            raise KeyError(
                f"{cls.__name__} has no field {part!r} (option field {path!r}); fields: {', '.join(fields)}"
            )
        f, hint = fields[part], typing.get_type_hints(cls)[part]
        if i == len(parts) - 1:
            if f.default is not dataclasses.MISSING:
                return hint, f.default
            if f.default_factory is not dataclasses.MISSING:
                return hint, f.default_factory()
            return hint, REQUIRED
        cls = hint
    raise AssertionError(path)


def resolved(opt: Opt, config_class: type | None) -> tuple[Any, Any]:
    """(type, default) of a row: its own, else its config field's."""
    field, config_class = opt.config_field, opt.of or config_class
    if (opt.type is _FROM_CONFIG or opt.default is _FROM_CONFIG) and (field is None or config_class is None):
        raise ValueError(f"option {opt.name}: no config field to take its type and default from")
    hint, default = (
        _field_of(config_class, field) if field is not None and config_class is not None else (None, None)
    )
    return (hint if opt.type is _FROM_CONFIG else opt.type), (
        default if opt.default is _FROM_CONFIG else opt.default
    )


def _parameter(opt: Opt, config_class: type | None) -> inspect.Parameter:
    hint, default = resolved(opt, config_class)
    help_text = opt.help + (f" ({' | '.join(opt.choices)})" if opt.choices else "")
    common = {"help": help_text, "rich_help_panel": opt.panel, "metavar": opt.metavar}
    flag = opt.flag_name
    if hint in (bool, bool | None) and "/" not in flag:  # a switch both ways, as typer makes of a bare bool
        flag = f"{flag}/--no-{flag[2:]}"
    info = typer.Argument(default, **common) if opt.argument else typer.Option(default, flag, **common)
    return inspect.Parameter(opt.name, inspect.Parameter.KEYWORD_ONLY, default=info, annotation=hint)


def command(
    options: Sequence[Opt], config_class: type | None = None, doc: str | None = None
) -> Callable[[Callable[[dict[str, Any]], Any]], Callable[..., Any]]:
    """A Typer command of `options` that calls the decorated `run(values)`; its docstring is the command's help."""
    names = [o.name for o in options]
    if len(set(names)) != len(names):
        raise ValueError(f"options declared twice: {sorted({n for n in names if names.count(n) > 1})}")
    parameters = [_parameter(o, config_class) for o in options]

    context = inspect.Parameter("_context", inspect.Parameter.KEYWORD_ONLY, annotation=typer.Context)

    def decorate(run: Callable[[dict[str, Any]], Any]) -> Callable[..., Any]:
        @functools.wraps(run)
        def typer_command(_context: typer.Context, **values: Any) -> Any:
            given = {n for n in names if getattr(_context.get_parameter_source(n), "name", None) == "COMMANDLINE"}
            return run({**values, GIVEN: given})

        typer_command.__signature__ = inspect.Signature([context, *parameters])  # type: ignore[attr-defined]
        typer_command.__annotations__ = {p.name: p.annotation for p in [context, *parameters]}
        typer_command.__doc__ = doc or run.__doc__
        del typer_command.__wrapped__  # typer reads the signature above, not run's
        return typer_command

    return decorate


def _set(tree: dict[str, Any], path: str, value: Any) -> None:
    head, _, rest = path.partition(".")
    if rest:
        _set(tree.setdefault(head, {}), rest, value)
    else:
        tree[head] = value


def _build(config_class: type, tree: Mapping[str, Any]) -> Any:
    hints = typing.get_type_hints(config_class)
    kwargs = {k: _build(hints[k], v) if isinstance(v, dict) and dataclasses.is_dataclass(hints[k]) else v
              for k, v in tree.items()}  # fmt: skip
    return config_class(**kwargs)


def select(options: Iterable[Opt], names: Iterable[str]) -> list[Opt]:
    """The rows of some option names (the ones one path of a command reads)."""
    keep = set(names)
    return [o for o in options if o.name in keep]


def build_config(config_class: type, options: Iterable[Opt], values: Mapping[str, Any], **fixed: Any) -> Any:
    """The config of the parsed `values`: each row's value (converted) at its field; a None value of a field whose
    config default is not None keeps that default; `fixed` sets (dotted, with `__` for `.`) fields outright. Every
    row must name a field of `config_class` (pass `select(...)` of the rows a path reads)."""
    tree: dict[str, Any] = {}
    for opt in options:
        field = opt.config_field
        if field is None or opt.name not in values:
            continue
        value = values[opt.name]
        if value is not None and opt.convert is not None:
            value = opt.convert(value)
        if value is None and _field_of(config_class, field)[1] is not None:
            continue
        _set(tree, field, value)
    for key, value in fixed.items():
        _set(tree, key.replace("__", "."), value)
    return _build(config_class, tree)


def unread_flags(
    options: Iterable[Opt], values: Mapping[str, Any], read: Iterable[str], config_class: type | None = None
) -> list[str]:
    """The flags of the rows not in `read` (option names) whose value differs from their default."""
    keep = set(read)
    return [
        o.flag_label
        for o in options
        if o.name not in keep and o.name in values and values[o.name] != resolved(o, config_class)[1]
    ]


def refuse_unread(
    options: Iterable[Opt],
    values: Mapping[str, Any],
    read: Iterable[str],
    why: str,
    config_class: type | None = None,
) -> None:
    """A ValueError (one `error:` line, exit 2) naming the set flags that the chosen path does not read."""
    flags = unread_flags(options, values, read, config_class)
    if flags:
        raise ValueError(f"{', '.join(flags)}: not read {why}")


def given_fields(options: Iterable[Opt], values: Mapping[str, Any]) -> set[str]:
    """The config fields of the rows whose option was typed on this command line (`values[GIVEN]`), not left
    at its default: a preset keeps those."""
    given = values.get(GIVEN, set())
    return {o.config_field for o in options if o.config_field is not None and o.name in given}


def int_list(flag: str) -> Callable[[str], tuple[int, ...]]:
    """A converter of a comma-separated option's integers; its ValueError names the flag and the value."""

    def convert(text: str) -> tuple[int, ...]:
        try:
            return tuple(int(t) for t in text.split(","))
        except ValueError:
            raise ValueError(f"{flag}: comma-separated integers, got {text!r}") from None

    return convert
