"""Continuous joints and held links, closed states decided by geometry, the coverage table, and batches that
survive broken objects: issue 10 on tiny objects written in code and on the 30 real objects."""

from __future__ import annotations

import json
import math
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from fixtures_objects import box_obj, write_tiny_object
from motion_proof import check_motion_proofs, load_all

from opdsynth.assets.manifest import load_manifest
from opdsynth.assets.relabel import apply_overrides, load_label_table, relabel_parts
from opdsynth.batch.runner import ObjectsJob, RunConfig, run_dataset
from opdsynth.render.plan import RenderConfig, plan_held_qpos

SMALL = RenderConfig(size=96, views=3, random_states=1, backgrounds_per_image=0)
OUTWARD = {"axis": "0 -1 0"}  # the tiny door opens outward for positive values about -y
FLIPPED = {"axis": "0 1 0", "lower": "-1.5707963", "upper": "0"}  # the same motion, closed at the upper limit


def _render(root: Path, out: Path, render: RenderConfig = SMALL, **kw):
    return run_dataset(RunConfig(out=out, data_root=root, objects="all", workers=0, job=ObjectsJob(render), **kw))


# ------------------------------------------------------------------------------------------------------
# Relabelling


def test_flipped_door_is_closed_at_the_upper_limit_by_geometry(tmp_path):
    write_tiny_object(tmp_path / "a", 5, **OUTWARD)
    write_tiny_object(tmp_path / "b", 5, **FLIPPED)
    (normal,) = relabel_parts(tmp_path / "a").object(5).parts
    m = relabel_parts(tmp_path / "b")
    (flipped,) = m.object(5).parts
    assert (normal.closed_value, normal.open_value, normal.closed_by) == (
        0.0,
        pytest.approx(1.5707963),
        "geometry",
    )
    assert flipped.closed_by == "geometry"
    assert flipped.closed_value == 0.0 and flipped.open_value == pytest.approx(-1.5707963)
    lo, hi = flipped.outside_at_limits_m
    assert hi < 0.01 < 0.1 < lo  # flush at the upper limit, far out at the lower one
    assert flipped.outside_at_limits_m == pytest.approx(normal.outside_at_limits_m[::-1])
    assert any("upper limit" in d and "geometry" in d for d in flipped.decisions)
    assert any("closed state at the URDF upper limit" in f for f in m.object(5).flags)
    # a reviewer's set_closed still wins over the geometry
    from opdsynth.assets.partnet import load_object
    from opdsynth.assets.relabel import Override

    rec = apply_overrides(
        load_object(tmp_path / "b" / "5"),
        m.object(5),
        [Override(5, "link_0", "set_closed", closed_value=-1.5707963)],
        load_label_table(),
    )
    assert rec.parts[0].closed_value == pytest.approx(-1.5707963) and rec.parts[0].closed_by == "override"
    assert rec.parts[0].open_value == 0.0


def test_geometry_that_is_not_decisive_keeps_the_lower_limit_with_a_flag(tmp_path):
    # The door floats 40 cm in front of the body: it is far outside the body's box at both limits.
    d = write_tiny_object(tmp_path, 3, lower="-1.0", upper="0.0")
    (d / "textured_objs" / "door.obj").write_text(box_obj((-0.5, -0.5, 0.9), (0.5, 0.5, 0.92)))
    rec = relabel_parts(tmp_path).object(3)
    (part,) = rec.parts
    assert part.closed_by == "urdf_lower" and part.closed_value == -1.0
    assert min(part.outside_at_limits_m) > 0.1
    flags = [f for f in rec.flags if "closed state not decided by geometry" in f]
    assert len(flags) == 1 and "URDF lower limit -1" in flags[0]


