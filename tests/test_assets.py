"""The asset layer: records from real samples and a clear error for every kind of bad input."""

from __future__ import annotations

import math

import numpy as np
import pytest
from fixtures_objects import DOOR_OBJ, write_tiny_object

from opdsynth.assets.partnet import AssetError, load_object
from opdsynth.assets.relabel import relabel_parts


def test_real_sample_records(samples_root):
    a = load_object(samples_root / "20279")
    assert a.model_id == 20279 and a.category == "Table"
    (j,) = a.moving_joints
    assert (j.name, j.type, j.child, j.parent) == ("joint_0", "prismatic", "link_0", "link_1")
    assert j.lower == pytest.approx(-0.188) and j.upper == pytest.approx(0.2)
    # The drawer slides along the object's front direction, -x (z up, front -x as SAPIEN loads it).
    np.testing.assert_allclose(j.axis_obj, (-1.0, 0.0, 0.0), atol=1e-9)
    assert a.link("link_0").raw_labels == (
        "drawer_box",
        "drawer",
        "drawer_front",
        "drawer_side",
        "drawer_back",
        "drawer_bottom",
    )
    assert a.link("link_0").visuals and all(v.mesh_path.is_file() for v in a.link("link_0").visuals)
    lo, hi = a.bbox_obj()
    assert np.all(hi > lo) and 1.0 < float(np.linalg.norm(hi - lo)) < 3.0
    # mobility_v2.json disagrees with the URDF here (0.468 vs 0.2); both are kept.
    assert a.mobility_v2_limits["link_0"][1] == pytest.approx(0.468)


def test_loads_mobility_urdf_by_name(samples_root):
    # 45780 holds GAPartNet's extra URDFs beside mobility.urdf; they must not be picked up.
    a = load_object(samples_root / "45780")
    assert [j.name for j in a.moving_joints] == ["joint_0", "joint_1"]
    assert all(j.type == "revolute" for j in a.moving_joints)


def test_revolute_axis_and_origin_in_object_frame(tmp_path):
    a = load_object(write_tiny_object(tmp_path, 5))
    j = a.moving_joints[0]
    # Raw frame (y up, front +z) -> object frame (z up, front -x): raw y -> z, raw z -> -x, raw x -> -y.
    np.testing.assert_allclose(j.axis_obj, (0, 0, 1), atol=1e-9)
    np.testing.assert_allclose(j.origin_obj, (-0.5, 0.5, 0), atol=1e-9)


def _door_material(d, map_line: str) -> None:
    (d / "textured_objs" / "door.mtl").write_text(f"newmtl m\n{map_line}\n")
    (d / "textured_objs" / "door.obj").write_text("mtllib door.mtl\n" + DOOR_OBJ)


BAD_CASES = {
    "missing urdf": (lambda d: (d / "mobility.urdf").unlink(), "mobility.urdf: missing"),
    "missing meta": (lambda d: (d / "meta.json").unlink(), "meta.json: missing"),
    "missing semantics": (lambda d: (d / "semantics.txt").unlink(), "semantics.txt: missing"),
    "missing mobility_v2": (lambda d: (d / "mobility_v2.json").unlink(), "mobility_v2.json: missing"),
    "malformed xml": (
        lambda d: (d / "mobility.urdf").write_text("<robot><link name='a'></robot>"),
        "malformed XML",
    ),
    "missing mesh": (lambda d: (d / "textured_objs" / "door.obj").unlink(), "mesh missing"),
    "bad meta json": (lambda d: (d / "meta.json").write_text("{nope"), "malformed JSON"),
    "missing texture": (
        lambda d: _door_material(d, "map_Kd ../images/gone.jpg"),
        "map_Kd texture '../images/gone.jpg' is missing",
    ),
    "texture escaping the folder": (
        lambda d: _door_material(d, "map_Kd -s 1 1 ../../../x.jpg"),
        "escapes the object folder",
    ),
}
URDF_CASES = {
    "entity expansion": (
        {"prolog": '<!DOCTYPE r [<!ENTITY a "aaaaaaaaaa"><!ENTITY b "&a;&a;&a;&a;">]>\n'},
        "DOCTYPE/ENTITY declarations are not allowed",
    ),
    "absolute mesh path": ({"door_mesh": "/etc/passwd"}, "is absolute"),
    "escaping mesh path": ({"door_mesh": "../../outside.obj"}, "escapes the object folder"),
    "unknown joint type": ({"joint_type": "planar"}, "unknown joint type 'planar'"),
    "nan limit": ({"lower": "nan"}, "not finite"),
    "inverted limits": ({"lower": "1.0", "upper": "0.5"}, "inverted limits"),
}


@pytest.mark.parametrize("case", sorted(BAD_CASES))
def test_bad_files_give_clear_errors(tmp_path, case):
    d = write_tiny_object(tmp_path, 7)
    breaker, expected = BAD_CASES[case]
    breaker(d)
    with pytest.raises(AssetError) as e:
        load_object(d)
    assert expected in str(e.value)
    assert "object 7" in str(e.value)


@pytest.mark.parametrize("case", sorted(URDF_CASES))
def test_bad_urdf_give_clear_errors(tmp_path, case):
    kw, expected = URDF_CASES[case]
    d = write_tiny_object(tmp_path, 8, **kw)
    with pytest.raises(AssetError) as e:
        load_object(d)
    assert expected in str(e.value), str(e.value)
    assert "object 8" in str(e.value) and "mobility.urdf" in str(e.value)


def test_continuous_joints_load_unbounded(tmp_path):
    a = load_object(write_tiny_object(tmp_path, 9, joint_type="continuous"))
    (j,) = a.moving_joints
    assert j.is_continuous and (j.lower, j.upper, j.rest_value) == (-math.inf, math.inf, 0.0)
    # it turns like a hinge: a quarter turn about the joint's axis moves the door's points
    closed, turned = a.points_obj({j.name: 0.0}, ("link_0",)), a.points_obj({j.name: math.pi / 2}, ("link_0",))
    assert abs(closed - turned).max() > 0.5


def test_batch_goes_on_past_bad_objects(tmp_path):
    write_tiny_object(tmp_path, 1)
    write_tiny_object(tmp_path, 2, lower="2", upper="1")
    write_tiny_object(tmp_path, 3, door_mesh="../../x.obj")
    write_tiny_object(tmp_path, 4, lower="nan")
    d5 = write_tiny_object(tmp_path, 5)
    (d5 / "mobility.urdf").write_text("<robot")
    write_tiny_object(tmp_path, 6)
    m = relabel_parts(tmp_path)
    assert [o.model_id for o in m.objects] == [1, 6]
    assert {f.object for f in m.failures} == {"2", "3", "4", "5"}
    errors = {f.object: f.error for f in m.failures}
    assert "inverted limits" in errors["2"] and "escapes" in errors["3"] and "not finite" in errors["4"]
    assert "malformed XML" in errors["5"]
    assert all(math.isfinite(o.diagonal) for o in m.objects)
