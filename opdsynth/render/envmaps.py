"""Environment maps for image-based light: opdsynth's own four, or a user folder; KTX cubemaps cached on disk.

opdsynth draws four LDR lat-long maps in numpy (`latlong`: an overcast sky, a sunset, a photo studio, a room
with a window), deterministic, so their content hash never changes. SAPIEN turns a lat-long image into a
prefiltered cubemap on the device, seconds of CPU on lavapipe every process; `ktx_for` does it once and keeps
the `.ktx` (mips included, loads in 0.1 s) under the cache folder (`OPDSYNTH_CACHE`, default
~/.cache/opdsynth/envmaps), named by the content hash. A user folder (`--envmaps DIR`) may hold `.ktx`
cubemaps (used as they are) and lat-long `.png`/`.jpg`/`.hdr`/`.exr` images (converted and cached the same way).

With a map, specular light is `env x (F A + B)` with (A, B) from a split-sum BRDF table; `brdf_lut` computes
it in numpy (GGX, Smith-Schlick, 1,024 Hammersley samples, as SAPIEN's own compute shader does at 512 x 512)
at 64 x 64 in ~0.1 s, instead of SAPIEN's seconds on lavapipe.
"""

from __future__ import annotations

import hashlib
import math
import os
import threading
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path

import numpy as np

KINDS = ("overcast", "sunset", "studio", "window_room")
IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".hdr", ".exr")


@dataclass(frozen=True)
class EnvironmentMap:
    name: str  # "<stem>-<content hash>": what image records name
    ktx: Path


def cache_dir() -> Path:
    root = os.environ.get("OPDSYNTH_CACHE")
    return (Path(root) if root else Path.home() / ".cache" / "opdsynth") / "envmaps"


# ---- opdsynth's own maps -----------------------------------------------------------------------------------


def _directions(width: int) -> tuple[np.ndarray, np.ndarray]:
    """Azimuth (0..2 pi, along the columns) and elevation (pi/2 at the top row .. -pi/2) of each texel centre."""
    h = width // 2
    az = (np.arange(width) + 0.5) / width * 2 * math.pi
    el = math.pi / 2 - (np.arange(h) + 0.5) / h * math.pi
    return np.meshgrid(az, el)


def _blend(a, b, t) -> np.ndarray:
    t = np.clip(t, 0.0, 1.0)[..., None]
    return np.asarray(a, float) * (1 - t) + np.asarray(b, float) * t


def _spot(az, el, az0, el0, radius) -> np.ndarray:
    """Angular distance (radians) of each texel from the direction (az0, el0), as a soft disc of `radius`."""
    c = np.sin(el) * math.sin(el0) + np.cos(el) * math.cos(el0) * np.cos(az - az0)
    return np.clip(1.0 - np.arccos(np.clip(c, -1, 1)) / radius, 0.0, 1.0)


