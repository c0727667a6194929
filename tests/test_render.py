"""End-to-end render of two objects on the CPU (one real sample, one procedural) and proofs of its ground truth.

Each test fails if the geometry is wrong: a wrong axis, origin, sign, frame or mask does not pass.
"""

from __future__ import annotations

import json
import math

import cv2
import numpy as np
import pytest
from motion_proof import K_of, T_world_cam_of, backproject, check_motion_proofs, decode, depth_m, load_all
from pycocotools.coco import COCO

from opdsynth.assets.partnet import load_object
from opdsynth.batch.runner import RunConfig, run_dataset
from opdsynth.render.plan import RenderConfig, intrinsic_K, look_at_T_world_cam

pytestmark = pytest.mark.render
REAL_ID = 40147  # a door and a drawer


@pytest.fixture(scope="session")
def dataset(require_renderer, samples_root, tmp_path_factory):
    from opdsynth.assets.procedural import make_objects

    root = tmp_path_factory.mktemp("data_root")
    (root / str(REAL_ID)).symlink_to(samples_root / str(REAL_ID), target_is_directory=True)
    (gen,) = make_objects(1, seed=0, out_dir=root / "gen", categories=["StorageFurniture"])
    (root / str(gen.model_id)).symlink_to(gen.path, target_is_directory=True)
    out = tmp_path_factory.mktemp("render")
    report = run_dataset(RunConfig(out=out, data_root=root, objects="all", workers=0, seed=0))
    assert not report.failed, report.failed
    return {"out": out, "root": root, "gen": gen, "report": report}


