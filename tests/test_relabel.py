"""relabel-parts: the seven real samples, closed states, splits, overrides and the written files."""

from __future__ import annotations

import csv
import json
from collections import Counter

import pytest

from opdsynth.assets.manifest import load_manifest
from opdsynth.assets.relabel import assign_splits, relabel_parts

EXPECTED = {  # model: (category, {link: label}, excluded links)
    40147: ("StorageFurniture", {"link_0": "door", "link_1": "drawer"}, set()),
    45780: ("StorageFurniture", {"link_0": "door", "link_1": "door"}, set()),
    7179: ("Oven", {"link_3": "door", "link_4": "door"}, {"link_0", "link_1", "link_2"}),
    47645: ("Box", {"link_0": "lid"}, set()),
    20279: ("Table", {"link_0": "drawer"}, set()),
    7236: ("Microwave", {"link_0": "door"}, set()),
    11700: ("Dishwasher", {"link_0": "door"}, set()),
}


@pytest.fixture(scope="module")
def manifest(samples_root):
    return relabel_parts(samples_root)


def test_samples_give_exactly_the_expected_parts(manifest):
    assert not manifest.failures
    got = {
        o.model_id: (o.category, {p.link: p.label for p in o.parts}, {e.link for e in o.excluded})
        for o in manifest.objects
    }
    assert got == EXPECTED


def test_reasons_and_names(manifest):
    oven = manifest.object(7179)
    assert all("tray" in e.reason and "not openable for Oven" in e.reason for e in oven.excluded)
    box = manifest.object(47645)
    assert "countertop" in box.parts[0].decisions[0]  # the lid's joint is named countertop
    table = manifest.object(20279)
    assert table.parts[0].raw_labels[0] == "drawer_box"


def test_closed_states(manifest):
    drawer = manifest.object(20279).parts[0]
    assert drawer.closed_value == pytest.approx(-0.188) and drawer.open_value == pytest.approx(0.2)
    # the URDF, not mobility_v2.json (0.468), is what the renderer loads; the difference is noted
    assert any("mobility_v2.json limits" in f for f in manifest.object(20279).flags)
    for o in manifest.objects:
        for p in o.parts:
            assert p.closed_value == p.lower
    # all-closed bbox: the drawer of 20279 is inside, so the box is smaller than at q = 0
    from opdsynth.assets.partnet import load_object

    a = load_object(manifest.data_root + "/20279")
    lo0, hi0 = a.bbox_obj()
    assert (hi0 - lo0)[0] > manifest.object(20279).bbox_max_obj[0] - manifest.object(20279).bbox_min_obj[0] + 0.1


def test_splits_deterministic_stratified():
    objs = [(i, "A") for i in range(40)] + [(100 + i, "B") for i in range(20)]
    s1, s2 = assign_splits(objs, seed=3), assign_splits(objs, seed=3)
    assert s1 == s2
    assert assign_splits(objs, seed=4) != s1
    c = Counter(s1.values())
    assert (c["train"], c["valid"], c["test"]) == (42, 9, 9)
    for cat, n in (("A", 40), ("B", 20)):
        cc = Counter(s1[i] for i, k in objs if k == cat)
        assert (
            abs(cc["train"] - 0.7 * n) <= 1
            and abs(cc["valid"] - 0.15 * n) <= 1
            and abs(cc["test"] - 0.15 * n) <= 1
        )


def test_overrides_merge(samples_root, tmp_path):
    ov = tmp_path / "overrides.json"
    ov.write_text(
        json.dumps(
            {
                "decisions": [
                    {"model_id": 40147, "link": "link_0", "action": "reject", "note": "test"},
                    {"model_id": 45780, "link": "link_1", "action": "relabel", "label": "lid"},
                    {"model_id": 7179, "link": "link_0", "action": "accept", "label": "drawer"},
                    {"model_id": 11700, "link": "link_0", "action": "set_closed", "closed_value": 0.1},
                ]
            }
        )
    )
    m = relabel_parts(samples_root, overrides_path=ov)
    assert [p.link for p in m.object(40147).parts] == ["link_1"]
    assert "rejected by reviewer" in m.object(40147).excluded[0].reason
    assert {p.link: p.label for p in m.object(45780).parts} == {"link_0": "door", "link_1": "lid"}
    assert "link_0" in {p.link for p in m.object(7179).parts}
    door = m.object(11700).parts[0]
    assert door.closed_value == pytest.approx(0.1) and any("override set_closed" in d for d in door.decisions)


def test_bad_override_names_the_problem(samples_root, tmp_path):
    ov = tmp_path / "o.json"
    ov.write_text(json.dumps({"decisions": [{"model_id": 40147, "link": "link_0", "action": "explode"}]}))
    with pytest.raises(ValueError, match="action 'explode'"):
        relabel_parts(samples_root, overrides_path=ov)


def test_cli_writes_manifest_csv_and_table(samples_root, tmp_path):
    from typer.testing import CliRunner

    from opdsynth_cli.main import app

    out = tmp_path / "assets_manifest" / "samples.json"
    r = CliRunner().invoke(app, ["relabel-parts", "--data-root", str(samples_root), "--out", str(out)])
    assert r.exit_code == 0, r.output
    m = load_manifest(out)
    assert len(m.objects) == 7 and sum(len(o.parts) for o in m.objects) == 10
    rows = list(csv.DictReader(out.with_suffix(".csv").open()))
    assert list(rows[0]) == ["model_cat", "model_id", "part_id", "part_label", "close_state"]
    assert {
        "model_cat": "Table",
        "model_id": "20279",
        "part_id": "0",
        "part_label": "drawer",
        "close_state": "-0.18799999999999994",
    } in rows
    table = out.with_suffix(".md").read_text()
    assert "| StorageFurniture | 2 |" in table and "| **total** | 7 |" in table


def test_fifty_generated_objects_relabel_to_their_truth(tmp_path):
    from opdsynth.assets.procedural import make_objects

    objs = make_objects(50, seed=11, out_dir=tmp_path)
    m = relabel_parts(tmp_path)
    assert not m.failures
    assert len({o.category for o in objs}) == 11
    for gen in objs:
        rec = m.object(gen.model_id)
        assert rec.category == gen.category
        assert {p.link: p.label for p in rec.parts} == {p.link_name: p.label for p in gen.parts}, gen.model_id
        assert {e.link for e in rec.excluded} == set(gen.distractor_links), gen.model_id
        for truth in gen.parts:
            p = next(x for x in rec.parts if x.link == truth.link_name)
            assert p.closed_value == pytest.approx(truth.closed_value)
            assert p.joint_type == truth.joint_type
            assert p.axis_obj == pytest.approx(truth.axis_obj, abs=1e-6)
        assert not [f for f in rec.flags if "geometry" in f], rec.flags
