"""Colour schemes: which materials a builder paints its body, fronts and handles with.

A ``Look`` is drawn per object from a few plausible families (wood furniture, painted furniture,
white or stainless appliances, plastic), each with its own procedural texture, so that objects of
one category differ in appearance as well as in shape.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from opdsynth.assets.procedural import textures as tx
from opdsynth.assets.procedural.mesh import Material
from opdsynth.assets.procedural.spec import ObjectBuilder

WOODS = {  # (light, dark) grain colours
    "oak": ((0.78, 0.62, 0.42), (0.55, 0.38, 0.22)),
    "walnut": ((0.50, 0.34, 0.22), (0.28, 0.17, 0.10)),
    "birch": ((0.90, 0.80, 0.64), (0.74, 0.60, 0.43)),
    "cherry": ((0.66, 0.36, 0.22), (0.42, 0.20, 0.12)),
    "ash_grey": ((0.62, 0.60, 0.56), (0.42, 0.40, 0.37)),
}
PAINTS = {
    "white": (0.92, 0.92, 0.90),
    "cream": (0.90, 0.86, 0.76),
    "grey": (0.55, 0.57, 0.58),
    "black": (0.12, 0.12, 0.13),
    "navy": (0.16, 0.22, 0.36),
    "sage": (0.55, 0.62, 0.52),
    "red": (0.62, 0.14, 0.12),
    "teal": (0.13, 0.45, 0.47),
}
METALS = {
    "steel": (0.72, 0.73, 0.74),
    "dark_steel": (0.36, 0.37, 0.39),
    "brass": (0.74, 0.60, 0.32),
}


@dataclass(frozen=True)
class Look:
    body: Material  # carcass / shell
    front: Material  # doors, drawer fronts, lids
    inner: Material  # drawer boxes, inside panels, shelves
    handle: Material
    glass: Material
    dark: Material  # displays, rubber, wheels
    accent: Material  # knobs, buttons, trays


def _wood(b: ObjectBuilder, key: str, name: str) -> Material:
    light, dark = WOODS[name]
    return b.textured(key, tx.wood(b.rng, light, dark), ks=0.05, ns=20.0)


def _paint(b: ObjectBuilder, key: str, rgb) -> Material:
    return b.textured(key, tx.painted(b.rng, rgb), ks=0.1, ns=40.0)


def _metal(b: ObjectBuilder, key: str, rgb) -> Material:
    return b.textured(key, tx.brushed_metal(b.rng, rgb), ks=0.5, ns=80.0)


def _pick(rng: np.random.Generator, options):
    keys = sorted(options)
    return keys[int(rng.integers(len(keys)))]


def _common(b: ObjectBuilder) -> tuple[Material, Material, Material]:
    glass = Material("glass", (0.16, 0.2, 0.24), ks=0.8, ns=120.0)
    dark = Material("dark", (0.06, 0.06, 0.07), ks=0.2, ns=40.0)
    metal = _metal(b, "handle_metal", METALS[_pick(b.rng, METALS)])
    return glass, dark, metal


def furniture_look(b: ObjectBuilder) -> Look:
    """Wood or painted carcass; fronts in the same or a contrasting finish; metal or dark handles."""
    glass, dark, metal = _common(b)
    if b.rng.random() < 0.6:
        body = _wood(b, "body_wood", _pick(b.rng, WOODS))
    else:
        body = _paint(b, "body_paint", PAINTS[_pick(b.rng, PAINTS)])
    r = b.rng.random()
    if r < 0.5:
        front = body
    elif r < 0.8:
        front = _paint(b, "front_paint", PAINTS[_pick(b.rng, PAINTS)])
    else:
        front = _wood(b, "front_wood", _pick(b.rng, WOODS))
    inner = _wood(b, "inner_wood", "birch") if b.rng.random() < 0.5 else body
    handle = metal if b.rng.random() < 0.7 else dark
    return Look(body, front, inner, handle, glass, dark, metal)


def appliance_look(b: ObjectBuilder) -> Look:
    """White enamel, stainless or black appliance with a darker inside."""
    glass, dark, metal = _common(b)
    r = b.rng.random()
    if r < 0.45:
        body = _paint(b, "enamel", PAINTS["white"])
    elif r < 0.8:
        body = _metal(b, "stainless", METALS["steel"])
    else:
        body = _paint(b, "black_enamel", (0.16, 0.16, 0.17))
    front = body if b.rng.random() < 0.75 else _metal(b, "front_metal", METALS["steel"])
    inner = _paint(b, "cavity", (0.30, 0.31, 0.32) if b.rng.random() < 0.5 else (0.85, 0.86, 0.86))
    accent = _paint(b, "knob_plastic", (0.2, 0.2, 0.21) if b.rng.random() < 0.6 else (0.8, 0.8, 0.8))
    return Look(body, front, inner, metal, glass, dark, accent)


def plastic_look(b: ObjectBuilder) -> Look:
    """A coloured plastic or metal shell (trash cans, suitcases, boxes)."""
    glass, dark, metal = _common(b)
    r = b.rng.random()
    if r < 0.55:
        body = _paint(
            b,
            "shell",
            PAINTS[_pick(b.rng, PAINTS)],
        )
    elif r < 0.8:
        body = _metal(b, "shell_metal", METALS["steel"] if b.rng.random() < 0.6 else METALS["dark_steel"])
    else:
        body = _wood(b, "shell_wood", _pick(b.rng, WOODS))
    front = body if b.rng.random() < 0.7 else _paint(b, "lid_paint", PAINTS[_pick(b.rng, PAINTS)])
    inner = _paint(b, "inside", (0.25, 0.25, 0.26))
    return Look(body, front, inner, metal if b.rng.random() < 0.5 else dark, glass, dark, metal)
