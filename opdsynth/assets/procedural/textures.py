"""Small procedural textures (numpy only), written as PNG with PIL.

All textures tile seamlessly (periodic noise made in the Fourier domain), because the box UVs
repeat them over panels of any size. They are small (64x64 RGB) to keep each object a few hundred
KB. Every function takes the object's own ``np.random.Generator``, so a seed gives the same bytes.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from PIL import Image

TEXTURE_SIZE_PX = 64


def periodic_noise(rng: np.random.Generator, size: int, sigma_u: float, sigma_v: float) -> np.ndarray:
    """Gaussian-filtered white noise that wraps around, in [-1, 1].

    ``sigma_u``/``sigma_v`` are the filter widths in cycles per pixel along u (columns) and v (rows);
    a small sigma along u gives streaks that run along u (wood grain, brushed metal).
    """
    white = rng.standard_normal((size, size))
    f = np.fft.fftfreq(size)
    fv, fu = np.meshgrid(f, f, indexing="ij")
    filt = np.exp(-0.5 * ((fu / sigma_u) ** 2 + (fv / sigma_v) ** 2))
    n = np.real(np.fft.ifft2(np.fft.fft2(white) * filt))
    n -= n.mean()
    return n / max(float(np.abs(n).max()), 1e-9)


def _to_uint8(rgb: np.ndarray) -> np.ndarray:
    return np.clip(np.round(rgb * 255.0), 0, 255).astype(np.uint8)


def wood(rng: np.random.Generator, light_rgb, dark_rgb, size: int = TEXTURE_SIZE_PX) -> np.ndarray:
    """Wood grain: wavy stripes that run along u (the panel's long edge, see ``mesh.box``)."""
    v = np.arange(size)[:, None] / size
    warp = periodic_noise(rng, size, 0.01, 0.06)
    rings = int(rng.integers(3, 7))  # an integer count keeps the stripes periodic in v
    phase = 2 * np.pi * (rings * v + 0.35 * warp)
    grain = (0.5 + 0.5 * np.sin(phase)) ** 3
    fine = 0.06 * periodic_noise(rng, size, 0.02, 0.4)
    t = np.clip(grain * 0.8 + fine, 0.0, 1.0)[..., None]
    light = np.asarray(light_rgb, dtype=float)
    dark = np.asarray(dark_rgb, dtype=float)
    return _to_uint8(light * (1 - t) + dark * t)


def painted(rng: np.random.Generator, rgb, amount: float = 0.035, size: int = TEXTURE_SIZE_PX) -> np.ndarray:
    """A nearly flat colour with a little mottling (paint, plastic, enamel)."""
    n = periodic_noise(rng, size, 0.15, 0.15)[..., None]
    return _to_uint8(np.asarray(rgb, dtype=float) * (1.0 + amount * n))


def brushed_metal(rng: np.random.Generator, rgb, size: int = TEXTURE_SIZE_PX) -> np.ndarray:
    """Brushed metal: fine streaks along u over a faint large-scale sheen."""
    streaks = periodic_noise(rng, size, 0.004, 0.45)
    sheen = periodic_noise(rng, size, 0.04, 0.04)
    shade = 1.0 + 0.07 * streaks + 0.04 * sheen
    return _to_uint8(np.asarray(rgb, dtype=float)[None, None, :] * shade[..., None])


def write_png(image: np.ndarray, path: Path) -> None:
    """Opaque RGB PNG (SAPIEN discards texels with alpha 0); PIL writes no timestamp chunk."""
    Image.fromarray(np.ascontiguousarray(image, dtype=np.uint8)).save(path, format="PNG")


def mean_rgb(image: np.ndarray) -> tuple[float, float, float]:
    """Average colour in [0, 1], used as the material's stand-in colour where textures are ignored."""
    m = image.reshape(-1, 3).mean(axis=0) / 255.0
    return (float(m[0]), float(m[1]), float(m[2]))
