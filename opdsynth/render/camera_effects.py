"""What a camera does to a picture: exposure, white balance, tone, vignetting, sensor noise, a little blur, JPEG.

Applied to the written RGB only, after rendering and compositing, one draw per written image (its own name):
the masks, boxes, depth and motion never see it. A `CameraEffects` holds the ranges (part of `--randomize full`,
section "camera" of --randomize-file); `draw_camera_effects` is a pure function of (config, seed, object or scene
id, image name), from the render stage's own streams (`seeds.object_rng`); the draw is written into the image
record (`opdsynth.randomization.camera`). `apply_camera_effects` is cheap: at 256 x 256 a blur (optics), one
table lookup for exposure, white balance and tone, a multiply-add of noise and vignetting in float32, and a JPEG
round trip (cv2) at the drawn quality; the image keeps its size and dtype.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields
from functools import lru_cache

import numpy as np

from opdsynth.render.seeds import object_rng

BLURS = ("none", "gaussian", "defocus")


@dataclass(frozen=True)
class CameraEffects:
    """Ranges, each drawn uniformly per image."""

    exposure_ev_range: tuple[float, float] = (-1.6, 1.2)  # stops: light x 2**ev, in linear light
    white_balance_range: tuple[float, float] = (-0.18, 0.18)  # warm (+) / cool (-): red x (1+w), blue x (1-w)
    tint_range: tuple[float, float] = (-0.06, 0.06)  # green x (1+t): the magenta-green error of auto WB
    gamma_range: tuple[float, float] = (0.78, 1.3)  # the tone curve: out = srgb ** gamma (>1 darker, contrastier)
    contrast_range: tuple[float, float] = (0.85, 1.2)  # around mid grey, after the gamma
    vignette_probability: float = 0.6  # else none
    vignette_range: tuple[float, float] = (0.05, 0.35)  # light lost in the corners (fraction)
    # sigma in levels of 255 after the tone curve, the same everywhere: the gamma's steep slope in the shadows
    # about undoes shot noise's sqrt(signal), so a photo's noise is nearly level-free in sRGB
    noise_probability: float = 0.35  # else none (a phone's picture scaled down to 256 px keeps little)
    noise_sigma_range: tuple[float, float] = (0.6, 2.5)
    blur_probability: float = 0.5  # else sharp
    defocus_fraction: float = 0.35  # of the blurred images: a disc (defocus) instead of a Gaussian (shake, optics)
    blur_px_range: tuple[float, float] = (0.4, 1.3)  # Gaussian sigma, or the disc's radius, in pixels
    jpeg_probability: float = 0.6  # else no lossy re-encoding
    jpeg_quality_range: tuple[float, float] = (40.0, 92.0)

    def __post_init__(self) -> None:
        for f in fields(self):
            v = getattr(self, f.name)
            if f.name.endswith("_probability") or f.name == "defocus_fraction":
                if not 0.0 <= v <= 1.0:
                    raise ValueError(f"camera.{f.name} = {v!r}: expected a probability in [0, 1]")
            elif not v[0] <= v[1]:
                raise ValueError(f"camera.{f.name} = {list(v)!r}: expected [low, high], low <= high")
        checks = {  # field: (lowest, highest) a range may reach
            "jpeg_quality_range": (1.0, 100.0),
            "blur_px_range": (0.0, 8.0),
            "noise_sigma_range": (0.0, 64.0),
            "vignette_range": (0.0, 1.0),
            "gamma_range": (0.1, 10.0),
            "contrast_range": (0.0, 10.0),
            "white_balance_range": (-0.9, 0.9),
            "tint_range": (-0.9, 0.9),
            "exposure_ev_range": (-10.0, 10.0),
        }
        for name, (lo, hi) in checks.items():
            v = getattr(self, name)
            if v[0] < lo or v[1] > hi:
                raise ValueError(f"camera.{name} = {list(v)!r}: expected values within [{lo:g}, {hi:g}]")


@dataclass(frozen=True)
class CameraDraw:
    exposure_ev: float
    gains_rgb: tuple[float, float, float]  # white balance times exposure, in linear light
    gamma: float
    contrast: float
    vignette: float
    noise_sigma: float  # levels of 255; 0: none
    noise_offset: tuple[int, int]  # (row, column) of the image's window in the noise tile
    blur: str  # one of BLURS
    blur_px: float
    jpeg_quality: int  # 0: none


@lru_cache(maxsize=4096)  # the writer and, after the object's last render, its image record each ask for it
def draw_camera_effects(cfg: CameraEffects, seed: int, model_id: int, image_name: str) -> CameraDraw:
    """One image's camera, from its own stream: every written image (plain or composite) draws its own."""
    rng = object_rng(seed, model_id, f"randomize.camera:{image_name}")
    ev = float(rng.uniform(*cfg.exposure_ev_range))
    w, t = float(rng.uniform(*cfg.white_balance_range)), float(rng.uniform(*cfg.tint_range))
    gains = tuple(float(g * 2.0**ev) for g in (1.0 + w, 1.0 + t, 1.0 - w))
    gamma, contrast = float(rng.uniform(*cfg.gamma_range)), float(rng.uniform(*cfg.contrast_range))
    vignette = float(rng.uniform(*cfg.vignette_range))
    noisy, sigma = rng.random() < cfg.noise_probability, float(rng.uniform(*cfg.noise_sigma_range))
    offset = (int(rng.integers(2**16)), int(rng.integers(2**16)))
    blurred, defocus, blur_px = (
        rng.random() < cfg.blur_probability,
        rng.random(),
        float(rng.uniform(*cfg.blur_px_range)),
    )
    blur = ("defocus" if defocus < cfg.defocus_fraction else "gaussian") if blurred else "none"
    jpeg, quality = rng.random() < cfg.jpeg_probability, int(round(rng.uniform(*cfg.jpeg_quality_range)))
    if rng.random() >= cfg.vignette_probability:
        vignette = 0.0
    return CameraDraw(
        ev, gains, gamma, contrast, vignette, sigma if noisy else 0.0, offset, blur, blur_px if blurred else 0.0,
        quality if jpeg else 0,
    )  # fmt: skip


