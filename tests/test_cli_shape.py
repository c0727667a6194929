"""The CLI parses and calls: no command function over 40 lines, no bad-input exit outside cli/errors.py, no
message printed around cli/output.py, and every option of `render` declared once (cli/render_options.py)."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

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


def test_render_options_are_declared_once_and_what_each_kind_reads_follows_from_the_kind():
    import inspect

    from opdsynth.batch.config import ObjectsJob, ScenesJob
    from opdsynth_cli.render_cmds import render_cmd
    from opdsynth_cli.render_options import RENDER_OPTIONS, read_names

    names = [o.name for o in RENDER_OPTIONS]
    flags = [o.flag_name for o in RENDER_OPTIONS]
    assert len(set(names)) == len(names) and len(set(flags)) == len(flags)
    # a scene reads its own options and, of the render settings, SCENE_RENDER_READS; an object run all but the former
    scene_only = {"flavour", "camera", "min_part_frac", "scene_states", "distractors"}
    object_only = {
        "random_states", "backgrounds_per_image", "backgrounds", "resample_views", "min_part_pixels",
        "randomize_fixed_links", "max_mesh_mb", "supersample", "envmaps", "shader", "spp", "encode_threads",
    }  # fmt: skip
    assert set(names) - set(read_names(ObjectsJob)) == scene_only
    assert set(names) - set(read_names(ScenesJob)) == object_only
    assert list(inspect.signature(render_cmd).parameters) == ["_context", *names]


class _Stop(Exception):
    """Raised in place of the run: the test reads the RunConfig the command built."""


@pytest.mark.parametrize(
    "flags, views",
    [([], 5), (["--views", "2"], 2), (["--scenes", "3"], 5), (["--scenes", "3", "--views", "2"], 2)],
)
def test_views_reach_the_kind_that_reads_them_each_with_its_own_default(tmp_path, monkeypatch, flags, views):
    """--views is the cameras per object (RenderConfig.views) or per scene state (SceneConfig.views), one
    default for both (5, what the CLI gave scenes before); a scene run's render settings stay those it reads."""
    from typer.testing import CliRunner

    import opdsynth.batch.runner as runner
    import opdsynth_cli.render_cmds as render_cmds
    from opdsynth.batch.config import ObjectsJob, ScenesJob
    from opdsynth.render.plan import RenderConfig
    from opdsynth.scenes.records import SceneConfig
    from opdsynth_cli.main import app

    built = []

    def run_dataset(cfg, *args, **kwargs):
        built.append(cfg)
        raise _Stop

    monkeypatch.setattr(runner, "run_dataset", run_dataset)
    monkeypatch.setattr(render_cmds, "_build_look_cache", lambda: None)
    r = CliRunner().invoke(app, ["render", "--out", str(tmp_path / "o"), "--workers", "0", *flags])
    assert len(built) == 1 and "_Stop" in r.output, r.output  # the run was asked for, with this config
    job = built[0].job
    if "--scenes" in flags:
        assert isinstance(job, ScenesJob) and job.count == 3
        assert job.config == SceneConfig(views=views)  # its render settings: SceneConfig's defaults
    else:
        assert isinstance(job, ObjectsJob) and job.render == RenderConfig(views=views) and job.backgrounds is None
