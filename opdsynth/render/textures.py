"""Procedural base-colour textures for rooms and recoloured links: wood, tiles, paint, carpet, brushed metal.

A `TextureSpec` names one texture (kind, palette colour, pattern number, size); `texture_image` draws it in numpy
from the spec alone (the pattern's own Generator), tiling seamlessly (periodic noise from
assets/procedural/textures.py, whose wood, paint and metal it reuses); `texture_file` keeps it as a PNG under the
cache folder (`OPDSYNTH_CACHE`, beside the environment maps: render/envmaps.py), named by the spec, made the first
time only. Colours come from small palettes (assets/procedural/looks.py's woods, paints and metals, and a few
tiles and carpets) and patterns from `PATTERNS` numbers, so the cache holds at most a few hundred files and a
renderer loads each texture once per process.
"""

from __future__ import annotations

import os
import threading
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from opdsynth.assets.procedural import textures as tx
from opdsynth.assets.procedural.looks import METALS, PAINTS, WOODS
from opdsynth.render.envmaps import cache_dir as _envmap_cache_dir
from opdsynth.render.seeds import object_rng

PATTERNS = 4  # pattern numbers per kind and colour
TILES = {  # (tile, grout)
    "white": ((0.9, 0.9, 0.88), (0.62, 0.6, 0.57)),
    "cream": ((0.86, 0.8, 0.68), (0.55, 0.52, 0.47)),
    "grey": ((0.58, 0.58, 0.57), (0.32, 0.32, 0.31)),
    "terracotta": ((0.68, 0.36, 0.24), (0.5, 0.45, 0.4)),
    "slate": ((0.3, 0.32, 0.34), (0.55, 0.55, 0.53)),
    "sage": ((0.6, 0.66, 0.58), (0.82, 0.82, 0.8)),
}
CARPETS = {
    "beige": (0.66, 0.6, 0.5),
    "grey": (0.45, 0.45, 0.46),
    "blue": (0.25, 0.3, 0.42),
    "red": (0.5, 0.2, 0.18),
    "green": (0.32, 0.4, 0.3),
    "charcoal": (0.2, 0.2, 0.21),
}
WALL_PAINTS = {
    **PAINTS,
    "warm_white": (0.93, 0.9, 0.84),
    "beige": (0.84, 0.78, 0.66),
    "pale_blue": (0.74, 0.8, 0.86),
    "pale_green": (0.78, 0.84, 0.74),
    "peach": (0.9, 0.76, 0.64),
    "light_grey": (0.78, 0.78, 0.77),
}
PALETTES = {"wood": WOODS, "tiles": TILES, "paint": WALL_PAINTS, "carpet": CARPETS, "metal": METALS}
KINDS = tuple(PALETTES)


@dataclass(frozen=True)
class TextureSpec:
    kind: str  # one of KINDS
    color: str  # a key of PALETTES[kind]
    pattern: int  # 0 .. PATTERNS - 1
    size_px: int = 256

    def __post_init__(self) -> None:
        if self.kind not in PALETTES:
            raise ValueError(f"texture kind {self.kind!r}: expected one of {', '.join(KINDS)}")
        if self.color not in PALETTES[self.kind]:
            raise ValueError(
                f"{self.kind} colour {self.color!r}: expected one of {', '.join(sorted(PALETTES[self.kind]))}"
            )
        if not 0 <= self.pattern < PATTERNS or self.size_px not in (64, 128, 256, 512):
            raise ValueError(
                f"texture {self.kind}/{self.color}: pattern {self.pattern} (expected 0..{PATTERNS - 1}), size "
                f"{self.size_px} px (expected 64, 128, 256 or 512)"
            )

    @property
    def name(self) -> str:
        return f"{self.kind}-{self.color}-{self.pattern}-{self.size_px}"


def draw_texture(rng: np.random.Generator, kinds: tuple[str, ...], size_px: int = 256) -> TextureSpec:
    """A texture of one of `kinds`, each kind, colour and pattern as likely."""
    kind = kinds[int(rng.integers(len(kinds)))]
    colors = sorted(PALETTES[kind])
    return TextureSpec(kind, colors[int(rng.integers(len(colors)))], int(rng.integers(PATTERNS)), size_px)