def latlong(kind: str, width: int = 256) -> np.ndarray:
    """One of opdsynth's own maps: width x width/2 x 3 uint8 sRGB, the top row straight up (+z in the scene)."""
    if kind not in KINDS:
        raise ValueError(f"environment map {kind!r}: expected one of {', '.join(KINDS)}")
    az, el = _directions(width)
    rng = np.random.default_rng(KINDS.index(kind))
    up = np.clip(el / (math.pi / 2), -1, 1)
    if kind == "overcast":
        rgb = _blend([0.78, 0.8, 0.83], [0.95, 0.96, 0.97], up * 1.5)
        rgb = np.where(el[..., None] < 0, _blend([0.45, 0.42, 0.38], [0.3, 0.28, 0.25], -up * 3), rgb)
    elif kind == "sunset":
        sky = _blend([1.0, 0.62, 0.32], [0.25, 0.32, 0.6], np.clip(up, 0, 1) ** 0.5 * 1.2)
        sun = _spot(az, el, 1.3, math.radians(6), math.radians(4)) ** 0.5
        sky = _blend(sky, [1.0, 0.95, 0.8], sun + 0.5 * _spot(az, el, 1.3, math.radians(6), math.radians(25)))
        rgb = np.where(el[..., None] < 0, _blend([0.35, 0.22, 0.15], [0.12, 0.1, 0.09], -up * 4), sky)
    elif kind == "studio":
        rgb = _blend([0.22, 0.22, 0.23], [0.1, 0.1, 0.11], up * 0.5 + 0.5)
        for az0, el0, w, h in ((0.6, 0.5, 0.5, 0.35), (2.9, 0.35, 0.4, 0.3), (4.6, 1.1, 0.7, 0.25)):
            box = (np.abs(np.angle(np.exp(1j * (az - az0)))) < w / 2) & (np.abs(el - el0) < h / 2)
            rgb = np.where(box[..., None], [1.0, 0.98, 0.95], rgb)
        rgb = np.where(el[..., None] < -0.05, [0.32, 0.31, 0.3], rgb)
    else:  # a room: beige walls, a bright window, a wooden floor, a ceiling lamp
        rgb = np.broadcast_to(np.array([0.82, 0.76, 0.66]), (*az.shape, 3)).copy()
        window = (np.abs(np.angle(np.exp(1j * (az - 2.2)))) < 0.45) & (el > 0.0) & (el < 0.6)
        sky = _blend([0.85, 0.92, 1.0], [0.55, 0.7, 0.95], el / 0.6)
        rgb = np.where(window[..., None], sky, rgb)
        rgb = np.where(
            el[..., None] < -0.25, _blend([0.5, 0.34, 0.2], [0.38, 0.25, 0.15], np.sin(az * 40) * 0.5 + 0.5), rgb
        )
        rgb = np.where(el[..., None] > 1.0, [0.9, 0.9, 0.88], rgb)
        rgb = _blend(rgb, [1.0, 0.95, 0.85], _spot(az, el, 0.0, math.pi / 2, math.radians(8)))
    rgb = rgb * (1.0 + rng.normal(0.0, 0.015, (*az.shape, 1)))  # a little grain against banding
    return (np.clip(rgb, 0.0, 1.0) * 255.0).round().astype(np.uint8)


# ---- KTX cubemaps --------------------------------------------------------------------------------------------

_LOCK = threading.Lock()


