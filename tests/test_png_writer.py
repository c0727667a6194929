"""opdsynth's own PNG writer (dataset/writer.py): what PIL and cv2 (OPD's loaders) decode equals what was written,
for every kind of image the pipeline writes, every row filter and compression level; bad input is refused."""

from __future__ import annotations

import io
import zlib

import cv2
import numpy as np
import pytest
from PIL import Image

from opdsynth.dataset.writer import (
    PNG_ROW_FILTERS,
    depth_to_mm,
    encode_png,
    write_depth_png,
    write_rgb_png,
    write_sensor_depth_png,
)


def _images(rng: np.random.Generator) -> dict[str, np.ndarray]:
    """A drawn 'render': a flat background, a box with a gradient, noise on it; and odd sizes."""
    rgb = np.full((37, 53, 3), 255, np.uint8)
    rgb[5:30, 10:40] = np.linspace(0, 255, 30, dtype=np.uint8)[None, :, None]
    rgb[12:20, 15:25] = rng.integers(0, 256, (8, 10, 3), dtype=np.uint8)
    depth_mm = np.zeros((37, 53), np.uint16)
    depth_mm[5:30, 10:40] = 1200 + np.arange(30, dtype=np.uint16)[None, :] * 7
    depth_mm[0, 0], depth_mm[-1, -1] = 65535, 1  # both bytes of the big-endian samples matter
    return {
        "rgb": rgb,
        "grey8": rgb[..., 0].copy(),
        "depth_mm": depth_mm,
        "random_rgb": rng.integers(0, 256, (1, 7, 3), dtype=np.uint8),
        "random_u16": rng.integers(0, 65536, (9, 1), dtype=np.uint16),
    }


def _decoded_cv2(png: bytes) -> np.ndarray:
    out = cv2.imdecode(np.frombuffer(png, np.uint8), cv2.IMREAD_UNCHANGED)
    return cv2.cvtColor(out, cv2.COLOR_BGR2RGB) if out.ndim == 3 else out


def _decoded_pil(png: bytes) -> np.ndarray:
    im = Image.open(io.BytesIO(png))
    im.load()
    arr = np.asarray(im)
    return arr.astype(np.uint16) if im.mode.startswith("I") else arr


@pytest.mark.parametrize("row_filter", sorted(PNG_ROW_FILTERS))
@pytest.mark.parametrize("level", [0, 1, 2, 3, 6, 9])
def test_png_decodes_to_the_same_array_in_cv2_and_pil(row_filter, level):
    for name, img in _images(np.random.default_rng(3)).items():
        png = encode_png(img, level, row_filter)
        for decode in (_decoded_cv2, _decoded_pil):
            out = decode(png)
            assert out.dtype == img.dtype and out.shape == img.shape, (name, decode.__name__, out.dtype, out.shape)
            assert np.array_equal(out, img), (name, decode.__name__, row_filter, level)


def test_png_header_says_16_bit_grey_and_8_bit_rgb():
    imgs = _images(np.random.default_rng(0))
    for name, (bit_depth, colour_type) in (("depth_mm", (16, 0)), ("rgb", (8, 2)), ("grey8", (8, 0))):
        png = encode_png(imgs[name], 1)
        assert png[12:16] == b"IHDR" and (png[24], png[25]) == (bit_depth, colour_type), name


def test_level_zero_stores_and_higher_levels_compress_more():
    img = _images(np.random.default_rng(0))["rgb"]
    sizes = {lvl: len(encode_png(img, lvl)) for lvl in (0, 1, 9)}
    assert sizes[0] > img.size  # stored: every byte and a filter byte per row
    assert sizes[9] < sizes[1] < sizes[0]
    idat = encode_png(img, 0)
    start = idat.index(b"IDAT") + 4
    raw = zlib.decompress(idat[start : start + int.from_bytes(idat[start - 8 : start - 4], "big")])
    assert len(raw) == img.shape[0] * (img.shape[1] * 3 + 1)


def test_writers_write_what_they_were_given(tmp_path):
    imgs = _images(np.random.default_rng(1))
    write_rgb_png(tmp_path / "a" / "c.png", imgs["rgb"], 1)
    depth_m = imgs["depth_mm"].astype(np.float32) / 1000.0
    write_depth_png(tmp_path / "d.png", depth_m, 1)
    write_sensor_depth_png(tmp_path / "s.png", imgs["depth_mm"], 1)
    assert np.array_equal(_decoded_cv2((tmp_path / "a" / "c.png").read_bytes()), imgs["rgb"])
    assert np.array_equal(cv2.imread(str(tmp_path / "d.png"), cv2.IMREAD_UNCHANGED), depth_to_mm(depth_m))
    assert np.array_equal(cv2.imread(str(tmp_path / "s.png"), cv2.IMREAD_UNCHANGED), imgs["depth_mm"])


def test_bad_input_is_refused_with_the_value_and_the_valid_ones(tmp_path):
    img = _images(np.random.default_rng(0))["rgb"]
    with pytest.raises(ValueError, match=r"PNG compression 10: expected a deflate level 0-9"):
        encode_png(img, 10)
    with pytest.raises(ValueError, match=r"row filter 'paeth': expected one of none, sub, up"):
        encode_png(img, 1, "paeth")
    with pytest.raises(ValueError, match=r"could not encode .*x\.png as PNG: PNG of a float32 image of shape"):
        write_rgb_png(tmp_path / "x.png", img.astype(np.float32), 1)
    with pytest.raises(ValueError, match=r"expected uint16 millimetres, got int32"):
        write_sensor_depth_png(tmp_path / "s.png", np.zeros((2, 2), np.int32), 1)


_SAME_BYTES = """
import hashlib, sys
from concurrent.futures import ThreadPoolExecutor
import numpy as np
from opdsynth.dataset.writer import encode_png
if sys.argv[1] == "reused":  # as a renderer process: freed memory kept and handed out again, full of old bytes
    from opdsynth.render.warmup import reuse_freed_memory
    reuse_freed_memory()
    rng = np.random.default_rng(5)
    junk = [bytearray(rng.bytes(int(n))) for n in rng.integers(1_000, 1_500_000, 40)]
    del junk
rng = np.random.default_rng(0)
imgs = []
for k in range(24):
    img = np.full((96, 128, 3), 255, np.uint8)
    img[10:80, 20:110] = rng.integers(0, 256, (70, 90, 3), dtype=np.uint8) // (1 + k % 7)
    imgs.append(img)
with ThreadPoolExecutor(2) as pool:  # two encoder threads, as the pipeline's
    pngs = list(pool.map(lambda im: encode_png(im, 1) + encode_png(im, 6), imgs))
print(hashlib.sha256(b"".join(pngs)).hexdigest())
"""


def test_deflate_gives_the_same_bytes_in_a_renderer_process(tmp_path):
    """The writer's deflate (zlib-ng) is a function of the pixels and the level: the same bytes in a fresh
    process and in one that reuses freed memory, with two encoder threads (ISA-L's deflate, used before, gave
    other bytes for the same rows across renderer processes)."""
    import subprocess
    import sys

    digests = {
        mode: subprocess.run(
            [sys.executable, "-c", _SAME_BYTES, mode], capture_output=True, text=True, timeout=120, check=True
        ).stdout.strip()
        for mode in ("fresh", "reused")
    }
    assert len(digests["fresh"]) == 64 and digests["fresh"] == digests["reused"], digests
