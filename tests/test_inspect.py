"""preview and stats on a small dataset rendered here (two real samples: a door + drawer cabinet and a lidded box).

The arrow checks project the annotated axis with the dataset format's own formula, independently of the
module, and look for the arrow colour on the sheet where the axis must land.
"""

from __future__ import annotations

import json
import math
from collections import Counter, defaultdict

import cv2
import numpy as np
import pytest
from PIL import Image
from pycocotools import mask as mask_utils

from opdsynth.batch.runner import ObjectsJob, RunConfig, run_dataset
from opdsynth.inspect import preview as pv
from opdsynth.inspect.stats import dataset_stats, write_stats
from opdsynth.render.plan import RenderConfig

IDS = (40147, 47645)  # door + drawer; lid
render = pytest.mark.render


@pytest.fixture(scope="module")
def dataset(require_renderer, samples_root, tmp_path_factory):
    root = tmp_path_factory.mktemp("inspect_root")
    for i in IDS:
        (root / str(i)).symlink_to(samples_root / str(i), target_is_directory=True)
    out = tmp_path_factory.mktemp("inspect_render")
    cfg = RenderConfig(views=2, random_states=1, backgrounds_per_image=1)
    report = run_dataset(RunConfig(out=out, data_root=root, objects="all", workers=0, job=ObjectsJob(cfg)))
    assert not report.failed, report.failed
    splits = {}
    for s in ("train", "valid", "test"):
        d = json.loads((out / "annotations" / f"MotionNet_{s}.json").read_text())
        if d["images"]:
            splits[s] = d
    split = max(splits, key=lambda s: len(splits[s]["images"]))
    return {"out": out, "splits": splits, "split": split}


def _sheet(result) -> np.ndarray:
    return cv2.cvtColor(cv2.imread(str(result.path), cv2.IMREAD_COLOR), cv2.COLOR_BGR2RGB)


def _crop(sheet: np.ndarray, box) -> np.ndarray:
    return sheet[box.y : box.y + box.size, box.x : box.x + box.size].astype(int)


def _mask(ann) -> np.ndarray:
    rle = mask_utils.merge(mask_utils.frPyObjects(ann["segmentation"], ann["height"], ann["width"]))
    return mask_utils.decode(rle).astype(bool)


def _project(p_cam, K):
    """docs/dataset_format.md: u = fx·X/(−Z) + cx, v = −fy·Y/(−Z) + cy."""
    x, y, z = p_cam
    return np.array([K[0][0] * x / -z + K[0][2], -K[1][1] * y / -z + K[1][2]])


def _anns_by_image(d):
    out = defaultdict(list)
    for a in d["annotations"]:
        out[a["image_id"]].append(a)
    return out


def _near(tile: np.ndarray, uv, colour, radius: int = 1, tol: int = 40) -> bool:
    c, r = int(uv[0]), int(uv[1])
    patch = tile[max(r - radius, 0) : r + radius + 1, max(c - radius, 0) : c + radius + 1]
    return bool((np.abs(patch - np.array(colour)).max(axis=2) <= tol).any())


# ------------------------------------------------------------------------------------------------------
# Pure parts


def test_axis_error_is_sign_agnostic_and_colours_follow_thresholds():
    assert pv.axis_error_deg([0, 0, 1], [0, 0, -1]) == pytest.approx(0.0)
    assert pv.axis_error_deg([1, 0, 0], [0, 1, 0]) == pytest.approx(90.0)
    tilt = [math.sin(math.radians(7)), 0, math.cos(math.radians(7))]
    assert pv.axis_error_deg(tilt, [0, 0, -2]) == pytest.approx(7.0)
    assert pv.accuracy_colour(4.9) == pv.AXIS_OK_COLOUR
    assert pv.accuracy_colour(9.9) == pv.AXIS_NEAR_COLOUR
    assert pv.accuracy_colour(10.1) == pv.AXIS_BAD_COLOUR
    assert pv.accuracy_colour(None) == pv.UNMATCHED_COLOUR