def test_knob_on_a_continuous_joint_is_held_not_annotated(tmp_path):
    write_tiny_object(tmp_path / "k", 7, knob=True, wide_door=True)
    write_tiny_object(tmp_path / "n", 7, wide_door=True)
    with_knob, without = relabel_parts(tmp_path / "k").object(7), relabel_parts(tmp_path / "n").object(7)
    assert [p.link for p in with_knob.parts] == ["link_0"] and with_knob.parts == without.parts
    (ex,) = with_knob.excluded
    assert ex.link == "link_2" and "continuous joint" in ex.reason
    assert [(h.joint, h.type, h.value) for h in with_knob.held] == [("joint_2", "continuous", 0.0)]
    assert with_knob.bbox_min_obj == without.bbox_min_obj and with_knob.bbox_max_obj == without.bbox_max_obj


def test_openable_label_on_a_continuous_joint_is_excluded_with_a_flag(tmp_path):
    write_tiny_object(tmp_path, 8, joint_type="continuous")
    m = relabel_parts(tmp_path)
    rec = m.object(8)
    assert rec.parts == () and rec.split == "none"
    assert "openable" in rec.excluded[0].reason and "continuous" in rec.excluded[0].reason
    assert any("openable label on a continuous joint" in f for f in rec.flags)
    assert "inf" not in json.dumps(m.to_json())  # no invented or infinite range anywhere
    (row,) = m.coverage()
    assert (row.found, row.kept, row.dropped) == (1, 0, {"no openable part": 1})


def test_randomized_fixed_links_are_seeded_and_only_turn_continuous_joints(tmp_path):
    write_tiny_object(tmp_path, 7, knob=True, wide_door=True)
    rec = relabel_parts(tmp_path).object(7)
    rec = replace(rec, held=(*rec.held, replace(rec.held[0], joint="joint_9", type="prismatic", value=0.01)))
    assert plan_held_qpos(SMALL, 0, rec) == (("joint_2", 0.0), ("joint_9", 0.01))
    turned = dict(plan_held_qpos(replace(SMALL, randomize_fixed_links=True), 0, rec))
    assert turned["joint_9"] == 0.01 and -math.pi <= turned["joint_2"] < math.pi and turned["joint_2"] != 0.0
    assert dict(plan_held_qpos(replace(SMALL, randomize_fixed_links=True), 0, rec)) == turned
    assert dict(plan_held_qpos(replace(SMALL, randomize_fixed_links=True), 1, rec))["joint_2"] != turned["joint_2"]


# ------------------------------------------------------------------------------------------------------
# Rendering


def _by_name(out: Path) -> dict[str, tuple[dict, list[dict]]]:
    images, anns = load_all(out)
    got = {img["file_name"]: (img, []) for img in images}
    for a in anns:
        got[a["_image"]["file_name"]][1].append(a)
    return got


def _mask_fields(a: dict) -> tuple:
    return (json.dumps(a["segmentation"]), a["bbox"], a["area"], a["category_id"])


def test_knob_keeps_the_door_annotations_of_the_same_object_without_it(require_renderer, tmp_path):
    write_tiny_object(tmp_path / "k", 7, knob=True, wide_door=True, **OUTWARD)
    write_tiny_object(tmp_path / "n", 7, wide_door=True, **OUTWARD)
    r_k, r_n = _render(tmp_path / "k", tmp_path / "out_k"), _render(tmp_path / "n", tmp_path / "out_n")
    assert not r_k.failed and not r_n.failed
    with_knob, without = _by_name(tmp_path / "out_k"), _by_name(tmp_path / "out_n")
    assert sorted(with_knob) == sorted(without) and len(with_knob) >= 6
    for name, (img, anns) in with_knob.items():
        assert img["opdsynth"]["held_qpos"] == {"joint_2": 0.0}
        assert [_mask_fields(a) for a in anns] == [_mask_fields(a) for a in without[name][1]], name
        assert [a["motion"] for a in anns] == [a["motion"] for a in without[name][1]], name
    # the knob was rendered (the pictures differ), yet its pixels are in no mask
    import cv2

    differs = 0
    for name, (img, _) in with_knob.items():
        a = cv2.imread(str(tmp_path / "out_k" / img["_split"] / name))
        b = cv2.imread(str(tmp_path / "out_n" / img["_split"] / name))
        differs += int((a != b).any())
    assert differs >= 1


