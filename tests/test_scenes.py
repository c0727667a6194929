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
from motion_proof import K_of, T_world_cam_of, backproject, decode, landing, load_all, move, nn_median

from opdsynth.assets.partnet import load_object
from opdsynth.render.plan import RenderConfig
from opdsynth.scenes.geometry import box_room, object_geometry
from opdsynth.scenes.plan import plan_scene
from opdsynth.scenes.records import SceneConfig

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
    from opdsynth.batch.staging import commit, stage_folder
    from opdsynth.dataset.obj_info import scene_obj_info_path
    from opdsynth.dataset.runs import shard_listed_files
    from opdsynth.dataset.writer import merge_shards

    results = []
    for plan in plans:  # staged, then committed: as the batch layer does
        stage = stage_folder(out, plan.scene_id)
        results.append(render_scene(renderer, plan, CONFIG, real_root, stage))
        owned = [*shard_listed_files(out, results[-1].shard), scene_obj_info_path(out, plan.scene_id)]
        commit(out, plan.scene_id, stage, results[-1].shard, owned)

    merge_shards(out)
    yield {"out": out, "plans": plans, "results": results, "renderer": renderer, "root": real_root}
    renderer.close()


def _by_image(out):
    images, anns = load_all(out)
    by = {img["file_name"]: (img, []) for img in images}
    for a in anns:
        by[a["_image"]["file_name"]][1].append(a)
    return by


def _each_image(scenes, by):
    """Every written image with the renderer built and posed as it was: (plan, state, view, link index, image
    record, its annotations)."""
    renderer = scenes["renderer"]
    for plan, result in zip(scenes["plans"], scenes["results"], strict=True):
        renderer.build(plan, scenes["root"])
        index = {key: i + 1 for i, key in enumerate(renderer.links)}
        for state in result.states:
            renderer.set_state(state)
            for view in plan.views_of(state):
                name = f"{plan.scene_id}-{state.index}-{view.index}.png"
                if name in by:  # not dropped (no opening in view) nor a repeat
                    yield (plan, state, view, index, *by[name])


def test_masks_are_disjoint_and_equal_the_visible_part_pixels(scenes):
    renderer, by = scenes["renderer"], _by_image(scenes["out"])
    assert 2 * 2 <= len(by) <= 2 * (1 + CONFIG.states) * 2 and sum(len(a) for _, a in by.values()) > 0
    assert len(list(_each_image(scenes, by))) == len(by)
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
    for plan, result in zip(scenes["plans"], scenes["results"], strict=True):
        renderer.build(plan, scenes["root"])
        statics = [(w.name, w.box_room) for w in plan.room.walls] + [("floor", plan.room.floor_box_room)]
        statics += [(s.name, s.box_room) for s in plan.supports]
        statics += [
            (f"{d.name} {pc.name}", box_room(pc.lo_obj, pc.hi_obj, d.scale, np.array(d.T_room_obj)))
            for d in plan.distractors
            for pc in d.pieces
        ]
        tops = {s.name: s.box_room[1][2] for s in plan.supports}
        for state in result.states:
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


def _alone(renderer, plan, state, instance: int, T: np.ndarray):
    """A render of object `instance` alone at `state`, from camera T."""
    renderer.set_state(state)
    with renderer.only(instance):
        return renderer.render(T)


