"""The CLI parses and calls: no command function over 40 lines, no bad-input exit outside cli/errors.py, no
message printed around cli/output.py, and every option of `render` declared once (cli/render_options.py)."""

from __future__ import annotations

import ast
from pathlib import Path

CLI = Path(__file__).resolve().parents[1] / "cli"
MAX_LINES = 40


def _functions():
    for path in sorted(CLI.glob("*.py")):
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
                yield path, node


def test_no_cli_function_is_over_40_lines():
    long = [f"{p.name}:{n.lineno} {n.name} ({n.end_lineno - n.lineno + 1} lines)" for p, n in _functions() if n.end_lineno - n.lineno + 1 > MAX_LINES]  # fmt: skip
    assert not long, long


def test_bad_input_exits_and_messages_go_through_errors_and_output():
    found = []
    for path in sorted(CLI.glob("*.py")):
        for node in ast.walk(ast.parse(path.read_text())):
            if not isinstance(node, ast.Call):
                continue
            name = ast.unparse(node.func)
            if name in ("print", "typer.echo", "rich.print", "typer.secho"):
                found.append(f"{path.name}:{node.lineno} {name}")
            exit_2 = name.endswith("Exit") and node.args and ast.unparse(node.args[0]) in ("2", "BAD_INPUT")
            if exit_2 and path.name != "errors.py":
                found.append(f"{path.name}:{node.lineno} exit 2 outside errors.py")
    assert not found, found


def test_render_options_are_declared_once_and_each_kind_names_what_it_alone_reads():
    import inspect

    from opdsynth_cli.render_cmds import render_cmd
    from opdsynth_cli.render_options import OBJECTS_READ, RENDER_OPTIONS, SCENES_READ

    names = [o.name for o in RENDER_OPTIONS]
    flags = [o.flag_name for o in RENDER_OPTIONS]
    assert len(set(names)) == len(names) and len(set(flags)) == len(flags)
    assert set(OBJECTS_READ) <= set(names) and set(SCENES_READ) <= set(names)
    assert not set(OBJECTS_READ) & set(SCENES_READ)
    # the command is the table (and the click context, from which it tells the options typed on the command line)
    assert list(inspect.signature(render_cmd).parameters) == ["_context", *names]