def test_flipped_door_renders_the_same_pictures_with_the_flipped_axis(require_renderer, tmp_path):
    write_tiny_object(tmp_path / "a", 5, **OUTWARD)
    write_tiny_object(tmp_path / "b", 5, **FLIPPED)
    assert not _render(tmp_path / "a", tmp_path / "out_a").failed
    assert not _render(tmp_path / "b", tmp_path / "out_b").failed
    normal, flipped = _by_name(tmp_path / "out_a"), _by_name(tmp_path / "out_b")
    assert sorted(normal) == sorted(flipped)
    for name, (img, anns) in normal.items():
        a = (tmp_path / "out_a" / img["_split"] / name).read_bytes()
        assert a == (tmp_path / "out_b" / img["_split"] / name).read_bytes(), name
        (na,), (fa,) = anns, flipped[name][1]
        assert _mask_fields(na) == _mask_fields(fa)
        np.testing.assert_allclose(
            fa["motion"]["current_axis"], -np.array(na["motion"]["current_axis"]), atol=1e-6
        )
        assert fa["motion"]["value"] == pytest.approx(-na["motion"]["value"], abs=1e-6)
        assert fa["motion"]["closedValue"] == 0.0 and fa["motion"]["rangeMax"] == 0.0
        for key in ("isClosed", "openness"):
            assert fa["motion"][key] == pytest.approx(na["motion"][key]), (name, key)
    assert sum(check_motion_proofs(tmp_path / "out_b", min_area=100).values()) >= 2


def test_coverage_counts_and_a_batch_with_broken_objects_finishes(require_renderer, tmp_path):
    from typer.testing import CliRunner

    from opdsynth_cli.main import app

    root = tmp_path / "pm"
    write_tiny_object(root, 11)
    write_tiny_object(root, 12, knob=True, wide_door=True)
    write_tiny_object(root, 13, joint_type="continuous")  # no openable part
    (write_tiny_object(root, 14) / "textured_objs" / "body.obj").unlink()  # broken: a mesh is missing
    write_tiny_object(root, 15, texture="../images/texture_0.jpg")  # its texture goes missing after relabelling
    write_tiny_object(root, 16, texture="../images/tex[/b]0.jpg", write_texture=False)  # '[/b]' is rich markup
    manifest_path = tmp_path / "pm.json"
    runner = CliRunner()
    r = runner.invoke(app, ["relabel-parts", "--data-root", str(root), "--out", str(manifest_path)])
    assert r.exit_code == 1 and isinstance(r.exception, SystemExit), r.output
    assert "tex[/b]0.jpg" in r.output and "missing" in r.output
    m = load_manifest(manifest_path)
    (row,) = m.coverage()
    assert (row.category, row.found, row.kept) == ("StorageFurniture", 6, 3)
    assert row.dropped == {"no openable part": 1, "broken file": 2}
    assert row.kept == sum(1 for o in m.objects if o.parts) and row.found == len(m.objects) + len(m.failures)
    md = manifest_path.with_suffix(".md").read_text()
    assert "| StorageFurniture | 6 | 3 | 1 | 2 |" in md and "| total | 6 | 3 | 1 | 2 |" in md

    (root / "15" / "images" / "texture_0.jpg").unlink()
    out = tmp_path / "out"
    args = ["render", "--data-root", str(root), "--manifest", str(manifest_path), "--objects", "all"]
    args += ["--out", str(out), "--workers", "0", "--size", "64", "--views", "2", "--random-states", "1"]
    r = runner.invoke(app, [*args, "--backgrounds-per-image", "0"])
    assert r.exit_code == 1 and isinstance(r.exception, SystemExit), r.output
    report = json.loads((out / "report.json").read_text())
    cov = report["coverage"]["per_category"]["StorageFurniture"]
    assert cov == {"found": 6, "kept": 2, "dropped": {"no openable part": 1, "broken file": 3}}
    assert report["coverage"]["total"]["kept"] == report["tasks"]["rendered"] == 2
    failed = {f["task_id"]: f for f in report["failures"]}
    assert set(failed) == {13, 14, 15, 16} and failed[15]["reason"] == "broken file"
    assert "texture_0.jpg" in failed[15]["error"] and "coverage" in r.output


