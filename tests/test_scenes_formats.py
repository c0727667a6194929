"""A tiny rendered scene set in both flavours, read back the way OPD's and OPDMulti's code read it.

- obj_info.json: every annotation's `object_key` has an entry whose `object_pose` (camera -> object, applied as
  OPDMulti's BMOC_V1 mapper applies it: `reshape(4, 4).T`) takes the annotated camera-frame motion onto the
  object-frame motion, whose diagonal is the object's, and whose box holds the object's back-projected pixels.
- opdmulti: the keys OPDMulti's `load_motion_json`, mapper and evaluator read; the OpenCV camera frame; the flat
  column-major K and camera(OpenCV)-to-room extrinsic; `<int>-<frame>` stems; 192 x 256 h5.
- The evaluator: ground truth fed back scores 100 on every metric in both flavours; origins moved off the axis by
  0.2 of each part's own object diagonal still pass +MAO, which the image's (smallest) diagonal would fail.
- Resume: a rerun skips every scene; the hash changes with the config.
"""

from __future__ import annotations

import json

import cv2
import numpy as np
import pytest
from motion_proof import decode, load_all

from opdsynth.render.plan import RenderConfig
from opdsynth.scenes.camera import OPDMULTI_CAMERA
from opdsynth.scenes.flavours import D_CV_GL
from opdsynth.scenes.records import SceneConfig

pytestmark = [pytest.mark.render, pytest.mark.slow, pytest.mark.timeout(600)]  # rooms rendered for each flavour
SEED = 1
SCENES = 3
CONFIGS = {
    "opd": SceneConfig(render=RenderConfig(size=128), objects=(2, 3), views=2),
    # 1% instead of OPDMulti's 5% so that a tiny set has parts to check
    "opdmulti": SceneConfig(render=RenderConfig(size=128), objects=(2, 3), views=2, flavour="opdmulti", min_part_frac=0.01),
}  # fmt: skip
ALL_METRICS = ("PDet", "PDet+M", "PDet+MA", "PDet+MAO", "MDet", "MDet+MA", "MDet+MAO")


@pytest.fixture(scope="module")
def records(samples_root):
    from opdsynth.assets.relabel import relabel_parts

    return relabel_parts(samples_root, seed=0).objects


@pytest.fixture(scope="module")
def sets(require_renderer, samples_root, records, tmp_path_factory):
    from fixtures_scenes import render_scenes

    out = {}
    for flavour, config in CONFIGS.items():
        root = tmp_path_factory.mktemp(flavour)
        results = render_scenes(config, SEED, records, samples_root, root, SCENES).results
        assert all(r.ok for r in results), results
        out[flavour] = root
    return out


def _obj_info(root):
    return json.loads((root / "obj_info.json").read_text())


def _motion_cam(m):
    return (m["current_axis"], m["current_origin"]) if "current_axis" in m else (m["axis"], m["origin"])


@pytest.mark.parametrize("flavour", list(CONFIGS))
def test_obj_info_maps_each_parts_camera_motion_onto_its_object_frame(sets, flavour):
    root = sets[flavour]
    info = _obj_info(root)
    images, anns = load_all(root)
    assert anns, "the tiny set has no annotation"
    keys = {a["object_key"] for a in anns}
    assert keys == set(info)  # one entry per object per image with an annotated part, and no other
    for a in anns:
        entry = info[a["object_key"]]
        m = a["motion"]
        # OPDMulti's mapper: transformation = object_pose.reshape(4, 4).T applied to [origin, 1] and origin + axis
        T = np.reshape(entry["object_pose"], (4, 4)).T
        axis_cam, origin_cam = _motion_cam(m)
        origin_obj = (T @ [*origin_cam, 1.0])[:3]
        axis_obj = (T @ [*(np.add(axis_cam, origin_cam)), 1.0])[:3] - origin_obj
        np.testing.assert_allclose(origin_obj, m["origin_obj"], atol=1e-6)
        np.testing.assert_allclose(axis_obj, m["axis_obj"], atol=1e-6)
        obj = next(o for o in a["_image"]["opdsynth"]["scene"]["objects"] if o["instance"] == a["instance_id"])
        assert entry["diagonal"] == pytest.approx(obj["diagonal"])
        assert entry["diagonal"] == pytest.approx(np.linalg.norm(np.subtract(entry["max_bound"], entry["min_bound"])), rel=1e-6)  # fmt: skip
        assert (entry["instance_id"], entry["model_id"]) == (a["instance_id"], a["model_id"])
        assert entry["camera_convention"] == ("opengl" if flavour == "opd" else "opencv")


