"""benchmarks/complete_labels.py: GenSim2's fixed drawers and doors given back their motion, and its refusals."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest
from fixtures_objects import write_tiny_object

from opdsynth.assets.relabel import relabel_parts

BENCH = Path(__file__).resolve().parents[1] / "benchmarks"
sys.path.insert(0, str(BENCH))

import complete_labels  # noqa: E402


def test_restored_table_has_every_drawer_as_a_part(real_root, tmp_path):
    """Table 32761: one drawer on a prismatic joint and three that GenSim2 fixed; restored, four drawers, each
    closed where the geometry says, the source untouched; an object with nothing to restore is linked."""
    (tmp_path / "restored").mkdir()
    joints = complete_labels.restore_object(real_root / "32761", tmp_path / "restored" / "32761")
    assert joints == ["joint_1 prismatic", "joint_2 prismatic", "joint_3 prismatic"]
    assert complete_labels.restore_object(real_root / "7179", tmp_path / "restored" / "7179") == []
    assert (tmp_path / "restored" / "7179").is_symlink()
    m = relabel_parts(tmp_path / "restored")
    table = m.object(32761)
    assert [(p.link, p.label, p.joint_type) for p in table.parts] == [
        (f"link_{k}", "drawer", "prismatic") for k in range(4)
    ]
    assert all(p.closed_by == "geometry" and p.closed_value == 0.0 for p in table.parts)
    assert not [f for f in table.flags if "fixed joint" in f]
    assert 'type="fixed"' in (real_root / "32761" / "mobility.urdf").read_text().split('name="joint_1"')[1][:20]


def test_a_fixed_joint_without_a_range_is_refused(tmp_path):
    write_tiny_object(tmp_path / "src", 9, joint_type="fixed")  # a door on a fixed joint with no <limit>
    with pytest.raises(ValueError, match="9: fixed joint 'joint_0' has no axis or range to restore"):
        complete_labels.restore_object(tmp_path / "src" / "9", tmp_path / "dst")


def test_the_script_refuses_a_folder_that_is_no_study(tmp_path):
    r = subprocess.run(
        [sys.executable, str(BENCH / "complete_labels.py"), "--study", str(tmp_path), "--out", str(tmp_path / "o")],
        capture_output=True, text=True, check=False,
    )  # fmt: skip
    assert r.returncode == 2 and "is not there (a transfer_scenes.py or transfer.py --out folder" in r.stderr, (
        r.stderr
    )
    assert not (tmp_path / "o").exists()


def test_a_settings_flag_is_refused_for_a_transfer_folder(tmp_path):
    """A transfer.py folder's real objects are rendered again with its data_real's own settings: a study flag,
    which only a transfer_scenes.py folder reads, is refused before anything is written."""
    for name in ("real_objects", "data_real", "data_own"):
        (tmp_path / name).mkdir()
    r = subprocess.run(
        [sys.executable, str(BENCH / "complete_labels.py"), "--study", str(tmp_path), "--out", str(tmp_path / "o"),
         "--size", "64", "--distractors", "0"],
        capture_output=True, text=True, check=False,
    )  # fmt: skip
    assert r.returncode == 2 and "--size, --distractors: " in r.stderr and "is a transfer.py folder" in r.stderr
    assert not (tmp_path / "o").exists()
    r = subprocess.run(
        [sys.executable, str(BENCH / "complete_labels.py"), "--study", str(tmp_path), "--out", str(tmp_path / "o"),
         "--seed", "3"],
        capture_output=True, text=True, check=False,
    )  # fmt: skip
    assert r.returncode == 2 and "--seed: " in r.stderr and "its data_real's own seed" in r.stderr, r.stderr
    assert not (tmp_path / "o").exists()


def test_a_settings_flag_a_rooms_study_does_not_read_is_refused(tmp_path):
    """A transfer_scenes.py folder's real rooms are rendered again from the scene flags alone: a training or own-room
    flag (--steps, --own-distractors) is refused before anything is written, naming the flags that are read."""
    for name in ("real_objects", "data_real_scenes", "data_own_scenes"):
        (tmp_path / name).mkdir()
    r = subprocess.run(
        [sys.executable, str(BENCH / "complete_labels.py"), "--study", str(tmp_path), "--out", str(tmp_path / "o"),
         "--distractors", "4", "--steps", "8000", "--own-distractors", "8"],
        capture_output=True, text=True, check=False,
    )  # fmt: skip
    assert r.returncode == 2 and "--own-distractors, --steps: not read here" in r.stderr, r.stderr
    assert "--size, --real-scenes, --scene-views, --scene-states, --distractors" in r.stderr
    assert not (tmp_path / "o").exists()


def test_a_kept_out_of_another_studys_objects_is_refused(real_root, tmp_path):
    """--out keeps its relabelled objects (manifest_real_restored.json) and reuses them: one that lists other
    objects than --study's (a folder reused for another study) is refused, not rendered in their place."""
    study = tmp_path / "study"
    for name in ("real_objects", "data_real", "data_own"):
        (study / name).mkdir(parents=True)
    (study / "real_objects" / "7179").symlink_to(real_root / "7179")
    out = tmp_path / "o"
    out.mkdir()
    kept = {"objects": [{"path": "7179"}, {"path": "32761"}], "failures": []}
    (out / "manifest_real_restored.json").write_text(json.dumps(kept))
    r = subprocess.run(
        [sys.executable, str(BENCH / "complete_labels.py"), "--study", str(study), "--out", str(out)],
        capture_output=True, text=True, check=False,
    )  # fmt: skip
    assert r.returncode == 2, r.stderr
    assert f"its manifest_real_restored.json lists 2 objects, not the 1 of --study {study}" in r.stderr, r.stderr
