"""opdsynth/dataset/reader.py, the one reader of the format: one segmentation decoder for polygons and both RLEs,
one model-id rule (the file name's, which validate holds `opdsynth.model_id` to), K and the camera of either flavour."""

from __future__ import annotations

import json

import numpy as np
import pytest
from fixtures_dataset import write_fixture_dataset
from pycocotools import mask as mask_utils

from opdsynth.dataset import reader
from opdsynth.dataset.validate import validate_dataset


def _drawn_mask() -> np.ndarray:
    mask = np.zeros((12, 16), bool)
    mask[2:9, 3:11] = True
    mask[4:6, 5:8] = False  # a hole
    mask[10:12, 0:2] = True  # a second piece
    return mask


def test_polygons_and_both_rles_decode_to_the_same_mask():
    mask = _drawn_mask()
    rle = mask_utils.encode(np.asfortranarray(mask.astype(np.uint8)))
    as_str = {"size": rle["size"], "counts": rle["counts"].decode("ascii")}
    flat = mask.flatten(order="F").astype(int)
    runs, value, n = [], 0, 0
    for v in flat:  # uncompressed RLE by a plain loop: run lengths alternating from 0
        if v != value:
            runs.append(n)
            value, n = v, 0
        n += 1
    uncompressed = {"size": [12, 16], "counts": [*runs, n]}
    polygons = [[3, 2, 11, 2, 11, 9, 3, 9], [0, 10, 2, 10, 2, 12, 0, 12]]  # pixel corners, without the hole
    for segmentation in (rle, as_str, uncompressed):
        assert np.array_equal(reader.decode_mask(segmentation, 12, 16), mask)
    filled = mask.copy()
    filled[4:6, 5:8] = True
    assert np.array_equal(reader.decode_mask(polygons, 12, 16), filled)
    assert int(mask_utils.area(reader.segmentation_rle(as_str, 12, 16))) == int(mask.sum())
    with pytest.raises(ValueError, match="expected polygons or RLE"):
        reader.decode_mask(7, 12, 16)


def test_the_model_id_is_the_file_names():
    assert reader.model_id_of({"file_name": "7179-2-1-3+bg0.png", "opdsynth": {"model_id": 7179}}) == 7179
    assert reader.model_id_of({"file_name": "1000003-4.png", "opdsynth": {"scene_id": 1000003}}) == 1000003
    with pytest.raises(ValueError, match="'scene-1.png' does not start with an integer model id"):
        reader.model_id_of({"file_name": "scene-1.png"})


def test_validate_holds_the_recorded_model_id_to_the_file_names(tmp_path):
    root = write_fixture_dataset(tmp_path / "data", size=32, views=1, models={"train": (101,), "test": (301,)})
    ok, problems = validate_dataset(root)
    assert not [p for p in problems if "model_id" in p], problems
    path = reader.annotation_path(root, "train")
    coco = json.loads(path.read_text())
    coco["images"][0]["opdsynth"]["model_id"] = 555
    path.write_text(json.dumps(coco))
    _, problems = validate_dataset(root)
    assert [p for p in problems if "opdsynth.model_id 555 is not the model id 101" in p], problems


def test_K_and_the_camera_of_both_flavours():
    K = np.array([[100.0, 0, 32], [0, 100.0, 24], [0, 0, 1]])
    T_gl = np.eye(4)
    T_gl[:3, 3] = [1.0, 2.0, 3.0]
    opd = {"file_name": "1-0-0.png", "camera": {"intrinsic": {"fov": 50.0, "matrix": K.T.flatten().tolist()},
                                                "extrinsic": {"matrix": T_gl.T.flatten().tolist()}}}  # fmt: skip
    T_cv = T_gl @ reader.T_GL_CV
    multi = {"file_name": "1000000-0.png", "opdsynth": {"fov_deg": 48.4},
             "camera": {"intrinsic": K.T.flatten().tolist(), "extrinsic": T_cv.T.flatten().tolist()}}  # fmt: skip
    for image in (opd, multi):
        assert np.array_equal(reader.intrinsic_matrix(image, 48, 64), K)
        assert np.allclose(reader.T_world_cam_gl(image), T_gl)
    assert reader.flavour_of(opd) == "opd" and reader.flavour_of(multi) == "opdmulti"
    assert np.allclose(reader.extrinsic_matrix(multi), T_cv)
    assert np.allclose(reader.R_gl_cam(multi), np.diag([1.0, -1.0, -1.0]))
    assert reader.fov_deg_of(multi) == 48.4 and reader.fov_deg_of(opd) == 50.0
    f = 48 / (2 * np.tan(np.radians(50.0) / 2))  # a bare image: from the vertical fov, centred
    assert np.allclose(reader.intrinsic_matrix(None, 48, 64), [[f, 0, 32], [0, f, 24], [0, 0, 1]])


def test_matrices_as_the_format_stores_them_round_trip_and_a_bad_one_is_named():
    from opdsynth.dataset.records import col_major, matrix4_from_col_major

    T = np.arange(16, dtype=float).reshape(4, 4)
    stored = col_major(T)
    assert stored[:4] == [0.0, 4.0, 8.0, 12.0]  # the first column first, as OPD's `extrinsic.matrix`
    assert np.array_equal(matrix4_from_col_major(stored), T)
    assert col_major(np.eye(3)) == [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0]
    with pytest.raises(
        ValueError, match=r"obj_info object_pose must be 16 column-major numbers, got shape \(12,\)"
    ):
        matrix4_from_col_major(stored[:12], "obj_info object_pose")
    image = {"file_name": "1-0-0.png", "camera": {"extrinsic": {"matrix": stored[:9]}}}
    with pytest.raises(ValueError, match="1-0-0.png"):
        reader.extrinsic_matrix(image)