def _K(img):
    intr = img["camera"]["intrinsic"]
    return np.reshape(intr if isinstance(intr, list) else intr["matrix"], (3, 3)).T


def test_opdmulti_pixels_back_projected_through_K_and_object_pose_land_in_the_object_box(sets):
    """OpenCV back-projection (x = (u - cx) z / fx, y = (v - cy) z / fy, z = depth) of each closed part's pixels,
    taken to the object frame by object_pose: inside the object's all-closed box (1 cm and a depth step)."""
    root = sets["opdmulti"]
    info = _obj_info(root)
    _, anns = load_all(root)
    checked = 0
    for a in anns:
        img = a["_image"]
        if img["opdsynth"]["state_index"] != 0:
            continue
        K = _K(img)
        np.testing.assert_allclose(K[:2, :3], [[213.7748, 0, 128], [0, 213.7748, 96]], atol=1e-3)
        depth = cv2.imread(str(root / "depth" / img["depth_file_name"]), cv2.IMREAD_UNCHANGED) / 1000.0
        rows, cols = np.nonzero(decode(a) & (depth > 0))
        z = depth[rows, cols]
        p_cv = np.stack([(cols + 0.5 - K[0, 2]) * z / K[0, 0], (rows + 0.5 - K[1, 2]) * z / K[1, 1], z], 1)
        entry = info[a["object_key"]]
        T = np.reshape(entry["object_pose"], (4, 4)).T
        p_obj = p_cv @ T[:3, :3].T + T[:3, 3]
        lo, hi = np.array(entry["min_bound"]) - 0.01, np.array(entry["max_bound"]) + 0.01
        inside = np.all((p_obj >= lo) & (p_obj <= hi), axis=1)
        assert inside.mean() > 0.98, (a["object_key"], inside.mean())
        checked += 1
    assert checked >= 1


def test_opdmulti_records_have_what_opdmultis_loader_mapper_and_evaluator_read(sets):
    root = sets["opdmulti"]
    images, anns = load_all(root)
    assert {img["width"] for img in images} == {256} and {img["height"] for img in images} == {192}
    for img in images:
        assert "label" not in img
        int(img["file_name"].split("-")[0])  # the mapper's model name
        assert img["file_name"].count("-") == 1 and img["depth_file_name"] == img["file_name"][:-4] + "_d.png"
        cam = img["camera"]
        assert len(cam["intrinsic"]) == 9 and len(cam["extrinsic"]) == 16
        T_room_cam_cv = np.reshape(cam["extrinsic"], (4, 4)).T
        np.testing.assert_allclose(T_room_cam_cv[3], [0, 0, 0, 1])
        # the camera looks down +z of its OpenCV frame at what it aims at: the target is in front
        assert img["opdsynth"]["flavour"] == "opdmulti"
    for a in anns:
        img = a["_image"]
        m = a["motion"]
        for key in ("iscrowd", "bbox", "category_id", "motion", "object_key", "segmentation"):
            assert key in a
        assert isinstance(m["partId"], int) and m["part_label"] in ("drawer", "door", "lid")
        assert {"current_axis", "current_origin", "initial_axis", "initial_origin"}.isdisjoint(m)
        assert m["state"] == m["value"] and m["pixel_num"] == a["area"] >= 0.01 * 256 * 192
        x, y, w, h = a["bbox"]
        assert m["bbox"] == [y, x, h - 1, w - 1]
        scene_id, frame, instance = a["object_key"].split("_")
        assert img["file_name"] == f"{scene_id}-{frame}.png" and int(instance) == a["instance_id"]
        # origin/axis in the OpenCV camera frame: the room-frame motion seen by camera(OpenCV)-to-room
        T_room_cam_cv = np.reshape(img["camera"]["extrinsic"], (4, 4)).T
        obj = next(o for o in img["opdsynth"]["scene"]["objects"] if o["instance"] == a["instance_id"])
        T_cam_obj = np.linalg.inv(T_room_cam_cv) @ np.reshape(obj["pose_room"], (4, 4)).T
        np.testing.assert_allclose(T_cam_obj[:3, :3] @ m["origin_obj"] + T_cam_obj[:3, 3], m["origin"], atol=1e-6)
        np.testing.assert_allclose(T_cam_obj[:3, :3] @ m["axis_obj"], m["axis"], atol=1e-6)
    assert D_CV_GL.tolist() == np.diag([1.0, -1.0, -1.0]).tolist()


