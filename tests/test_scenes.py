"""Tiny scenes of real objects rendered on the CPU, and proofs of their ground truth.

Interpenetration is checked at rest and in every rendered state: against the floor, walls and supports, no mesh
vertex of any object, posed by SAPIEN's own link poses, lies more than 1 mm inside their box (exact for boxes);
between two objects, PhysX finds no contact deeper than 5 mm after a 1e-6 s step (its convex pieces of the meshes
are cooked with a vertex limit and stand up to a few mm proud of the mesh - 6 mm into the floor was seen for a
cabinet whose vertices touch it exactly - hence the tolerance, and the exact vertex test for the boxes).
"""

from __future__ import annotations

import json

import numpy as np
import pytest
from motion_proof import K_of, T_world_cam_of, backproject, decode, depth_m, landing, load_all, move, nn_median

from opdsynth.assets.partnet import load_object
from opdsynth.render.plan import RenderConfig
from opdsynth.scenes.geometry import object_geometry
from opdsynth.scenes.plan import SceneConfig, plan_scene

pytestmark = [pytest.mark.render, pytest.mark.timeout(300)]
CONFIG = SceneConfig(render=RenderConfig(size=128), objects=(2, 3), views=2)
SEED = 0
FLOOR_TOL_M = 1e-3


@pytest.fixture(scope="module")
def scenes(require_renderer, real_root, tmp_path_factory):
    from opdsynth.assets.relabel import relabel_parts
    from opdsynth.scenes.pipeline import render_scene
    from opdsynth.scenes.sapien_scene import SceneRenderer

    records = [o for o in relabel_parts(real_root, seed=0).objects if o.parts]
    geometry = {r.model_id: object_geometry(r, real_root) for r in records}
    # two scenes in which some part opens by at least 0.3 (the motion proof needs one)
    plans = []
    for sid in range(1_000_000, 1_000_100):
        plan = plan_scene(CONFIG, SEED, sid, records, geometry)
        if any(ps.openness >= 0.3 for os in plan.states[1].objects for ps in os.parts):
            plans.append(plan)
        if len(plans) == 2:
            break
    out = tmp_path_factory.mktemp("scenes")
    renderer = SceneRenderer(CONFIG.render)
    for plan in plans:
        render_scene(renderer, plan, CONFIG, real_root, out)
    from opdsynth.dataset.writer import merge_shards

    merge_shards(out)
    yield {"out": out, "plans": plans, "renderer": renderer, "root": real_root}
    renderer.close()


def _by_image(out):
    images, anns = load_all(out)
    by = {img["file_name"]: (img, []) for img in images}
    for a in anns:
        by[a["_image"]["file_name"]][1].append(a)
    return by


def _each_image(scenes, by):
    """Every rendered image with the renderer built and posed as it was: (plan, state, view, link index, image
    record, its annotations)."""
    renderer = scenes["renderer"]
    for plan in scenes["plans"]:
        renderer.build(plan, scenes["root"])
        index = {key: i + 1 for i, key in enumerate(renderer.links)}
        for state in plan.states:
            renderer.set_state(state)
            for view in plan.views:
                yield (plan, state, view, index, *by[f"{plan.scene_id}-{state.index}-{view.index}.png"])


def test_masks_are_disjoint_and_equal_the_visible_part_pixels(scenes):
    renderer, by = scenes["renderer"], _by_image(scenes["out"])
    assert len(by) == 2 * 2 * 2 and sum(len(a) for _, a in by.values()) > 0
    for plan, state, view, index, img, anns in _each_image(scenes, by):
        frame = renderer.render(T_world_cam_of(img))
        union = np.zeros(frame.link_ids.shape, int)
        for a in anns:
            obj = plan.objects[a["instance_id"] - 1]
            part = next(p for p in obj.record.parts if str(p.part_id) == a["motion"]["partId"])
            visible = np.isin(frame.link_ids, [index[(obj.instance, n)] for n in part.links])
            np.testing.assert_array_equal(decode(a), visible)
            assert a["area"] == visible.sum() >= CONFIG.min_part_pixels
            assert 0 < a["visible_fraction"] <= 1 and a["model_id"] == obj.model_id
            assert a["object_key"] == f"{plan.scene_id}_{state.index}-{view.index}_{obj.instance}"
            union += visible
        assert union.max(initial=0) <= 1  # pairwise disjoint


def _posed_vertices(renderer, plan, root):
    """Every object's mesh vertices in the room frame, posed by SAPIEN's link poses (scale applied)."""
    out = {}
    for obj in plan.objects:
        poses = renderer.link_poses_room(obj.instance)
        pts = load_object(root / obj.record.path).link_points_link()
        out[obj.instance] = np.concatenate(
            [(p * obj.scale) @ poses[n][:3, :3].T + poses[n][:3, 3] for n, p in pts.items() if len(p)]
        )
    return out