def camera_record(draw: CameraDraw) -> dict:
    """The draw as written to `opdsynth.randomization.camera`."""
    return {
        "exposure_ev": draw.exposure_ev,
        "gains_rgb": list(draw.gains_rgb),
        "gamma": draw.gamma,
        "contrast": draw.contrast,
        "vignette": draw.vignette,
        "noise_sigma": draw.noise_sigma,
        "noise_offset": list(draw.noise_offset),
        "blur": draw.blur,
        "blur_px": draw.blur_px,
        "jpeg_quality": draw.jpeg_quality,
    }


# ---- applying a draw ------------------------------------------------------------------------------------------

NOISE_LEVELS_PER_SIGMA = 32.0  # the noise tile: 128 + 32 N(0, 1) in uint8 (clipped at 4 sigma)
NOISE_GRAIN_PX = 0.7
_LEVELS = np.arange(256, dtype=np.float64) / 255.0
_SRGB_TO_LINEAR = np.where(_LEVELS <= 0.04045, _LEVELS / 12.92, ((_LEVELS + 0.055) / 1.055) ** 2.4)


def tone_table(draw: CameraDraw) -> np.ndarray:
    """256 x 1 x 3 uint8: sRGB in -> linear -> gains -> sRGB -> gamma -> contrast around mid grey."""
    lin = np.clip(_SRGB_TO_LINEAR[:, None] * np.asarray(draw.gains_rgb)[None, :], 0.0, 1.0)
    srgb = np.where(lin <= 0.0031308, lin * 12.92, 1.055 * lin ** (1 / 2.4) - 0.055) ** draw.gamma
    out = np.clip(0.5 + (srgb - 0.5) * draw.contrast, 0.0, 1.0) * 255.0
    return np.round(out).astype(np.uint8).reshape(256, 1, 3)


@lru_cache(maxsize=4)
def noise_tile(height: int, width: int) -> np.ndarray:
    """A fixed field of Gaussian noise, 2H x 2W x 3 uint8 (128 + 32 N(0, 1)), made once per process from a fixed
    seed; an image takes the H x W window at its drawn offset. Drawing 200,000 normals per image would cost more
    than the rest of the effects together. The grain is that of a phone's picture after its denoiser and a
    downscale: correlated over about a pixel (Gaussian, sigma 0.7 px, then back to unit variance), which
    also keeps the JPEG and PNG that follow about as cheap as for a clean picture (white pixel noise made them
    dearer by a few ms)."""
    import cv2

    n = np.random.default_rng(20240611).standard_normal((2 * height, 2 * width, 3), dtype=np.float32)
    n = cv2.GaussianBlur(n, (5, 5), NOISE_GRAIN_PX, borderType=cv2.BORDER_REFLECT)
    n /= n.std()
    tile = np.clip(np.round(128.0 + NOISE_LEVELS_PER_SIGMA * n), 0, 255).astype(np.uint8)
    tile.setflags(write=False)
    return tile


