"""The camera's effects (render/camera_effects.py): pure seeded draws within their ranges, cheap, RGB only."""

from __future__ import annotations

import json
import time
from dataclasses import fields, replace

import numpy as np
import pytest

from opdsynth.render.camera_effects import (
    BLURS,
    CameraEffects,
    CameraLook,
    apply_camera_effects,
    camera_record,
    draw_camera_effects,
    tone_table,
    with_camera,
)
from opdsynth.render.randomize import preset, randomization_record, randomize_config


def _picture(size: int = 256) -> np.ndarray:
    """A drawn scene: a grey gradient wall, a coloured box, a white background strip."""
    y, x = np.mgrid[0:size, 0:size]
    img = np.stack([40 + 150 * x / size, 60 + 120 * y / size, np.full_like(x, 110.0)], axis=-1)
    img[size // 4 : size // 2, size // 3 : 2 * size // 3] = (200, 60, 40)
    img[:, -size // 8 :] = 255
    return img.astype(np.uint8)


def test_draws_are_pure_per_image_and_within_ranges():
    cfg = CameraEffects()
    a = draw_camera_effects(cfg, 0, 7179, "7179-0-0+bg1")
    assert a == draw_camera_effects(cfg, 0, 7179, "7179-0-0+bg1")  # the same keys, the same draw
    assert a != draw_camera_effects(cfg, 0, 7179, "7179-0-0+bg2")  # each written image its own
    assert a != draw_camera_effects(cfg, 1, 7179, "7179-0-0+bg1")
    draws = [draw_camera_effects(cfg, 0, 1, f"img{i}") for i in range(400)]
    ev = np.array([d.exposure_ev for d in draws])
    assert cfg.exposure_ev_range[0] <= ev.min() and ev.max() <= cfg.exposure_ev_range[1]
    assert ev.max() - ev.min() > 0.8 * (cfg.exposure_ev_range[1] - cfg.exposure_ev_range[0])
    for d in draws:
        assert cfg.gamma_range[0] <= d.gamma <= cfg.gamma_range[1]
        assert cfg.contrast_range[0] <= d.contrast <= cfg.contrast_range[1]
        assert d.vignette == 0.0 or cfg.vignette_range[0] <= d.vignette <= cfg.vignette_range[1]
        assert d.noise_sigma == 0.0 or cfg.noise_sigma_range[0] <= d.noise_sigma <= cfg.noise_sigma_range[1]
        assert d.blur in BLURS and (d.blur == "none") == (d.blur_px == 0.0)
        assert d.jpeg_quality == 0 or cfg.jpeg_quality_range[0] <= d.jpeg_quality <= cfg.jpeg_quality_range[1]
        w = (d.gains_rgb[0] - d.gains_rgb[2]) / (d.gains_rgb[0] + d.gains_rgb[2])  # (1+w - (1-w)) / 2
        assert cfg.white_balance_range[0] - 1e-9 <= w <= cfg.white_balance_range[1] + 1e-9
    share = lambda pred: np.mean([pred(d) for d in draws])  # noqa: E731
    assert abs(share(lambda d: d.blur != "none") - cfg.blur_probability) < 0.1
    assert abs(share(lambda d: d.jpeg_quality > 0) - cfg.jpeg_probability) < 0.1
    assert abs(share(lambda d: d.noise_sigma > 0) - cfg.noise_probability) < 0.1
    assert abs(share(lambda d: d.vignette > 0) - cfg.vignette_probability) < 0.1
    assert json.loads(json.dumps(camera_record(a))) == camera_record(a)  # plain data
    assert set(camera_record(a)) == {f.name for f in fields(a)}


def test_apply_is_deterministic_keeps_the_shape_and_changes_the_picture():
    img = _picture()
    before = img.copy()
    d = draw_camera_effects(CameraEffects(), 0, 1, "x")
    out = apply_camera_effects(img, d)
    assert np.array_equal(img, before)  # the input is not written to
    assert out.shape == img.shape and out.dtype == np.uint8
    assert np.array_equal(out, apply_camera_effects(img, d))
    assert np.abs(out.astype(int) - img).mean() > 2.0
    with pytest.raises(ValueError, match="H x W x 3 uint8"):
        apply_camera_effects(img.astype(np.float32), d)
    assert with_camera(None, img, "x") is img  # without camera effects: the very array
    look = CameraLook(CameraEffects(), 0, 1)
    assert np.array_equal(with_camera(look, img, "x"), out)


def _plain(**kw):
    """A draw that does only what `kw` says."""
    d = draw_camera_effects(CameraEffects(), 0, 1, "x")
    base = dict(
        exposure_ev=0.0, gains_rgb=(1.0, 1.0, 1.0), gamma=1.0, contrast=1.0, vignette=0.0, noise_sigma=0.0,
        blur="none", blur_px=0.0, jpeg_quality=0,
    )  # fmt: skip
    return replace(d, **{**base, **kw})


def test_each_effect_does_what_it_says():
    img = _picture()
    assert np.array_equal(apply_camera_effects(img, _plain()), img)  # the identity draw changes nothing
    assert np.array_equal(tone_table(_plain())[:, 0, 0], np.arange(256))
    brighter = apply_camera_effects(img, _plain(gains_rgb=(2.0, 2.0, 2.0)))
    darker = apply_camera_effects(img, _plain(gains_rgb=(0.5, 0.5, 0.5)))
    assert darker.mean() < img.mean() - 20 < img.mean() + 20 < brighter.mean()
    warm = apply_camera_effects(img, _plain(gains_rgb=(1.2, 1.0, 0.8))).astype(int)
    assert warm[..., 0].mean() > img[..., 0].mean() + 5 and warm[..., 2].mean() < img[..., 2].mean() - 5
    vig = apply_camera_effects(img, _plain(vignette=0.3)).astype(int)
    assert vig[128, 100, 1] >= img[128, 100, 1] - 1 and vig[2, 2, 1] < 0.8 * img[2, 2, 1]
    noisy = apply_camera_effects(img, _plain(noise_sigma=3.0)).astype(int) - img
    flat = noisy[140:250, 10:150]  # away from clipped white
    assert abs(flat.mean()) < 0.3 and 2.5 < flat.std() < 3.5
    for blur in ("gaussian", "defocus"):
        soft = apply_camera_effects(img, _plain(blur=blur, blur_px=1.2)).astype(int)
        edge = lambda a: np.abs(np.diff(a[:, :, 0], axis=1)).max()  # noqa: E731
        assert edge(soft) < 0.8 * edge(img.astype(int))
    jpeg = apply_camera_effects(img, _plain(jpeg_quality=40)).astype(int)
    assert 0.3 < np.abs(jpeg - img).mean() < 6.0  # lossy, not a different picture


def test_full_has_the_camera_and_the_file_sets_its_ranges(tmp_path):
    assert preset("full").camera == CameraEffects() and preset("light").camera is None
    f = tmp_path / "r.json"
    f.write_text(json.dumps({"camera": {"exposure_ev_range": [-0.5, 0.5], "jpeg_probability": 0.0}}))
    cfg = randomize_config("full", f)
    assert cfg.camera.exposure_ev_range == (-0.5, 0.5) and cfg.camera.jpeg_probability == 0.0
    assert randomize_config("light", f).camera.exposure_ev_range == (-0.5, 0.5)  # a section from its defaults
    f.write_text(json.dumps({"camera": None}))
    assert randomize_config("full", f).camera is None
    f.write_text(json.dumps({"camera": {"jpeg_quality_range": [0, 90]}}))
    with pytest.raises(ValueError, match=r"camera.jpeg_quality_range = \[0.0, 90.0\].*\[1, 100\]"):
        randomize_config("full", f)
    f.write_text(json.dumps({"camera": {"blur_probability": 2}}))
    with pytest.raises(ValueError, match="camera.blur_probability = 2.0: expected a probability"):
        randomize_config("full", f)
    f.write_text(json.dumps({"camera": {"exposure": 1}}))
    with pytest.raises(ValueError, match="unknown fields.*exposure_ev_range"):
        randomize_config("full", f)
    d = draw_camera_effects(CameraEffects(), 0, 1, "x")
    rec = randomization_record(preset("full"), None, None, None, "x", None, d)
    assert rec["camera"] == camera_record(d)


def test_cost_per_image_is_small():
    """A few milliseconds of CPU at most for a 256 x 256 image (about 1 ms measured with the machine loaded)."""
    img = _picture()
    draws = [draw_camera_effects(CameraEffects(), 0, 1, f"i{k}") for k in range(40)]
    apply_camera_effects(img, draws[0])  # the noise tile, once per process
    t0 = time.process_time()
    for d in draws:
        apply_camera_effects(img, d)
    per_image_ms = (time.process_time() - t0) / len(draws) * 1e3
    assert per_image_ms < 5.0, per_image_ms