def test_counts_files_and_coco(dataset):
    out = dataset["out"]
    images, anns = load_all(out)
    # 40147: 2 parts -> 25 + 100 x 2; the generated cabinet: 25 + 100 x parts, minus dropped views
    parts = len(dataset["gen"].parts)
    assert len(images) <= 225 + 25 + 100 * parts and len(images) >= 200
    for split in ("train", "valid", "test"):
        coco = COCO(str(out / "annotations" / f"MotionNet_{split}.json"))
        ids = sorted(coco.getImgIds())
        assert ids == list(range(1, len(ids) + 1))
        names = [coco.imgs[i]["file_name"] for i in ids]
        assert names == sorted(names)
    assert all(a["id"] >= 1 for a in anns)
    for img in images[:: max(1, len(images) // 40)]:
        rgb = cv2.imread(str(out / img["_split"] / img["file_name"]), cv2.IMREAD_UNCHANGED)
        assert rgb.shape == (256, 256, 3) and rgb.dtype == np.uint8
        assert int(img["file_name"].split("-")[0]) == img["opdsynth"]["model_id"]
    attrs = json.loads((out / "urdf-attr.json").read_text())
    assert set(attrs) == {str(REAL_ID), str(dataset["gen"].model_id)}
    assert attrs[str(REAL_ID)]["diameter"] == pytest.approx(
        np.linalg.norm(np.subtract(attrs[str(REAL_ID)]["max_bound"], attrs[str(REAL_ID)]["min_bound"]))
    )
    report = json.loads((out / "report.json").read_text())
    assert report["images"] == len(images) and report["annotations"] == len(anns)


def test_camera_frame_is_object_frame_mapped_by_extrinsic(dataset):
    _, anns = load_all(dataset["out"])
    for a in anns[::7]:
        m, T = a["motion"], T_world_cam_of(a["_image"])
        T_cam = np.linalg.inv(T)
        np.testing.assert_allclose(T_cam[:3, :3] @ m["axis_obj"], m["current_axis"], atol=1e-6)
        np.testing.assert_allclose(T_cam[:3, :3] @ m["origin_obj"] + T_cam[:3, 3], m["current_origin"], atol=1e-6)
        np.testing.assert_allclose(T_cam[:3, :3] @ m["initial_axis_obj"], m["initial_axis"], atol=1e-6)
        assert np.linalg.norm(m["current_axis"]) == pytest.approx(1.0, abs=1e-6)
        # ANOCS maps back to the object frame with the all-closed box
        img = a["_image"]
        attrs = json.loads((dataset["out"] / "urdf-attr.json").read_text())[str(img["opdsynth"]["model_id"])]
        lo, hi = np.array(attrs["min_bound"]), np.array(attrs["max_bound"])
        np.testing.assert_allclose(
            np.array(m["origin_anocs"]) * (hi - lo) + (lo + hi) / 2, m["origin_obj"], atol=1e-6
        )
        a_back = np.array(m["axis_anocs"]) * (hi - lo)
        np.testing.assert_allclose(a_back / np.linalg.norm(a_back), m["axis_obj"], atol=1e-6)


def test_annotated_motion_moves_pixels_onto_the_other_state(dataset):
    """Back-project a part in the closed state, move it by the annotated motion, land on the part in another state."""
    checked = check_motion_proofs(dataset["out"], max_per_part=4)
    _, anns = load_all(dataset["out"])
    types = {(a["_image"]["opdsynth"]["model_id"], a["motion"]["partId"]): a["motion"]["type"] for a in anns}
    per_type = {"rotation": 0, "translation": 0}
    for key, n in checked.items():
        per_type[types[key]] += n
    assert per_type["rotation"] >= 2 and per_type["translation"] >= 2, per_type


def _mesh_at(asset, qpos: dict):
    import trimesh

    poses = asset.link_poses_obj(qpos)
    meshes = []
    for link in asset.links:
        for vis in link.visuals:
            mesh = trimesh.load(vis.mesh_path, force="mesh", process=False)
            from opdsynth.assets.partnet import rotation_rpy

            T_vis = np.eye(4)
            T_vis[:3, :3], T_vis[:3, 3] = rotation_rpy(vis.rpy_link), vis.xyz_link
            mesh.apply_transform(poses[link.name] @ T_vis)
            meshes.append(mesh)
    return trimesh.util.concatenate(meshes)


def test_depth_backprojects_onto_the_surface(dataset):
    out, root = dataset["out"], dataset["root"]
    images, _ = load_all(out)
    for model in (REAL_ID, dataset["gen"].model_id):
        img = next(i for i in images if i["file_name"] == f"{model}-0-1.png")
        depth = depth_m(out, img)
        pts_cam = backproject(depth > 0, depth, K_of(img))[::7]
        T = T_world_cam_of(img)
        pts_obj = pts_cam @ T[:3, :3].T + T[:3, 3]
        asset = load_object(root / str(model))
        mesh = _mesh_at(asset, img["opdsynth"]["qpos"])
        _, dist, _ = mesh.nearest.on_surface(pts_obj)
        assert np.median(dist) < 0.003 and np.percentile(dist, 95) < 0.01, (model, np.median(dist))


def test_polygons_match_raw_masks_and_background_depth(dataset):
    """Re-render two views with the same plan and compare the raw part masks with the written polygons."""
    from opdsynth.assets.manifest import load_manifest  # noqa: F401 - records come from the run's manifest
    from opdsynth.assets.relabel import relabel_parts
    from opdsynth.render.plan import plan_object
    from opdsynth.render.sapien_renderer import SapienRenderer

    out, root = dataset["out"], dataset["root"]
    images, anns = load_all(out)
    manifest = relabel_parts(root)
    cfg = RenderConfig()
    renderer = SapienRenderer(cfg)
    try:
        for rec in manifest.objects:
            plan = plan_object(cfg, 0, rec, 12)
            renderer.load(root / str(rec.model_id) / "mobility.urdf", plan.light)
            names = renderer.link_names
            for item in plan.items[:: max(1, len(plan.items) // 4)]:
                renderer.set_qpos(dict(item.state.qpos))
                frame = renderer.render(np.array(item.view.T_world_cam))
                stem = item.stem(rec.model_id)
                for p in rec.parts:
                    ids = [names.index(n) + 1 for n in p.links]
                    raw = np.isin(frame.link_ids, ids)
                    ann = next(
                        (
                            a
                            for a in anns
                            if a["_image"]["file_name"] == f"{stem}.png"
                            and a["motion"]["partId"] == str(p.part_id)
                        ),
                        None,
                    )
                    if raw.sum() < cfg.min_part_pixels:
                        assert ann is None
                        continue
                    dec = decode(ann)
                    iou = (dec & raw).sum() / (dec | raw).sum()
                    assert iou >= 0.95, (stem, p.part_id, iou)
                    assert ann["area"] == raw.sum()
                # composite depth: the object's where it is, background never in front of it
                img = next((i for i in images if i["file_name"] == f"{stem}+bg0.png"), None)
                if img is not None:
                    d_bg = depth_m(out, img)
                    on = frame.link_ids > 0
                    np.testing.assert_allclose(d_bg[on], np.round(frame.depth_m[on] * 1000) / 1000, atol=1e-9)
                    assert d_bg[~on & (d_bg > 0)].min() >= d_bg[on].max()
            renderer.unload()
    finally:
        renderer.close()


def test_procedural_hinges_are_exact(dataset):
    gen = dataset["gen"]
    _, anns = load_all(dataset["out"])
    by_part = {}
    for a in anns:
        if a["_image"]["opdsynth"]["model_id"] == gen.model_id:
            by_part.setdefault(a["motion"]["partId"], a["motion"])
    assert by_part
    for part in gen.parts:
        pid = part.link_name.split("_")[1]
        if pid not in by_part:
            continue
        m = by_part[pid]
        np.testing.assert_allclose(m["initial_axis_obj"], part.axis_obj, atol=1e-5)
        # the origin is any point on the axis line: compare the distance to the truth line
        d = np.subtract(m["initial_origin_obj"], part.origin_obj)
        off_line = d - np.dot(d, part.axis_obj) * np.asarray(part.axis_obj)
        assert np.linalg.norm(off_line) < 1e-5
        assert m["type"] == {"revolute": "rotation", "prismatic": "translation"}[part.joint_type]


@pytest.mark.parametrize("which", ["real", "procedural"])
def test_azimuth_zero_faces_the_front(dataset, which):
    from opdsynth.assets.relabel import relabel_parts
    from opdsynth.render.sapien_renderer import SapienRenderer

    root = dataset["root"]
    model = REAL_ID if which == "real" else dataset["gen"].model_id
    rec = relabel_parts(root, ids=[model]).objects[0]
    renderer = SapienRenderer(RenderConfig())
    try:
        from opdsynth.render.plan import LightSpec

        renderer.load(root / str(model) / "mobility.urdf", LightSpec(0.5, ((0, 0, -1),), (1.0,)))
        renderer.set_qpos(rec.closed_qpos())
        lo, hi = np.array(rec.bbox_min_obj), np.array(rec.bbox_max_obj)
        c, d = (lo + hi) / 2, 2.2 * float((hi - lo).max())
        counts = {}
        for az in (0, 180):
            a = math.radians(az)
            eye = c + d * np.array([-math.cos(a), -math.sin(a), 0.2])
            frame = renderer.render(look_at_T_world_cam(eye, c))
            front_ids = [renderer.link_names.index(n) + 1 for p in rec.parts for n in p.links]
            counts[az] = int(np.isin(frame.link_ids, front_ids).sum())
        assert counts[0] > 2000 and counts[180] < 0.1 * counts[0], counts
    finally:
        renderer.close()


def test_intrinsics_match_sapien(require_renderer):
    from opdsynth.render.sapien_renderer import SapienRenderer

    r = SapienRenderer(RenderConfig())
    try:
        np.testing.assert_allclose(r.camera.get_intrinsic_matrix(), intrinsic_K(256, 50.0), atol=1e-3)
    finally:
        r.close()