@lru_cache(maxsize=64)
def _vignette(height: int, width: int, strength_x100: int) -> np.ndarray:
    """H x W x 3 uint8, 255 in the centre down to 255 (1 - strength) in the corners (cos^4-like falloff)."""
    y = (np.arange(height) - (height - 1) / 2) / (height / 2)
    x = (np.arange(width) - (width - 1) / 2) / (width / 2)
    r2 = (y[:, None] ** 2 + x[None, :] ** 2) / 2.0
    v = np.round(255.0 * (1.0 - strength_x100 / 100.0 * r2**1.5))
    out = np.repeat(v.astype(np.uint8)[..., None], 3, axis=2)
    out.setflags(write=False)
    return out


def _blurred(rgb: np.ndarray, draw: CameraDraw) -> np.ndarray:
    import cv2

    if draw.blur == "gaussian":  # optics, a little shake
        k = 2 * int(math.ceil(2.0 * draw.blur_px)) + 1  # +-2 sigma: the rest is below a level
        return cv2.GaussianBlur(rgb, (k, k), draw.blur_px, borderType=cv2.BORDER_REFLECT)
    if draw.blur == "defocus":  # a box of the disc's diameter: separable, as cheap as any filter
        k = 2 * int(round(draw.blur_px)) + 1
        return cv2.blur(rgb, (k, k), borderType=cv2.BORDER_REFLECT)
    return rgb


def apply_camera_effects(rgb_uint8: np.ndarray, draw: CameraDraw) -> np.ndarray:
    """H x W x 3 uint8 in, the same shape out; the same draw gives the same bytes. Passes, all uint8 in OpenCV:
    blur (if drawn), the tone table, the vignette, noise (one weighted add of the noise tile's window), JPEG."""
    import cv2

    if rgb_uint8.dtype != np.uint8 or rgb_uint8.ndim != 3 or rgb_uint8.shape[2] != 3:
        raise ValueError(
            f"apply_camera_effects: expected H x W x 3 uint8, got {rgb_uint8.shape} {rgb_uint8.dtype}"
        )
    h, w = rgb_uint8.shape[:2]
    img = _blurred(np.ascontiguousarray(rgb_uint8), draw)  # the lens comes first
    img = cv2.LUT(img, tone_table(draw))
    strength = int(round(draw.vignette * 100))
    if strength:
        img = cv2.multiply(img, _vignette(h, w, strength), scale=1.0 / 255.0)
    if draw.noise_sigma > 0.0:
        oy, ox = draw.noise_offset
        window = noise_tile(h, w)[oy % h : oy % h + h, ox % w : ox % w + w]
        beta = draw.noise_sigma / NOISE_LEVELS_PER_SIGMA
        img = cv2.addWeighted(img, 1.0, window, beta, -128.0 * beta)
    if draw.jpeg_quality:
        bgr = cv2.cvtColor(img, cv2.COLOR_RGB2BGR)  # JPEG's luma and chroma are made from cv2's BGR
        ok, buf = cv2.imencode(".jpg", bgr, [cv2.IMWRITE_JPEG_QUALITY, draw.jpeg_quality])
        if not ok:
            raise RuntimeError(f"cv2 could not encode a {w} x {h} JPEG at quality {draw.jpeg_quality}")
        img = cv2.cvtColor(cv2.imdecode(buf, cv2.IMREAD_COLOR), cv2.COLOR_BGR2RGB)
    return img


@dataclass(frozen=True)
class CameraLook:
    """What the writer needs to give each written image its camera: the ranges and the keys of the draws."""

    config: CameraEffects
    seed: int
    model_id: int  # or the scene id

    def apply(self, rgb_uint8: np.ndarray, image_name: str) -> np.ndarray:
        return apply_camera_effects(
            rgb_uint8, draw_camera_effects(self.config, self.seed, self.model_id, image_name)
        )


def with_camera(look: CameraLook | None, rgb_uint8: np.ndarray, image_name: str) -> np.ndarray:
    """`rgb_uint8` as the camera of `image_name` saw it; unchanged (the same array) without camera effects."""
    return rgb_uint8 if look is None else look.apply(rgb_uint8, image_name)