# ------------------------------------------------------------------------------------------------------
# The 30 real objects


@pytest.fixture(scope="module")
def real_render(require_renderer, real_root, tmp_path_factory):
    out = tmp_path_factory.mktemp("real30_render")
    report = _render(real_root, out, RenderConfig(size=160, views=2, random_states=1, backgrounds_per_image=0))
    return real_root, out, report


@pytest.mark.slow
def test_every_real_object_with_an_openable_part_renders(real_render):
    root, out, report = real_render
    m = relabel_parts(root)
    assert len(m.objects) == 30 and not m.failures and all(o.parts for o in m.objects)
    assert not report.failed, [(r.task_id, r.error) for r in report.failed]
    assert {r.task_id for r in report.results if r.ok} == {o.model_id for o in m.objects}
    continuous = {o.model_id for o in m.objects if any(h.continuous for h in o.held)}
    assert len(continuous) == 8  # the Safes, Microwaves, the WashingMachine and the TrashCan of SOURCES.md
    # knobs, wheels, buttons and trays are never annotated: only the manifest's parts are
    parts = {o.model_id: {str(p.part_id) for p in o.parts} for o in m.objects}
    held = {o.model_id: {h.link for h in o.held} for o in m.objects}
    _, anns = load_all(out)
    for a in anns:
        model = a["_image"]["opdsynth"]["model_id"]
        assert a["motion"]["partId"] in parts[model], (model, a["motion"]["partId"])
        assert f"link_{a['motion']['partId']}" not in held[model]
        assert set(a["_image"]["opdsynth"]["held_qpos"]) == {h.joint for h in m.object(model).held}


def test_motion_proofs_hold_on_the_real_objects(real_render):
    root, out, _ = real_render
    undecided: list = []
    checked = check_motion_proofs(out, max_per_part=1, min_area=200, undecided=undecided)
    never_checked = {(model, pid) for model, pid, _, _ in undecided} - set(checked)
    assert len(never_checked) <= 3, (never_checked, undecided)
    m = relabel_parts(root)
    continuous = {o.model_id for o in m.objects if any(h.continuous for h in o.held)}
    models = {model for model, _ in checked}
    assert len(models) >= 20, sorted(models)
    assert len(models & continuous) >= 5, sorted(models & continuous)


def test_openable_label_on_a_fixed_joint_is_flagged(tmp_path):
    """A door held by a fixed joint is no part, and the manifest says it will be visible but never annotated."""
    write_tiny_object(tmp_path, 9, joint_type="fixed")
    rec = relabel_parts(tmp_path).object(9)
    assert rec.parts == () and rec.excluded == ()
    (flag,) = [f for f in rec.flags if "fixed joint" in f]
    assert flag.startswith("link_0: openable label on a fixed joint 'joint_0'") and "false positive" in flag
    write_tiny_object(tmp_path / "moving", 9)
    assert not [f for f in relabel_parts(tmp_path / "moving").object(9).flags if "fixed joint" in f]


def test_real_objects_with_openable_links_on_fixed_joints(real_root):
    """GenSim2 fixed all but one joint of its copies (SOURCES.md): a Table's other drawers, a Refrigerator's
    second door are drawn but not annotated. The manifest names each (semantics.txt's drawer and door links)."""
    m = relabel_parts(real_root)
    fixed = {o.model_id: sorted(f.split(":")[0] for f in o.flags if "on a fixed joint" in f) for o in m.objects}
    fixed = {k: v for k, v in fixed.items() if v}
    assert set(fixed) == {11178, 19179, 23472, 25308, 31249, 32761}, fixed
    assert fixed[32761] == ["link_1", "link_2", "link_3"] and sum(map(len, fixed.values())) == 10