def test_opdmulti_camera_is_the_one_sapien_rendered(require_renderer):
    from opdsynth.scenes.sapien_scene import SceneRenderer

    renderer = SceneRenderer(RenderConfig(size=128), OPDMULTI_CAMERA)
    try:
        cam = renderer.camera
        assert (cam.width, cam.height) == (256, 192)
        np.testing.assert_allclose(cam.get_intrinsic_matrix(), [[213.7748, 0, 128], [0, 213.7748, 96], [0, 0, 1]], atol=1e-3)  # fmt: skip
    finally:
        renderer.close()


def test_opdmulti_h5_is_192_by_256(sets):
    h5py = pytest.importorskip("h5py")
    from opdsynth.dataset.h5export import export_h5

    root = sets["opdmulti"]
    for path in export_h5(root):
        with h5py.File(path) as f:
            key = "depth" if path.name == "depth.h5" else path.stem
            assert f[f"{key}_images"].shape[1:3] == (192, 256)


@pytest.mark.parametrize("flavour", list(CONFIGS))
def test_ground_truth_as_predictions_scores_100_in_both_flavours(sets, flavour):
    from opdsynth.learn.evaluation.baselines import gt_detections
    from opdsynth.learn.evaluation.evaluator import evaluate_predictions
    from opdsynth.learn.evaluation.ground_truth import GroundTruth

    scored = 0
    for split in ("train", "valid", "test"):
        gt = GroundTruth.from_dir(sets[flavour], split)
        if not gt.coco.anns:
            continue
        assert gt.obj_info is not None
        result = evaluate_predictions(gt, gt_detections(gt))
        for name in ALL_METRICS:
            assert result[name] in (None, pytest.approx(100.0)), (split, name, result[name])
        assert result["PDet+MAO"] == pytest.approx(100.0)
        scored += 1
    assert scored >= 1


