"""render/backgrounds.py's `composite` (cv2.copyTo, docs/scaling.md "CPU per image") gives what the plain numpy
version gives: the object's pixels and depth where it is, the background's (moved back) elsewhere."""

from __future__ import annotations

import numpy as np
import pytest

from opdsynth.render.backgrounds import Background, composite
from opdsynth.render.depth_noise import moved_back


def _scene(rng: np.random.Generator, bg_near_m: float):
    rgb = rng.integers(0, 256, (24, 31, 3), dtype=np.uint8)
    on = np.zeros((24, 31), bool)
    on[5:18, 7:25] = rng.random((13, 18)) < 0.8
    depth = np.where(on, rng.uniform(1.0, 2.0, on.shape), 0.0).astype(np.float32)
    bg_depth = rng.uniform(bg_near_m, bg_near_m + 3.0, on.shape).astype(np.float32)
    bg_depth[rng.random(on.shape) < 0.1] = 0.0  # unknown background depth
    bg = Background("b", rng.integers(0, 256, rgb.shape, dtype=np.uint8), bg_depth)
    return rgb, depth, on, bg


@pytest.mark.parametrize("bg_near_m", [0.5, 4.0])  # moved back behind the object, and already behind it
def test_composite_equals_numpy_where(bg_near_m):
    rgb, depth, on, bg = _scene(np.random.default_rng(7), bg_near_m)
    bg_before = (bg.rgb.copy(), bg.depth_m.copy())
    out_rgb, out_depth = composite(rgb, depth, on, bg)
    far = float(depth[on].max())
    shift = max(0.0, far + 0.1 - float(bg.depth_m[bg.depth_m > 0].min()))
    assert (shift > 0) == (bg_near_m < 2.0)
    want_depth = np.where(on, depth, moved_back(bg.depth_m, bg.known, shift)).astype(np.float32)
    assert np.array_equal(out_rgb, np.where(on[..., None], rgb, bg.rgb))
    assert out_depth.dtype == np.float32 and np.array_equal(out_depth, want_depth)
    assert np.array_equal(bg.rgb, bg_before[0]) and np.array_equal(bg.depth_m, bg_before[1])  # left as it was
    rgb_only, none = composite(rgb, depth, on, bg, with_depth=False)
    assert none is None and np.array_equal(rgb_only, out_rgb)


def test_composite_of_float64_depth_and_a_mismatched_background():
    rgb, depth, on, bg = _scene(np.random.default_rng(3), 0.5)
    _, d32 = composite(rgb, depth, on, bg)
    _, d64 = composite(rgb, depth.astype(np.float64), on, bg)
    assert d64.dtype == np.float32 and np.array_equal(d64, d32)
    small = Background("small", bg.rgb[:-1], None)
    with pytest.raises(
        ValueError, match=r"background small: uint8 \(23, 31, 3\), the render is uint8 \(24, 31, 3\)"
    ):
        composite(rgb, depth, on, small)