def test_segment_behind_the_camera_is_clipped():
    assert pv.clip_in_front(np.array([0, 0, 1.0]), np.array([0, 0, 2.0])) is None
    a, b = pv.clip_in_front(np.array([0, 0, -1.0]), np.array([0, 0, 1.0]), near_m=0.1)
    assert a[2] == -1.0 and b[2] == pytest.approx(-0.1)


def test_grid_shape():
    assert pv.grid_shape(16, False) == (4, 4)
    assert pv.grid_shape(5, False) == (2, 3)
    assert pv.grid_shape(8, True) == (4, 2)  # pair cells are twice as wide


# ------------------------------------------------------------------------------------------------------
# The contact sheet


@render
def test_sheet_size_grid_and_mask_tint(dataset, tmp_path):
    out, split = dataset["out"], dataset["split"]
    res = pv.write_preview(pv.PreviewConfig(out, tmp_path / "sheet.png", split=split, n=4, seed=3))
    sheet = _sheet(res)
    assert (res.rows, res.cols) == (2, 2)
    assert sheet.shape == (
        pv.HEADER_PX + 2 * (256 + pv.CAPTION_PX + pv.PAD_PX),
        pv.PAD_PX + 2 * (256 + pv.PAD_PX),
        3,
    )
    assert (res.width, res.height) == (sheet.shape[1], sheet.shape[0])
    assert len(res.tiles) == 4 and {(b.x, b.y) for b in res.tiles} == {
        (pv.PAD_PX + c * (256 + pv.PAD_PX), pv.HEADER_PX + r * (256 + pv.CAPTION_PX + pv.PAD_PX))
        for r in range(2)
        for c in range(2)
    }
    d = dataset["splits"][split]
    images, anns = {im["id"]: im for im in d["images"]}, _anns_by_image(d)
    for box in res.tiles:
        im = images[box.image_id]
        raw = cv2.cvtColor(cv2.imread(str(out / split / im["file_name"])), cv2.COLOR_BGR2RGB).astype(int)
        tile = _crop(sheet, box)
        changed = np.abs(tile - raw).max(axis=2) > 8
        union = np.zeros(raw.shape[:2], bool)
        for a in anns[box.image_id]:
            m = _mask(a)
            union |= m
            inner = cv2.erode(m.astype(np.uint8), np.ones((3, 3), np.uint8)).astype(bool)
            assert changed[inner].mean() > 0.9, (
                f"{im['file_name']}: the mask of part {a['motion']['partId']} is not tinted"
            )
        far = ~cv2.dilate(union.astype(np.uint8), np.ones((9, 9), np.uint8)).astype(bool)
        assert changed[far].mean() < 0.15, f"{im['file_name']}: pixels away from the parts changed"


@render
def test_selection_is_seeded_and_spreads_over_objects(dataset):
    from opdsynth.dataset.reader import load_split, model_id_of

    data = load_split(dataset["out"], dataset["split"])
    a, b = pv.select_images(data, 6, seed=1), pv.select_images(data, 6, seed=1)
    assert [i["id"] for i in a] == [i["id"] for i in b]
    assert len({i["id"] for i in a}) == 6
    objects = {model_id_of(i) for i in data.images}
    first = pv.select_images(data, len(objects), seed=5)
    assert {model_id_of(i) for i in first} == objects  # one image of each object before any repeats
    per_object = Counter((model_id_of(i), pv._state_key(i)) for i in pv.select_images(data, 2 * len(objects), 5))
    assert max(per_object.values()) == 1  # and a second image of an object shows another state