@pytest.mark.parametrize("flavour", list(CONFIGS))
def test_origin_threshold_uses_each_parts_own_object_diagonal(sets, flavour):
    from opdsynth.learn.evaluation.baselines import gt_detections
    from opdsynth.learn.evaluation.evaluator import evaluate_predictions
    from opdsynth.learn.evaluation.ground_truth import GroundTruth

    tried = 0
    for split in ("train", "valid", "test"):
        gt = GroundTruth.from_dir(sets[flavour], split)
        if not gt.coco.anns:
            continue
        preds = gt_detections(gt)
        anns = sorted(gt.coco.anns.values(), key=lambda a: (a["image_id"], a["id"]))
        looser = 0  # rotations whose object is more than 1.25 x the image's smallest object
        for p, a in zip(preds, anns, strict=True):
            axis, origin = np.asarray(p["motion"]["axis"]), np.asarray(p["motion"]["origin"])
            off = np.cross(axis, [0.0, 0.0, 1.0] if abs(axis[2]) < 0.9 else [1.0, 0.0, 0.0])
            diag = gt.part_diagonal(a)
            p["motion"]["origin"] = (origin + 0.2 * diag * off / np.linalg.norm(off)).tolist()
            looser += a["motion"]["type"] == "rotation" and diag > 1.25 * gt.diagonal(a["image_id"])
        assert evaluate_predictions(gt, preds)["PDet+MAO"] == pytest.approx(100.0)
        per_image = GroundTruth(gt.coco, gt.model_attr, obj_info=None)  # OPD's rule: the image's diagonal
        if looser:
            assert evaluate_predictions(per_image, preds)["PDet+MAO"] < 100.0
            tried += 1
    if not tried:
        pytest.skip("no rotating part of an object larger than its image's smallest in this tiny set")


def test_rerun_skips_complete_scenes_and_the_hash_follows_the_config(sets, samples_root, records):
    from fixtures_scenes import render_scenes

    from opdsynth.scenes.task import scene_hash

    root = sets["opd"]
    shard = root / "shards" / "1000000.json"
    before = shard.stat().st_mtime_ns
    results = render_scenes(CONFIGS["opd"], SEED, records, samples_root, root, SCENES).results
    assert [r.skipped for r in results] == [True] * SCENES and shard.stat().st_mtime_ns == before
    assert json.loads(shard.read_text())["content_hash"] == scene_hash(CONFIGS["opd"], SEED, 1_000_000, json.loads((root / "report.json").read_text())["pool_hash"])  # fmt: skip
    base = scene_hash(CONFIGS["opd"], SEED, 1_000_000, "pool")
    assert base != scene_hash(CONFIGS["opd"], SEED + 1, 1_000_000, "pool")
    assert base != scene_hash(CONFIGS["opd"], SEED, 1_000_001, "pool")
    assert base != scene_hash(CONFIGS["opdmulti"], SEED, 1_000_000, "pool")
    assert base != scene_hash(CONFIGS["opd"], SEED, 1_000_000, "other pool")
    faster = SceneConfig(render=RenderConfig(size=128, encode_threads=0), objects=(2, 3), views=2)
    assert base == scene_hash(faster, SEED, 1_000_000, "pool")  # settings that change no byte


# ---- validate ----------------------------------------------------------------------------------------------------


@pytest.mark.parametrize("flavour", list(CONFIGS))
def test_validate_passes_both_flavours_and_the_re_render_agrees(sets, flavour, records, samples_root):
    from opdsynth.dataset.validate import validate_dataset
    from opdsynth.scenes.check import check_scene_renders

    ok, problems = validate_dataset(sets[flavour])
    assert ok, problems
    assert check_scene_renders(sets[flavour], {r.model_id: r for r in records}, samples_root) == []


def _split_files(root):
    return {s: root / "annotations" / f"MotionNet_{s}.json" for s in ("train", "valid", "test")}