def test_motion_in_the_camera_frame_moves_each_part_onto_its_open_state(scenes):
    """The annotated motion (its initial axis and origin in this camera) moves the part's pixels in a render of its
    object alone in the all-closed state from the image's camera (drawn states have their own views, so it is
    rendered here) onto its pixels in a render of the object alone as the image shows it."""
    out, by, renderer = scenes["out"], _by_image(scenes["out"]), scenes["renderer"]
    for img, anns in by.values():
        T = T_world_cam_of(img)
        objects = {o["instance"]: o for o in img["opdsynth"]["scene"]["objects"]}
        for b in anns:
            m = b["motion"]
            # the camera-frame motion is the object-frame one mapped by the object's pose and the camera
            T_room_obj = np.array(objects[b["instance_id"]]["pose_room"]).reshape(4, 4).T
            T_cam_obj = np.linalg.inv(T) @ T_room_obj
            np.testing.assert_allclose(T_cam_obj[:3, :3] @ m["axis_obj"], m["current_axis"], atol=1e-6)
            np.testing.assert_allclose(
                T_cam_obj[:3, :3] @ m["origin_obj"] + T_cam_obj[:3, 3], m["current_origin"], atol=1e-6
            )
    checked = 0
    for plan, state, _, index, img, anns in _each_image(scenes, by):
        opened = [b for b in anns if abs(b["motion"]["value"] - b["motion"]["closedValue"]) >= 0.05]
        if state.index == 0 or not opened:
            continue
        T, K = T_world_cam_of(img), K_of(img)
        for b in opened:
            m, obj = b["motion"], plan.objects[b["instance_id"] - 1]
            part = next(p for p in obj.record.parts if str(p.part_id) == m["partId"])
            ids = [index[(obj.instance, n)] for n in part.links]
            # the object alone (nothing hides it: distractors stand in front of some parts), closed and as rendered
            (closed, now) = (_alone(renderer, plan, s, obj.instance, T) for s in (plan.states[0], state))
            mask_a, mask_b = np.isin(closed.link_ids, ids), np.isin(now.link_ids, ids)
            if min(mask_a.sum(), mask_b.sum()) < 150:
                continue
            delta, diag = m["value"] - m["closedValue"], obj.diagonal_m
            pts_a = backproject(mask_a, closed.depth_m.astype(np.float64), K)
            pts_b = backproject(mask_b, now.depth_m.astype(np.float64), K)
            right = nn_median(move(pts_a, m, delta), pts_b) / diag
            wrong_sign = nn_median(move(pts_a, m, -delta), pts_b) / diag
            if not (right < 0.02 and wrong_sign > 2 * right):
                on, hidden, wrong = landing(move(pts_a, m, delta), mask_b, now.depth_m, K, 0.01 * diag)
                if hidden > 0.8 and wrong < 0.1:  # undecided (motion_proof's rule): the other face is what shows
                    continue
                assert wrong < 0.1 and on > 0.1, (img["file_name"], b["object_key"], right, wrong_sign, on, hidden, wrong)  # fmt: skip
            checked += 1
        renderer.set_state(state)
    assert checked >= 1, "no opened part was seen closed and open from the same camera"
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


def test_drawn_states_show_an_opening_no_image_repeats_and_distractors_are_never_parts(scenes):
    import hashlib

    out, by, renderer = scenes["out"], _by_image(scenes["out"]), scenes["renderer"]
    files = [out / img["_split"] / img["file_name"] for img, _ in by.values()]
    assert len({hashlib.sha256(f.read_bytes()).hexdigest() for f in files}) == len(files)
    assert len({img["opdsynth"]["rgb_sha256"] for img, _ in by.values()}) == len(files)
    for img, anns in by.values():
        meta = img["opdsynth"]
        plan = next(p for p in scenes["plans"] if p.scene_id == meta["scene_id"])
        assert [d["kind"] for d in meta["scene"]["distractors"]] == [d.kind for d in plan.distractors]
        assert {a["instance_id"] for a in anns} <= {o.instance for o in plan.objects}
        if meta["state_index"] >= 1:
            assert any(a["motion"]["openness"] >= CONFIG.min_openness - 1e-6 for a in anns), img["file_name"]
    for plan, result in zip(scenes["plans"], scenes["results"], strict=True):
        shard = json.loads((out / "shards" / f"{plan.scene_id}.json").read_text())
        assert {k: shard[k] for k in result.draws} == result.draws
        assert result.draws["states_left_out"] == CONFIG.states - (len(result.states) - 1)
        assert all(s.index >= 1 and s.views for s in result.states[1:])
        renderer.build(plan, scenes["root"])
        ids = [e.per_scene_id for name, e in renderer._statics if name.startswith("distractor")]
        assert len(ids) == sum(len(d.pieces) for d in plan.distractors) > 0
        lut = renderer._entity_to_link
        assert all(i >= len(lut) or lut[i] == 0 for i in ids)  # a distractor's pixel is never a part's


def test_stats_report_the_open_share_hidden_share_and_draws(scenes, tmp_path):
    from opdsynth.inspect.stats import stats_markdown, write_stats

    out = scenes["out"]
    stats, _ = write_stats(out, tmp_path)
    images, anns = load_all(out)
    opened = [a["motion"]["openness"] for a in anns if not a["motion"]["isClosed"]]
    got = stats.scenes
    assert got["annotated_parts"] == len(anns) and got["open_share"] == pytest.approx(len(opened) / len(anns))
    assert 0 < got["open_share"] < 1 and min(opened) >= CONFIG.min_openness - 1e-6
    counts, _ = np.histogram(opened, bins=10, range=(0.0, 1.0))
    assert got["openness_counts"] == counts.tolist()
    hidden = sum(a["visible_fraction"] < 0.9 for a in anns) / len(anns)
    assert got["hidden_share"] == pytest.approx(hidden)
    for key in ("state_redraws", "states_left_out", "images_dropped", "duplicate_images"):
        assert got[key] == sum(r.draws[key] for r in scenes["results"]), key
    assert got["states_drawn"] == CONFIG.states * len(scenes["plans"])
    assert got["images_hashed"] == len(images) and got["repeated_images"] == 0
    assert "partly hidden" in stats_markdown(stats)
