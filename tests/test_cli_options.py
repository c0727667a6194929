"""cli/options.py: options declared once over a config dataclass (nested fields, bools, Path, Optional, string
choices), the config built from the parsed values, and the refusal of flags that the chosen path does not read."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import pytest
import typer
from typer.testing import CliRunner

from opdsynth_cli.errors import handle_all
from opdsynth_cli.main import app
from opdsynth_cli.options import Opt, build_config, command, int_list, unread_flags


@dataclass(frozen=True)
class Inner:
    lr: float = 0.01
    sizes: tuple[int, ...] = (1, 2)


@dataclass(frozen=True)
class Outer:
    data_dir: Path
    mode: str = "fast"
    verbose: bool = False
    limit: int | None = None
    minutes_s: float | None = None
    inner: Inner = field(default_factory=Inner)


ROWS = (
    Opt("data", "input folder", "Input", field="data_dir", type=Path),
    Opt("mode", "how to run", "Run", choices=("fast", "slow")),
    Opt("verbose", "say more", "Run"),
    Opt("limit", "at most this many", "Run"),
    Opt(
        "minutes",
        "time limit",
        "Run",
        field="minutes_s",
        type=float | None,
        default=None,
        convert=lambda m: 60 * m,
    ),
    Opt("lr", "learning rate", "Inner", field="inner.lr"),
    Opt("sizes", "sizes", "Inner", field="inner.sizes", type=str, default="1,2", convert=int_list("--sizes")),
)


def _app(seen: list) -> typer.Typer:
    demo = typer.Typer()

    @command(ROWS, Outer)
    def run(values: dict) -> None:
        """Build the config."""
        seen.append(build_config(Outer, ROWS, values))

    demo.command("run")(run)
    demo.command("other")(lambda: None)  # a second command, so `run` stays a subcommand
    handle_all(demo)
    return demo


def test_a_table_gives_typer_options_with_the_config_types_defaults_and_panels(tmp_path):
    seen: list = []
    r = CliRunner().invoke(_app(seen), ["run", "--help"], env={"COLUMNS": "200"})
    assert r.exit_code == 0, r.output
    for text in ("--data", "--mode", "--verbose", "--no-verbose", "--limit", "--lr", "--sizes", "fast | slow"):
        assert text in r.output, text
    for panel in ("Input", "Run", "Inner"):
        assert f"─ {panel} " in r.output, panel
    assert "[default: 0.01]" in r.output and "[required]" in r.output


def test_the_config_is_built_from_the_parsed_values(tmp_path):
    seen: list = []
    runner = CliRunner()
    r = runner.invoke(_app(seen), ["run", "--data", str(tmp_path)])
    assert r.exit_code == 0, r.output
    assert seen[-1] == Outer(data_dir=tmp_path)  # every default is the dataclass's
    args = ["run", "--data", str(tmp_path), "--mode", "slow", "--verbose", "--limit", "3", "--minutes", "2"]
    r = runner.invoke(_app(seen), [*args, "--lr", "0.5", "--sizes", "4,5,6"])
    assert r.exit_code == 0, r.output
    assert seen[-1] == Outer(tmp_path, "slow", True, 3, 120.0, Inner(0.5, (4, 5, 6)))
    r = runner.invoke(_app(seen), ["run", "--data", str(tmp_path), "--sizes", "4,x"])
    assert r.exit_code == 2 and "error: --sizes: comma-separated integers, got '4,x'" in r.output, r.output


def test_unread_flags_names_the_set_flags_a_path_does_not_read(tmp_path):
    defaults = {"data": tmp_path, "mode": "fast", "verbose": False, "limit": None, "minutes": None, "lr": 0.01}
    assert unread_flags(ROWS, defaults, {"data"}, Outer) == []
    values = {**defaults, "verbose": True, "lr": 0.5, "limit": 3}
    assert unread_flags(ROWS, values, {"data", "limit"}, Outer) == ["--verbose", "--lr"]


def test_a_row_naming_no_field_of_the_config_is_refused():
    with pytest.raises(KeyError, match="Outer has no field 'nope'"):
        command((Opt("nope", "?"),), Outer)


def test_predict_and_evaluate_refuse_flags_their_path_does_not_read(tmp_path):
    image = tmp_path / "a.png"
    image.write_bytes(b"")
    runner = CliRunner()
    cases = {
        ("predict", str(image), "--checkpoint", tmp_path / "c.pt", "--out", tmp_path / "o.png", "--batch-size", "8"):
            "--batch-size: not read with IMAGE",
        ("predict", "--data", tmp_path, "--checkpoint", tmp_path / "c.pt", "--out", tmp_path / "o.json", "--fov", "60"):
            "--fov: not read without IMAGE",
        ("evaluate", "--data", tmp_path, "--baseline", "mostfreq", "--seed", "3"):
            "--seed: not read without --baseline randmot",
        ("evaluate", "--data", tmp_path, "--predictions", tmp_path / "p.json", "--batch-size", "2"):
            "--batch-size: not read without --checkpoint",
    }  # fmt: skip
    for args, message in cases.items():
        r = runner.invoke(app, [str(a) for a in args])
        errors = [line for line in r.output.splitlines() if line.startswith("error:")]
        assert r.exit_code == 2 and len(errors) == 1 and errors[0].startswith(f"error: {message}"), r.output