def test_validate_finds_broken_scene_records(sets, tmp_path, records, samples_root):
    import shutil

    from opdsynth.dataset.validate import validate_dataset
    from opdsynth.scenes.check import check_scene_renders

    root = tmp_path / "broken"
    shutil.copytree(sets["opd"], root)
    files = {s: json.loads(p.read_text()) for s, p in _split_files(root).items()}
    split, coco = next((s, c) for s, c in files.items() if len(c["annotations"]) >= 2)
    a, b = coco["annotations"][0], next(x for x in coco["annotations"][1:] if x["image_id"] == coco["annotations"][0]["image_id"])  # fmt: skip
    a["motion"]["origin_obj"] = list(np.add(a["motion"]["origin_obj"], 0.05))  # motion frames disagree
    b["segmentation"] = a["segmentation"]  # masks overlap; b's area no longer its mask
    other = next(s for s, c in files.items() if s != split and c["images"])
    foreign = files[other]["images"][0]["opdsynth"]["scene"]["objects"][0]
    coco["images"][-1]["opdsynth"]["scene"]["objects"].append({**foreign, "instance": 99})  # a model in two splits
    for s, c in files.items():
        _split_files(root)[s].write_text(json.dumps(c))
    info = _obj_info(root)
    info[a["object_key"]]["diagonal"] *= 2
    (root / "obj_info.json").write_text(json.dumps(info))
    ok, problems = validate_dataset(root)
    text = "\n".join(problems)
    assert not ok
    for needle in (
        "is not the object-frame motion",
        "masks overlap",
        "area",
        "obj_info diagonal",
        "share objects",
    ):
        assert needle in text, (needle, text)
    renders = check_scene_renders(root, {r.model_id: r for r in records}, samples_root)
    assert any(b["object_key"] in p and "differs" in p for p in renders), renders


# ---- training and evaluation on scenes ---------------------------------------------------------------------------


def test_train_and_evaluate_run_on_scene_data(sets, tmp_path):
    from typer.testing import CliRunner

    try:
        from opdsynth_cli.main import app
    except ImportError:
        from cli.main import app

    root = sets["opd"]
    assert json.loads(_split_files(root)["train"].read_text())["annotations"], "no training part in the tiny set"
    run = tmp_path / "run"

    def invoke(*args):
        result = CliRunner().invoke(app, [str(a) for a in args])
        assert result.exit_code == 0, result.output + repr(result.exception)
        return result

    invoke("train", "--data", root, "--out", run, "--model", "opdrcnn-c", "--input", "rgbd", "--backbone", "resnet18",
           "--batch-size", "2", "--steps", "2", "--stages", "1")  # fmt: skip
    metrics = tmp_path / "metrics.json"
    invoke("evaluate", "--data", root, "--split", "test", "--checkpoint", run / "checkpoint.pt", "--out", metrics)
    assert "PDet+MAO" in json.loads(metrics.read_text())
    baseline = tmp_path / "mostfreq.json"
    invoke("evaluate", "--data", root, "--split", "test", "--baseline", "mostfreq", "--out", baseline)
    assert json.loads(baseline.read_text())["PDet"] == pytest.approx(100.0)  # GT detections, motion replaced


def test_scenes_through_the_batch_worker_pool_write_the_same_bytes(sets, samples_root, records, tmp_path):
    import os

    from fixtures_scenes import render_scenes

    results = render_scenes(CONFIGS["opd"], SEED, records, samples_root, tmp_path, 2, workers=1).results
    assert all(r.ok and not r.skipped for r in results), results
    assert {r.pid for r in results} != {os.getpid()} and all(r.pid for r in results)  # rendered by the worker
    for scene_id in (1_000_000, 1_000_001):
        for part in ("shards", "obj_info"):
            assert (tmp_path / part / f"{scene_id}.json").read_bytes() == (sets["opd"] / part / f"{scene_id}.json").read_bytes()  # fmt: skip


def test_scenes_on_ray_write_the_same_bytes(sets, samples_root, records, tmp_path):
    """`--executor ray` for scenes: each scene a Ray task, the shards and obj_info those of the in-process run."""
    from fixtures_scenes import render_scenes

    results = render_scenes(
        CONFIGS["opd"], SEED, records, samples_root, tmp_path, 2, workers=2, executor="ray"
    ).results
    assert all(r.ok and not r.skipped for r in results), results
    for scene_id in (1_000_000, 1_000_001):
        for part in ("shards", "obj_info"):
            assert (tmp_path / part / f"{scene_id}.json").read_bytes() == (sets["opd"] / part / f"{scene_id}.json").read_bytes()  # fmt: skip