# ---- drawing -------------------------------------------------------------------------------------------------


def _planks(rng: np.random.Generator, light, dark, n: int) -> np.ndarray:
    """Floorboards: rows of wood grain along u, each board its own tone, seams between rows and staggered
    butt joints; rows and boards are whole divisions of the tile so that it repeats."""
    rows = 4
    grain = tx.wood(rng, light, dark, n).astype(np.float64) / 255.0
    v = np.arange(n)
    row = v * rows // n
    shade = 1.0 + rng.uniform(-0.12, 0.12, (rows, 2))  # two boards a row
    offset = rng.integers(0, n, rows)
    u = np.arange(n)
    board = ((u[None, :] + offset[row][:, None]) % n) * 2 // n  # 0 or 1
    img = grain * shade[row[:, None], board][..., None]
    seam_v = (v % (n // rows) == 0)[:, None]
    seam_u = ((u[None, :] + offset[row][:, None]) % (n // 2)) == 0
    return np.where((seam_v | seam_u)[..., None], img * 0.55, img)


def _tiles(rng: np.random.Generator, tile_rgb, grout_rgb, n: int) -> np.ndarray:
    """Square tiles, 4 x 4 a texture, each a slightly different tone with a little mottling, and grout."""
    count, grout_px = 4, max(1, n // 96)
    cell = np.arange(n) * count // n
    tone = 1.0 + rng.uniform(-0.06, 0.06, (count, count))
    mottle = 0.04 * tx.periodic_noise(rng, n, 0.05, 0.05)
    img = np.asarray(tile_rgb)[None, None, :] * (tone[cell[:, None], cell[None, :]] + mottle)[..., None]
    edge = np.arange(n) % (n // count) < grout_px
    return np.where((edge[:, None] | edge[None, :])[..., None], np.asarray(grout_rgb)[None, None, :], img)


def _carpet(rng: np.random.Generator, rgb, n: int) -> np.ndarray:
    """Pile: strong fine noise over a soft large mottle."""
    fine = tx.periodic_noise(rng, n, 0.45, 0.45)
    soft = tx.periodic_noise(rng, n, 0.03, 0.03)
    return np.asarray(rgb)[None, None, :] * (1.0 + 0.16 * fine + 0.07 * soft)[..., None]


def texture_image(spec: TextureSpec) -> np.ndarray:
    """size x size x 3 uint8 sRGB, a pure function of the spec."""
    rng = object_rng(spec.pattern, spec.size_px, f"texture:{spec.kind}:{spec.color}")
    color, n = PALETTES[spec.kind][spec.color], spec.size_px
    if spec.kind == "wood":
        return tx._to_uint8(_planks(rng, *color, n))
    if spec.kind == "tiles":
        return tx._to_uint8(_tiles(rng, *color, n))
    if spec.kind == "carpet":
        return tx._to_uint8(_carpet(rng, color, n))
    if spec.kind == "metal":
        return tx.brushed_metal(rng, color, n)
    return tx.painted(rng, color, amount=0.05, size=n)


def mean_rgb(spec: TextureSpec) -> tuple[float, float, float]:
    """The texture's average colour in [0, 1] (what an image record names as the link's colour)."""
    return tx.mean_rgb(texture_image(spec))


# ---- the cache -----------------------------------------------------------------------------------------------

_LOCK = threading.Lock()


def cache_dir() -> Path:
    return _envmap_cache_dir().parent / "textures"


def texture_file(spec: TextureSpec, folder: Path | None = None) -> Path:
    """The texture as a PNG in the cache, drawn and written the first time only (whole or not at all)."""
    folder = Path(folder) if folder is not None else cache_dir()
    path = folder / f"{spec.name}.png"
    with _LOCK:
        if not path.is_file():
            folder.mkdir(parents=True, exist_ok=True)
            tmp = path.with_name(f".{path.stem}.{os.getpid()}.png")
            tx.write_png(texture_image(spec), tmp)
            os.replace(tmp, path)  # another process may be reading it
    return path


def texture_record(spec: TextureSpec) -> dict:
    return {"kind": spec.kind, "color": spec.color, "pattern": spec.pattern, "size_px": spec.size_px}
