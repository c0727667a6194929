"""Pure parts of the pipeline: the seeded plan, camera maths, polygons and the composite."""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest
from pycocotools import mask as mask_utils

from opdsynth.assets.manifest import ObjectRecord, PartRecord
from opdsynth.render.annotate import direction_anocs, mask_to_polygons, point_anocs
from opdsynth.render.backgrounds import Background, composite
from opdsynth.render.plan import RenderConfig, look_at_T_world_cam, plan_object


def _record(n_parts: int = 2) -> ObjectRecord:
    parts = tuple(
        PartRecord(
            i,
            f"link_{i}",
            f"joint_{i}",
            ("drawer",),
            "drawer",
            "prismatic",
            (-1.0, 0.0, 0.0),
            (0.0, 0.0, 0.0),
            -0.1,
            0.4,
            -0.1,
            0.4,
            (f"link_{i}",),
        )
        for i in range(n_parts)
    )
    return ObjectRecord(
        1234,
        "StorageFurniture",
        "train",
        "1234",
        parts,
        (),
        (),
        (-0.5, -0.4, -0.6),
        (0.5, 0.4, 0.6),
        float(np.linalg.norm([1.0, 0.8, 1.2])),
    )


def test_plan_counts_and_states():
    plan = plan_object(RenderConfig(), 7, _record(2), n_backgrounds=12)
    assert len(plan.items) == 5 * (1 + 2 * 4)  # 5 + 20 x parts renders
    assert all(len(i.backgrounds) == 4 and len(set(i.backgrounds)) == 4 for i in plan.items)
    closed = [i for i in plan.items if i.state.state_index == 0]
    assert len(closed) == 5 and all(dict(i.state.qpos) == {"joint_0": -0.1, "joint_1": -0.1} for i in closed)
    opened = [i for i in plan.items if i.state.state_index == 1 and i.state.part_id == 1]
    assert all(dict(i.state.qpos) == {"joint_0": -0.1, "joint_1": 0.4} for i in opened)
    rand = [dict(i.state.qpos)["joint_0"] for i in plan.items if i.state.part_id == 0 and i.state.state_index >= 2]
    assert all(-0.1 <= v <= 0.4 for v in rand)
    # views are shared by all states, as the original renderer did
    views = {i.view for i in plan.items}
    assert len(views) == 5
    assert plan.items[5].stem(1234) == "1234-0-1-0"
    assert closed[2].stem(1234) == "1234-0-2"


def test_plan_is_pure_and_seeded():
    a = plan_object(RenderConfig(), 1, _record(), 12)
    assert a == plan_object(RenderConfig(), 1, _record(), 12)
    assert a != plan_object(RenderConfig(), 2, _record(), 12)


def test_view_distribution_matches_the_supplement():
    rec = _record(1)
    az, el, ds = [], [], []
    for seed in range(400):
        for v in plan_object(RenderConfig(random_states=0), seed, rec, 1).items[:5]:
            az.append(v.view.azimuth_deg)
            el.append(v.view.elevation_deg)
            ds.append(v.view.distance_scale)
    az, el, ds = map(np.array, (az, el, ds))
    assert az.min() >= -90 and az.max() <= 90 and abs(az.mean()) < 3
    assert el.min() >= -35 and el.max() <= 70
    # mixture means: elevation 0.6*50 + 0.2*0 + 0.2*0 = 30; distance 0.8*2.3 + 0.2*2.35 = 2.31
    assert el.mean() == pytest.approx(30.0, abs=1.5) and ds.mean() == pytest.approx(2.31, abs=0.02)
    # |azimuth| > 60 only in the third mode (p 0.2), where P(B3 > 5/6) = P(B3 < 1/6) = (1/2)^3 / 3! = 1/48
    assert np.mean(np.abs(az) > 60) == pytest.approx(0.2 * 2 / 48, abs=0.005)


def test_look_at_is_an_opengl_camera():
    T = look_at_T_world_cam([-3.0, 0.0, 0.0], [0.0, 0.0, 0.0])
    np.testing.assert_allclose(T[:3, 2], [-1, 0, 0], atol=1e-12)  # z points back, towards the eye
    np.testing.assert_allclose(T[:3, 1], [0, 0, 1], atol=1e-12)  # y up
    np.testing.assert_allclose(T[:3, 0], [0, -1, 0], atol=1e-12)  # x right: the object's -y is on the right
    assert np.linalg.det(T[:3, :3]) == pytest.approx(1.0)


def test_anocs_box_maps_to_unit_cube():
    lo, hi = (-1.0, 0.0, 2.0), (1.0, 4.0, 3.0)
    np.testing.assert_allclose(point_anocs(hi, lo, hi), [0.5, 0.5, 0.5])
    np.testing.assert_allclose(point_anocs(lo, lo, hi), [-0.5, -0.5, -0.5])
    d = direction_anocs([1.0, 1.0, 0.0], lo, hi)
    assert np.linalg.norm(d) == pytest.approx(1.0) and d[0] > d[1]


@pytest.mark.parametrize("seed", range(5))
def test_polygons_decode_to_the_same_mask_holes_included(seed):
    rng = np.random.default_rng(seed)
    m = np.zeros((96, 96), np.uint8)
    m[10:80, 10:80] = (rng.random((70, 70)) < 0.6).astype(np.uint8)
    m = cv2.morphologyEx(m, cv2.MORPH_OPEN, np.ones((2, 2), np.uint8))
    cv2.circle(m, (48, 48), 12, 0, -1)  # a real hole
    polys = mask_to_polygons(m)
    assert all(len(p) >= 6 and len(p) % 2 == 0 for p in polys)
    d = mask_utils.decode(mask_utils.merge(mask_utils.frPyObjects(polys, 96, 96)))
    assert (d & m).sum() / (d | m).sum() == 1.0


def test_composite_keeps_object_depth_and_pushes_background_back():
    rgb = np.full((8, 8, 3), 200, np.uint8)
    depth = np.zeros((8, 8), np.float32)
    on = np.zeros((8, 8), bool)
    on[2:6, 2:6] = True
    depth[on] = 3.0
    bg = Background("b", np.zeros((8, 8, 3), np.uint8), np.full((8, 8), 1.0, np.float32))
    out_rgb, out_d = composite(rgb, depth, on, bg)
    assert (out_rgb[on] == 200).all() and (out_rgb[~on] == 0).all()
    assert (out_d[on] == 3.0).all() and (out_d[~on] >= 3.0 + 0.1 - 1e-6).all()
    assert math.isclose(float(out_d[~on].max() - out_d[~on].min()), 0.0, abs_tol=1e-6)