def test_a_stale_scene_is_rendered_again_to_the_same_bytes(sets, samples_root, records, tmp_path):
    import shutil

    from fixtures_scenes import render_scenes

    root = tmp_path / "stale"
    shutil.copytree(sets["opd"], root)
    shard = root / "shards" / "1000000.json"
    original = shard.read_bytes()
    record = json.loads(original)
    shard.write_text(json.dumps({**record, "content_hash": "made-before"}))
    stale_image = root / record["split"] / record["images"][0]["file_name"]
    stale_image.write_bytes(b"not a png")
    results = render_scenes(CONFIGS["opd"], SEED, records, samples_root, root, 2).results
    assert [(r.task_id, r.skipped) for r in results] == [(1_000_000, False), (1_000_001, True)]
    assert shard.read_bytes() == original
    assert stale_image.read_bytes() == (sets["opd"] / record["split"] / stale_image.name).read_bytes()


def test_cli_scene_options_are_checked(tmp_path):
    from typer.testing import CliRunner

    try:
        from opdsynth_cli.main import app
    except ImportError:
        from cli.main import app

    def refused(*args) -> str:
        result = CliRunner().invoke(app, ["render", *map(str, args)])
        assert result.exit_code == 2, result.output + repr(result.exception)
        return result.output

    assert "--flavour: not read by an object run" in refused("--out", tmp_path / "x", "--flavour", "opdmulti")
    out = refused("--out", tmp_path / "y", "--scenes", "1", "--flavour", "opdmultii")
    assert "opdmultii" in out and "opd, opdmulti" in out
    assert "default, opdmulti" in refused("--out", tmp_path / "z", "--scenes", "1", "--camera", "wide")


def test_stats_count_the_objects_in_each_scene_image(sets, tmp_path):
    """`opdsynth stats` on scenes: objects per image, the share with two or more objects with parts, the
    visible_fraction histogram, and each object under its own category (no "Scene" object)."""
    from opdsynth.inspect.stats import stats_markdown, write_stats

    for flavour, root in sets.items():
        stats, paths = write_stats(root, tmp_path / flavour)
        images, anns, per_image = [], [], {}
        for path in sorted((root / "annotations").glob("MotionNet_*.json")):
            data = json.loads(path.read_text())
            images += data["images"]
            anns += data["annotations"]
            per_image.update({(path.name, img["id"]): set() for img in data["images"]})  # ids restart per split
            for a in data["annotations"]:
                per_image[(path.name, a["image_id"])].add(a["instance_id"])
        with_parts = [len(v) for v in per_image.values()]
        expected = sum(n >= 2 for n in with_parts) / len(with_parts)
        assert stats.scenes["share_two_or_more_with_parts"] == pytest.approx(expected), flavour
        assert stats.scenes["objects_with_parts_per_image"] == {
            str(k): with_parts.count(k) for k in sorted(set(with_parts))
        }
        in_scene = [len(img["opdsynth"]["scene"]["objects"]) for img in images]
        assert stats.scenes["images"] == len(images)
        assert sum(stats.scenes["objects_per_image"].values()) == len(images)
        assert stats.scenes["objects_per_image"] == {str(k): in_scene.count(k) for k in sorted(set(in_scene))}
        counts, _ = np.histogram([a["visible_fraction"] for a in anns], bins=10, range=(0.0, 1.0))
        assert stats.scenes["visible_fraction_counts"] == counts.tolist() and sum(counts) == len(anns)
        assert "Scene" not in stats.categories
        models = {a["model_id"] for a in anns}
        assert stats.split_totals["total"]["objects"] == len(models) and len(models) >= 2, flavour
        assert paths["scenes_chart"].stat().st_size > 0 and "## Scenes" in stats_markdown(stats)
        assert json.loads(paths["json"].read_text())["scenes"] == stats.scenes