@render
def test_axis_arrows_land_on_the_projected_axis(dataset, tmp_path):
    out, split = dataset["out"], dataset["split"]
    d = dataset["splits"][split]
    res = pv.write_preview(pv.PreviewConfig(out, tmp_path / "all.png", split=split, n=len(d["images"])))
    sheet, images, anns = _sheet(res), {im["id"]: im for im in d["images"]}, _anns_by_image(d)
    checked = 0
    for box in res.tiles:
        im = images[box.image_id]
        K = np.reshape(im["camera"]["intrinsic"]["matrix"], (3, 3)).T
        tile = _crop(sheet, box)
        for a in anns[box.image_id]:
            m = a["motion"]
            if m["type"] != "rotation":
                continue
            o = np.array(m["current_origin"])
            end = o + pv.AXIS_LENGTH_OF_DIAGONAL * im["diagonal"] * np.array(m["current_axis"])
            uv0, uv1 = _project(o, K), _project(end, K)
            samples = [uv0 + t * (uv1 - uv0) for t in np.linspace(0.0, 0.6, 7)]
            inside = [uv for uv in samples if 3 <= uv[0] < 253 and 3 <= uv[1] < 253]
            if len(inside) < 4:
                continue
            hits = [_near(tile, uv, pv.GT_AXIS_COLOUR) for uv in inside]
            assert np.mean(hits) >= 0.8, f"{im['file_name']} part {m['partId']}: arrow not on the axis {inside}"
            if 3 <= uv0[0] < 253 and 3 <= uv0[1] < 253:
                assert _near(tile, uv0, pv.GT_AXIS_COLOUR, radius=1), f"{im['file_name']}: no origin dot"
            checked += 1
    assert checked >= 5


def _predictions(d, rotate_deg: float) -> list[dict]:
    out = []
    for a in d["annotations"]:
        m = a["motion"]
        axis = np.array(m["current_axis"])
        if rotate_deg:
            perp = np.cross(axis, [0.3, 0.5, 0.8])
            perp /= np.linalg.norm(perp)
            t = math.radians(rotate_deg)
            axis = math.cos(t) * axis + math.sin(t) * np.cross(perp, axis)
        rle = mask_utils.encode(np.asfortranarray(_mask(a).astype(np.uint8)))
        out.append(
            {
                "image_id": a["image_id"],
                "category_id": a["category_id"],
                "bbox": a["bbox"],
                "score": 0.9,
                "segmentation": {"size": [int(v) for v in rle["size"]], "counts": rle["counts"].decode()},
                "motion": {"type": m["type"], "axis": axis.tolist(), "origin": m["current_origin"]},
            }
        )
    return out


def _arrow_colour_counts(sheet, res, colours) -> Counter:
    """Pixels close to each colour among those where a prediction tile differs from its truth tile."""
    gt = {b.image_id: b for b in res.tiles if b.kind == "gt"}
    counts = Counter()
    for b in res.tiles:
        if b.kind != "pred":
            continue
        pred_tile, gt_tile = _crop(sheet, b), _crop(sheet, gt[b.image_id])
        diff = np.abs(pred_tile - gt_tile).max(axis=2) > 30
        for name, c in colours.items():
            counts[name] += int(((np.abs(pred_tile - np.array(c)).max(axis=2) <= 12) & diff).sum())
    return counts


@render
@pytest.mark.parametrize("rotate_deg, expected", [(0.0, "green"), (20.0, "red")])
def test_prediction_arrows_are_coloured_by_axis_error(dataset, tmp_path, rotate_deg, expected):
    out, split = dataset["out"], dataset["split"]
    d = dataset["splits"][split]
    preds = tmp_path / "preds.json"
    preds.write_text(json.dumps(_predictions(d, rotate_deg)))
    res = pv.write_preview(pv.PreviewConfig(out, tmp_path / "pred.png", split=split, n=6, predictions=preds))
    sheet = _sheet(res)
    assert sum(b.kind == "pred" for b in res.tiles) == 6 and sheet.shape[1] == res.width
    rows, cols = pv.grid_shape(6, True)
    assert res.width == pv.PAD_PX + cols * (2 * 256 + pv.PAIR_GAP_PX + pv.PAD_PX)
    counts = _arrow_colour_counts(
        sheet, res, {"green": pv.AXIS_OK_COLOUR, "orange": pv.AXIS_NEAR_COLOUR, "red": pv.AXIS_BAD_COLOUR}
    )
    others = [k for k in ("green", "orange", "red") if k != expected]
    assert counts[expected] > 100, counts
    assert all(counts[k] < 5 for k in others), counts