def _content_hash(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()[:12]


def ktx_for(image: Path | np.ndarray, stem: str, folder: Path | None = None) -> EnvironmentMap:
    """A lat-long image (a file, or an H x 2H x 3 uint8 array) as a cached KTX cubemap: converted by SAPIEN
    (`RenderCubemap(...).export`) the first time only; later calls find the file."""
    folder = Path(folder) if folder is not None else cache_dir()
    if isinstance(image, np.ndarray):
        data, suffix = np.ascontiguousarray(image).tobytes() + str(image.shape).encode(), ".png"
    else:
        data, suffix = Path(image).read_bytes(), Path(image).suffix.lower()
    name = f"{stem}-{_content_hash(data)}"
    ktx = folder / f"{name}.ktx"
    with _LOCK:
        if not ktx.is_file():
            _convert(image, suffix, ktx)
    return EnvironmentMap(name, ktx)


def _convert(image: Path | np.ndarray, suffix: str, ktx: Path) -> None:
    import cv2
    import sapien

    ktx.parent.mkdir(parents=True, exist_ok=True)
    tmp = ktx.with_name(f".{ktx.stem}.{os.getpid()}")
    src = Path(image) if not isinstance(image, np.ndarray) else tmp.with_suffix(suffix)
    if isinstance(image, np.ndarray):
        cv2.imwrite(str(src), cv2.cvtColor(image, cv2.COLOR_RGB2BGR))
    try:
        sapien.render.RenderCubemap(str(src)).export(str(tmp.with_suffix(".ktx")))
        os.replace(tmp.with_suffix(".ktx"), ktx)  # whole or not at all: another process may be reading it
    finally:
        if isinstance(image, np.ndarray):
            src.unlink(missing_ok=True)


def black_map() -> EnvironmentMap:
    """A black cubemap: what "no map" is once a map was set (SAPIEN cannot unset one; with none, it binds a
    black cubemap itself, so the light is the same)."""
    return ktx_for(np.zeros((64, 128, 3), np.uint8), "black")  # smaller crashes SAPIEN (mips of 4 x 4 faces)


def environment_maps(folder: Path | None = None) -> tuple[EnvironmentMap, ...]:
    """opdsynth's own maps (folder None) or those of a user folder, sorted by name, as cached KTX files."""
    if folder is None:
        return tuple(ktx_for(latlong(kind), kind) for kind in KINDS)
    folder = Path(folder)
    if not folder.is_dir():
        raise ValueError(f"--envmaps {folder}: not a folder")
    maps = []
    for path in sorted(folder.iterdir()):
        if path.suffix.lower() == ".ktx":
            maps.append(EnvironmentMap(f"{path.stem}-{_content_hash(path.read_bytes())}", path))
        elif path.suffix.lower() in IMAGE_SUFFIXES:
            maps.append(ktx_for(path, path.stem))
    if not maps:
        raise ValueError(
            f"--envmaps {folder}: no .ktx cubemaps or lat-long images ({', '.join(IMAGE_SUFFIXES)}) there"
        )
    return tuple(maps)


# ---- the BRDF table ----------------------------------------------------------------------------------------


def _hammersley(n: int) -> np.ndarray:
    i = np.arange(n, dtype=np.uint32)
    bits = i.copy()
    bits = ((bits << 16) | (bits >> 16)) & 0xFFFFFFFF
    bits = ((bits & 0x55555555) << 1) | ((bits & 0xAAAAAAAA) >> 1)
    bits = ((bits & 0x33333333) << 2) | ((bits & 0xCCCCCCCC) >> 2)
    bits = ((bits & 0x0F0F0F0F) << 4) | ((bits & 0xF0F0F0F0) >> 4)
    bits = ((bits & 0x00FF00FF) << 8) | ((bits & 0xFF00FF00) >> 8)
    return np.stack([i / n, bits.astype(np.float64) / 2.0**32], axis=1)


@lru_cache(maxsize=2)
def brdf_lut(size: int = 64, samples: int = 1024) -> np.ndarray:
    """The split-sum table (Karis 2013), size x size x 4 float32: row = N.V, column = roughness (texel
    centres), channels (A, B, 0, 1), so that specular = prefiltered env x (F0 A + B), as SAPIEN's
    deferred.frag reads it (`texture(samplerBRDFLUT, vec2(roughness, dotNV)).xy`)."""
    xi = _hammersley(samples)
    n_dot_v = (np.arange(size) + 0.5) / size
    v = np.stack([np.sqrt(1 - n_dot_v**2), np.zeros(size), n_dot_v], axis=1)  # normal = +z
    out = np.zeros((size, size, 4), np.float32)
    out[..., 3] = 1.0
    for j in range(size):
        r = (j + 0.5) / size
        a = r * r
        phi = 2 * math.pi * xi[:, 0]
        cos_t = np.sqrt((1 - xi[:, 1]) / (1 + (a * a - 1) * xi[:, 1]))
        sin_t = np.sqrt(1 - cos_t**2)
        h = np.stack([sin_t * np.cos(phi), sin_t * np.sin(phi), cos_t], axis=1)  # samples x 3
        v_dot_h = v @ h.T  # size (N.V) x samples
        l_z = 2 * v_dot_h * h[None, :, 2] - v[:, None, 2]  # N.L
        k = a / 2  # Smith-Schlick for image-based light
        g = (l_z / (l_z * (1 - k) + k)) * (n_dot_v / (n_dot_v * (1 - k) + k))[:, None]
        vdh = np.maximum(v_dot_h, 0.0)
        g_vis = np.where(l_z > 0, g * vdh / (h[None, :, 2] * n_dot_v[:, None]), 0.0)
        fc = (1 - vdh) ** 5
        out[:, j, 0] = ((1 - fc) * g_vis).mean(axis=1)
        out[:, j, 1] = (fc * g_vis).mean(axis=1)
    return out
