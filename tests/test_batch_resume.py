"""One batch layer for objects and scenes (issue 22): resume trusts a task only when every file it owns is on
disk, a rerun with a setting that cannot change a scene's bytes renders nothing, one that does re-renders, and a
flag that the chosen kind of run does not read is refused before any work (one `error:` line, exit 2)."""

from __future__ import annotations

import json

import pytest
from fixtures_objects import write_tiny_object
from typer.testing import CliRunner

pytestmark = [pytest.mark.render, pytest.mark.timeout(300)]
OBJECTS = [
    "--size",
    "64",
    "--views",
    "1",
    "--random-states",
    "0",
    "--backgrounds-per-image",
    "1",
    "--workers",
    "0",
]
SCENES = ["--size", "64", "--views", "1", "--workers", "0"]


@pytest.fixture()
def root(tmp_path):
    root = tmp_path / "root"
    for model_id in (21, 22):
        write_tiny_object(root, model_id)
    return root


def _render(*args):
    from opdsynth_cli.main import app

    return CliRunner().invoke(app, ["render", *map(str, args)])


def _report(out):
    return json.loads((out / "report.json").read_text())


def _mtimes(out):
    return {p: p.stat().st_mtime_ns for p in out.rglob("*.png")}


def test_a_deleted_image_makes_its_object_incomplete_and_a_rerun_renders_it_again(
    require_renderer, root, tmp_path
):
    out = tmp_path / "objects"
    assert _render("--data-root", root, "--objects", "all", "--out", out, *OBJECTS).exit_code == 0
    shard = json.loads((out / "shards" / "21.json").read_text())
    image = out / shard["split"] / shard["images"][0]["file_name"]
    original = image.read_bytes()
    image.unlink()
    r = _render("--data-root", root, "--objects", "all", "--out", out, *OBJECTS)
    assert r.exit_code == 0, r.output
    assert _report(out)["tasks"] == {"selected": 2, "rendered": 1, "skipped_complete": 1, "failed": 0}
    assert image.read_bytes() == original  # the same bytes again


def test_a_shard_of_version_1_made_by_opdsynth_0_1_is_complete_and_merges(require_renderer, root, tmp_path):
    """A dataset of the previous version: its shards name the task `model_id` and the content hash `config_hash`.
    A rerun reads them under their new names (task_id, content_hash): nothing is rendered again, the merge keys
    urdf-attr.json by the task as before."""
    out = tmp_path / "objects"
    args = ["--data-root", root, "--objects", "all", "--out", out, *OBJECTS]
    assert _render(*args).exit_code == 0
    for path in (out / "shards").glob("*.json"):
        shard = json.loads(path.read_text())
        old = {{"task_id": "model_id", "content_hash": "config_hash"}.get(k, k): v for k, v in shard.items()}
        path.write_text(json.dumps({**old, "version": 1}))
    attrs = (out / "urdf-attr.json").read_bytes()
    before = _mtimes(out)
    r = _render(*args)
    assert r.exit_code == 0, r.output
    assert _report(out)["tasks"] == {"selected": 2, "rendered": 0, "skipped_complete": 2, "failed": 0}
    assert _mtimes(out) == before and (out / "urdf-attr.json").read_bytes() == attrs


@pytest.mark.slow  # a scene run and five reruns
def test_scene_rerun_renders_nothing_unless_a_setting_that_changes_its_bytes_changes(
    require_renderer, root, tmp_path
):
    out = tmp_path / "scenes"
    args = ["--data-root", root, "--objects", "all", "--scenes", "2", "--out", out, *SCENES]
    r = _render(*args)
    assert r.exit_code == 0, r.output
    assert _report(out)["tasks"]["rendered"] == 2
    before = _mtimes(out)
    r = _render(*args, "--timeout", "100", "--retries", "0", "--workers", "1")  # read, but changes no byte
    assert r.exit_code == 0, r.output
    assert _report(out)["tasks"] == {"selected": 2, "rendered": 0, "skipped_complete": 2, "failed": 0}
    assert _mtimes(out) == before
    stem = json.loads((out / "shards" / "1000001.json").read_text())["images"][0]["depth_file_name"]
    (out / "depth" / stem).unlink()  # one file a scene owns: that scene alone is rendered again
    r = _render(*args)
    assert _report(out)["tasks"] == {"selected": 2, "rendered": 1, "skipped_complete": 1, "failed": 0}
    r = _render(*args, "--size", "48")  # changes every byte
    assert r.exit_code == 0, r.output
    assert _report(out)["tasks"]["rendered"] == 2
    assert {p.name for p in _mtimes(out)} == {p.name for p in before}


@pytest.mark.parametrize(
    "flags, kind",
    [
        (["--scenes", "1", "--random-states", "2"], "--random-states"),
        (["--scenes", "1", "--envmaps", "."], "--envmaps"),
        (["--scenes", "1", "--backgrounds-per-image", "2", "--encode-threads", "0"], "--backgrounds-per-image, --encode-threads"),
        (["--flavour", "opdmulti"], "--flavour"),
    ],
)  # fmt: skip
def test_a_flag_the_chosen_kind_does_not_read_is_refused_before_any_work(root, tmp_path, flags, kind):
    out = tmp_path / "refused"
    r = _render("--data-root", root, "--objects", "all", "--out", out, *flags)
    assert r.exit_code == 2, r.output
    errors = [line for line in r.output.splitlines() if line.startswith("error:")]
    assert len(errors) == 1 and errors[0].startswith(f"error: {kind}: not read by"), r.output
    assert not out.exists()  # refused before the output folder was made


def test_a_scene_config_refuses_render_settings_a_scene_does_not_read():
    from opdsynth.render.plan import RenderConfig
    from opdsynth.scenes.records import SceneConfig

    SceneConfig(render=RenderConfig(size=96, encode_threads=0))  # read, or changes no byte
    with pytest.raises(ValueError, match=r"random_states = 1 would be ignored"):
        SceneConfig(render=RenderConfig(random_states=1))