def test_no_interpenetration_and_objects_stand_on_floor_or_support(scenes):
    renderer = scenes["renderer"]
    for plan in scenes["plans"]:
        renderer.build(plan, scenes["root"])
        statics = [(w.name, w.box_room) for w in plan.room.walls] + [("floor", plan.room.floor_box_room)]
        statics += [(s.name, s.box_room) for s in plan.supports]
        tops = {s.name: s.box_room[1][2] for s in plan.supports}
        for state in plan.states:
            renderer.set_state(state)
            between_objects = [
                c
                for c in renderer.penetrations(tol_m=5e-3)
                if c.a.startswith("object") and c.b.startswith("object")
            ]
            assert between_objects == [], (plan.scene_id, state.index)
            for inst, v in _posed_vertices(renderer, plan, scenes["root"]).items():
                for name, (lo, hi) in statics:
                    inside = np.all((v > np.array(lo) + FLOOR_TOL_M) & (v < np.array(hi) - FLOOR_TOL_M), axis=1)
                    assert not inside.any(), (plan.scene_id, state.index, inst, name, int(inside.sum()))
                if state.index == 0:
                    obj = plan.objects[inst - 1]
                    ground = 0.0 if obj.support == "floor" else tops[obj.support]
                    assert abs(v[:, 2].min() - ground) < FLOOR_TOL_M, (plan.scene_id, inst, v[:, 2].min(), ground)


def test_motion_in_the_camera_frame_moves_each_part_onto_its_open_state(scenes):
    out, by = scenes["out"], _by_image(scenes["out"])
    checked = 0
    for name, (img, anns) in sorted(by.items()):
        meta = img["opdsynth"]
        T = T_world_cam_of(img)
        objects = {o["instance"]: o for o in meta["scene"]["objects"]}
        for b in anns:
            m = b["motion"]
            # the camera-frame motion is the object-frame one mapped by the object's pose and the camera
            T_room_obj = np.array(objects[b["instance_id"]]["pose_room"]).reshape(4, 4).T
            T_cam_obj = np.linalg.inv(T) @ T_room_obj
            np.testing.assert_allclose(T_cam_obj[:3, :3] @ m["axis_obj"], m["current_axis"], atol=1e-6)
            np.testing.assert_allclose(
                T_cam_obj[:3, :3] @ m["origin_obj"] + T_cam_obj[:3, 3], m["current_origin"], atol=1e-6
            )
            if meta["state_index"] == 0:
                continue
            closed_name = f"{meta['scene_id']}-0-{meta['view_index']}.png"
            a = next(
                (x for x in by[closed_name][1] if (x["instance_id"], x["motion"]["partId"]) == (b["instance_id"], m["partId"])),
                None,
            )  # fmt: skip
            delta = m["value"] - m["closedValue"]
            if a is None or abs(delta) < 0.05 or min(a["area"], b["area"]) < 150:
                continue
            K, diag = K_of(img), objects[b["instance_id"]]["diagonal"]
            pts_a = backproject(decode(a), depth_m(out, by[closed_name][0]), K)
            pts_b = backproject(decode(b), depth_m(out, img), K)
            right = nn_median(move(pts_a, a["motion"], delta), pts_b) / diag
            wrong_sign = nn_median(move(pts_a, a["motion"], -delta), pts_b) / diag
            if not (right < 0.02 and wrong_sign > 2 * right):
                on, hidden, wrong = landing(
                    move(pts_a, a["motion"], delta), decode(b), depth_m(out, img), K, 0.01 * diag
                )
                assert wrong < 0.1 and on > 0.1, (name, b["object_key"], right, wrong_sign, on, hidden, wrong)
            checked += 1
    assert checked >= 1, "no opened part was seen closed and open in the same view"
    report = json.loads((out / "urdf-attr.json").read_text())
    assert set(report) == {str(p.scene_id) for p in scenes["plans"]}


def test_visible_fraction_divides_by_the_parts_pixels_with_its_object_alone(scenes):
    """The pipeline's shortcuts (no solo render for an object nothing can hide; objects apart in the image share
    one; the minimal shader's segmentation camera) give exactly a solo render of each object by the default
    camera, the one the masks come from."""
    renderer, by = scenes["renderer"], _by_image(scenes["out"])
    checked = 0
    for plan, _, _, index, img, anns in _each_image(scenes, by):
        T = T_world_cam_of(img)
        np.testing.assert_array_equal(renderer.link_ids(T), renderer.render(T).link_ids)
        for a in anns:
            obj = plan.objects[a["instance_id"] - 1]
            part = next(p for p in obj.record.parts if str(p.part_id) == a["motion"]["partId"])
            others = [o.instance for o in plan.objects if o.instance != obj.instance]
            hidden = [link.entity for i in others for link in renderer.articulations[i].get_links()]
            hidden = [renderer._render_body(e) for e in hidden + [e for _, e in renderer._statics]]
            for b in filter(None, hidden):
                b.visibility = 0.0
            alone = renderer.render(T).link_ids
            for b in filter(None, hidden):
                b.visibility = 1.0
            amodal = int(np.isin(alone, [index[(obj.instance, n)] for n in part.links]).sum())
            assert a["amodal_pixel_count"] == amodal, (a["object_key"], part.part_id)
            assert a["visible_fraction"] == pytest.approx(a["area"] / amodal)
            checked += 1
    assert checked > 0