@render
def test_preview_cli(dataset, tmp_path):
    from typer.testing import CliRunner

    from opdsynth_cli.main import app

    png = tmp_path / "cli.png"
    r = CliRunner().invoke(
        app, ["preview", str(dataset["out"]), "--split", dataset["split"], "--n", "3", "--out", str(png)]
    )
    assert r.exit_code == 0, r.output
    assert cv2.imread(str(png)).shape[1] == pv.PAD_PX + 2 * (256 + pv.PAD_PX)
    r = CliRunner().invoke(app, ["preview", str(dataset["out"]), "--split", "nope", "--out", str(png)])
    assert r.exit_code == 2 and "valid:" in r.output


# ------------------------------------------------------------------------------------------------------
# Stats


def _expected_counts(splits: dict) -> dict:
    """The tables counted the simple way, one loop over the annotation files."""
    exp = {"parts": {}, "part_images": {}, "motion_images": {}, "images": {}, "objects": {}}
    for s, d in splits.items():
        parts, part_images, motion_images = defaultdict(set), defaultdict(set), defaultdict(set)
        model_of = {im["id"]: im["opdsynth"]["model_id"] for im in d["images"]}
        for a in d["annotations"]:
            model = model_of[a["image_id"]]
            parts[a["motion"]["label"]].add((model, a["motion"]["partId"]))
            part_images[a["motion"]["label"]].add(a["image_id"])
            motion_images[a["motion"]["type"]].add(a["image_id"])
        exp["parts"][s] = {k: len(v) for k, v in parts.items()}
        exp["part_images"][s] = {k: len(v) for k, v in part_images.items()}
        exp["motion_images"][s] = {k: len(v) for k, v in motion_images.items()}
        exp["images"][s] = len(d["images"])
        exp["objects"][s] = len({im["opdsynth"]["model_id"] for im in d["images"]})
    return exp


@render
def test_stats_match_the_annotation_files(dataset, tmp_path):
    stats, paths = write_stats(dataset["out"], tmp_path / "stats")
    exp = _expected_counts(dataset["splits"])
    saved = json.loads(paths["json"].read_text())
    assert saved == json.loads(json.dumps(stats.to_json()))
    for s in dataset["splits"]:
        pt = saved["part_types"][s]
        for group in ("parts", "part_images", "motion_images"):
            assert {k: v for k, v in pt[group].items() if v} == exp[group][s], (s, group)
        assert saved["split_totals"][s]["images"] == exp["images"][s]
        assert saved["split_totals"][s]["objects"] == exp["objects"][s]
    cats = saved["categories"]
    assert set(cats) == {"StorageFurniture", "Box"}
    assert cats["StorageFurniture"]["total"] == {
        "objects": 1,
        "parts": 2,
        "images": sum(exp["images"].values()) - cats["Box"]["total"]["images"],
    }
    assert cats["Box"]["total"]["parts"] == 1
    # 40147 renders 2 views x (1 + 2 parts x 2 states) x (plain + 1 background); 47645 2 x (1 + 1 x 2) x 2
    assert saved["split_totals"]["total"]["images"] == 20 + 12
    comps = {c["composition"]: c for c in saved["compositions"]}
    assert set(comps) == {"1 door + 1 drawer", "1 lid"}
    assert comps["1 door + 1 drawer"]["by_category"] == {"StorageFurniture": 1}
    md = paths["markdown"].read_text()
    assert "| 1 door + 1 drawer | 1 |" in md and "motion images translation" in md
    chart = cv2.imread(str(paths["chart"]))
    assert chart is not None and chart.shape[0] > 100 and chart.shape[1] > 400
    assert Image.open(paths["chart"]).info["Software"].startswith("Matplotlib")  # a chart: matplotlib's
    assert dataset_stats(dataset["out"]).split_totals == stats.split_totals


@render
def test_stats_cli(dataset, tmp_path):
    from typer.testing import CliRunner

    from opdsynth_cli.main import app

    r = CliRunner().invoke(app, ["stats", str(dataset["out"]), "--out-dir", str(tmp_path)])
    assert r.exit_code == 0, r.output
    assert "## Part and motion types" in r.output
    assert {p.name for p in tmp_path.iterdir()} >= {"stats.md", "stats.json", "compositions.png"}
    r = CliRunner().invoke(app, ["stats", str(tmp_path / "missing")])
    assert r.exit_code == 2 and "MotionNet_" in r.output
