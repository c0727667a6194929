"""Broken objects in a scene run: one that cannot be measured (a mesh deleted after relabelling) or read (a
malformed URDF) is left out of the pool and reported with its reason in report.json's failures and coverage, the
scenes are drawn without it and the run exits 0; a scene whose render fails (a manifest whose joint limits SAPIEN
does not load) is reported with its reason, the other scenes render, and the run exits 1."""

from __future__ import annotations

import json
from dataclasses import replace

import pytest
from fixtures_objects import write_tiny_object
from typer.testing import CliRunner

from opdsynth.render.plan import RenderConfig
from opdsynth.scenes.records import SceneConfig

pytestmark = [pytest.mark.render, pytest.mark.slow, pytest.mark.timeout(300)]
TINY = ["--size", "64", "--views", "1", "--workers", "0"]


@pytest.fixture()
def root(tmp_path):
    from opdsynth.assets.relabel import relabel_parts

    root = tmp_path / "root"
    for model_id in (21, 22, 23, 24):
        write_tiny_object(root, model_id)
    (root / "24" / "mobility.urdf").write_text("<robot><link")  # malformed: relabelling reports it
    manifest = relabel_parts(root, seed=0)
    manifest.save(root / "manifest.json")
    (root / "23" / "textured_objs" / "door.obj").unlink()  # after relabelling: only the scene run meets it
    return root


def _render(*args):
    from opdsynth_cli.main import app

    return CliRunner().invoke(app, ["render", *map(str, args)])


def test_a_broken_object_is_left_out_and_reported_and_the_scenes_render(require_renderer, root, tmp_path):
    out = tmp_path / "out"
    r = _render("--manifest", root / "manifest.json", "--objects", "all", "--scenes", "3", "--out", out, *TINY)
    assert r.exit_code == 0, r.output
    assert "left out object 23" in r.output and "3 scenes rendered, 0 already complete, 0 failed" in r.output
    report = json.loads((out / "report.json").read_text())
    reasons = {f["task_id"]: f for f in report["failures"] if f["kind"] == "object"}
    assert "mesh missing" in reasons[23]["error"] and reasons[23]["reason"] == "broken file"
    assert "malformed XML" in reasons[24]["error"]
    assert report["coverage"]["total"] == {"found": 4, "kept": 2, "dropped": {"broken file": 2}}
    assert report["tasks"] == {"selected": 3, "rendered": 3, "skipped_complete": 0, "failed": 0}
    drawn = {o["model_id"] for img in json.loads((out / "annotations" / "MotionNet_train.json").read_text())["images"] for o in img["opdsynth"]["scene"]["objects"]}  # fmt: skip
    assert drawn <= {21, 22}, drawn


def test_a_scene_that_fails_to_render_is_reported_and_the_others_go_on(require_renderer, root, tmp_path):
    from fixtures_scenes import render_scenes

    from opdsynth.assets.manifest import load_manifest

    manifest = load_manifest(root / "manifest.json")
    stale = [  # a manifest whose door opens further than the URDF lets SAPIEN load it
        replace(o, parts=tuple(replace(p, upper=p.upper + 0.5) for p in o.parts)) if o.model_id == 22 else o
        for o in manifest.objects
        if o.model_id != 23
    ]
    config = SceneConfig(render=RenderConfig(size=64), objects=(1, 1), views=1)
    out = tmp_path / "lib"
    results = render_scenes(config, 0, stale, root, out, 6).results
    failed = {r.task_id: r.error for r in results if not r.ok}
    report = json.loads((out / "report.json").read_text())
    by_scene = {f["task_id"]: f["error"] for f in report["failures"] if f["kind"] == "scene"}
    assert failed and by_scene == failed and len(failed) < 6, failed
    assert all("object 22" in e and "limits" in e for e in failed.values()), failed
    assert report["tasks"]["rendered"] == 6 - len(failed)
    assert report["images"] == sum(r.images for r in results if r.ok) >= 6 - len(failed)

    only_stale = replace(manifest, objects=tuple(o for o in stale if o.model_id != 21))
    only_stale.save(root / "stale.json")
    r = _render("--manifest", root / "stale.json", "--objects", "all", "--scenes", "1", "--out", tmp_path / "cli", *TINY)  # fmt: skip
    assert r.exit_code == 1, r.output
    assert "failed scene 1000000" in r.output and "0 scenes rendered, 0 already complete, 1 failed" in r.output
