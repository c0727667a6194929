"""opdsynth's own objects without openable parts, for scenes to place as distractors: tables, chairs, open
shelves and boxes, each a few boxes (no joint, nothing to annotate).

Frame: the object frame of the scenes (z up, front towards -x, metres, at scale 1), the footprint centred on the
origin and the lowest point at z = 0, so that a scene places them exactly like its articulated objects. Sizes are
drawn from DISTRACTOR_SIZES_M (common furniture sizes: a dining table is 0.72-0.76 m tall, a chair seat
0.43-0.48 m, a bookcase 0.8-2.0 m). `make_distractor(kind, rng)` is pure: the same generator state gives the same
boxes.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

Vec3 = tuple[float, float, float]

# (depth along x, width along y, height) ranges in metres, each drawn uniformly
DISTRACTOR_SIZES_M: dict[str, tuple[tuple[float, float], tuple[float, float], tuple[float, float]]] = {
    "table": ((0.6, 0.9), (0.8, 1.6), (0.70, 0.78)),
    "chair": ((0.42, 0.52), (0.42, 0.50), (0.80, 0.95)),
    "shelf": ((0.28, 0.40), (0.6, 1.0), (0.8, 1.9)),
    "box": ((0.25, 0.60), (0.25, 0.60), (0.20, 0.55)),
}
DISTRACTOR_KINDS = tuple(DISTRACTOR_SIZES_M)
INTERIOR_KINDS = ("table", "chair", "box")  # those that also stand free in a room, not only against a wall


@dataclass(frozen=True)
class BoxPiece:
    name: str
    lo_obj: Vec3
    hi_obj: Vec3
    color_rgb: Vec3


def _v(x, y, z) -> Vec3:
    return (float(x), float(y), float(z))


def _colour(rng: np.random.Generator, lo: float, hi: float) -> Vec3:
    base = rng.uniform(lo, hi)
    return _v(*np.clip(base + rng.uniform(-0.1, 0.1, 3), 0.0, 1.0))


def _legs(dx: float, dy: float, height: float, leg: float, colour: Vec3) -> list[BoxPiece]:
    out = []
    for sx in (-1, 1):
        for sy in (-1, 1):
            x, y = sx * (dx / 2 - leg / 2), sy * (dy / 2 - leg / 2)
            out.append(BoxPiece(f"leg{len(out)}", _v(x - leg / 2, y - leg / 2, 0), _v(x + leg / 2, y + leg / 2, height), colour))  # fmt: skip
    return out


def _table(rng, dx, dy, h) -> list[BoxPiece]:
    top, leg = float(rng.uniform(0.025, 0.05)), float(rng.uniform(0.04, 0.07))
    wood = _colour(rng, 0.3, 0.7)
    legs = _legs(dx - 0.04, dy - 0.04, h - top, leg, wood)
    return [BoxPiece("top", _v(-dx / 2, -dy / 2, h - top), _v(dx / 2, dy / 2, h), wood), *legs]


def _chair(rng, dx, dy, h) -> list[BoxPiece]:
    seat_z, seat_t, leg = float(rng.uniform(0.43, 0.48)), 0.04, float(rng.uniform(0.03, 0.045))
    back_t = float(rng.uniform(0.03, 0.05))
    colour = _colour(rng, 0.2, 0.8)
    pieces = [BoxPiece("seat", _v(-dx / 2, -dy / 2, seat_z - seat_t), _v(dx / 2, dy / 2, seat_z), colour)]
    pieces += _legs(dx, dy, seat_z - seat_t, leg, colour)
    # the back at +x: the chair faces -x, like every object of a scene
    pieces.append(BoxPiece("back", _v(dx / 2 - back_t, -dy / 2, seat_z), _v(dx / 2, dy / 2, h), colour))
    return pieces


def _shelf(rng, dx, dy, h) -> list[BoxPiece]:
    t = float(rng.uniform(0.015, 0.03))
    colour = _colour(rng, 0.35, 0.85)
    pieces = [
        BoxPiece("side0", _v(-dx / 2, -dy / 2, 0), _v(dx / 2, -dy / 2 + t, h), colour),
        BoxPiece("side1", _v(-dx / 2, dy / 2 - t, 0), _v(dx / 2, dy / 2, h), colour),
        BoxPiece("back", _v(dx / 2 - t, -dy / 2 + t, 0), _v(dx / 2, dy / 2 - t, h), colour),
    ]
    boards = max(2, int(round(h / float(rng.uniform(0.3, 0.4)))))
    for i in range(boards + 1):
        z = min(i * (h - t) / boards, h - t)
        pieces.append(
            BoxPiece(f"board{i}", _v(-dx / 2, -dy / 2 + t, z), _v(dx / 2 - t, dy / 2 - t, z + t), colour)
        )
    return pieces


def _box(rng, dx, dy, h) -> list[BoxPiece]:
    colour = _colour(rng, 0.35, 0.75)
    return [BoxPiece("body", _v(-dx / 2, -dy / 2, 0), _v(dx / 2, dy / 2, h), colour)]


_MAKERS: dict[str, Callable[..., list[BoxPiece]]] = {
    "table": _table,
    "chair": _chair,
    "shelf": _shelf,
    "box": _box,
}


def make_distractor(kind: str, rng: np.random.Generator) -> tuple[BoxPiece, ...]:
    """The boxes of one `kind` (one of DISTRACTOR_KINDS), sizes drawn from its DISTRACTOR_SIZES_M."""
    if kind not in _MAKERS:
        raise ValueError(f"distractor kind {kind!r}: expected one of {', '.join(DISTRACTOR_KINDS)}")
    dx, dy, h = (float(rng.uniform(*r)) for r in DISTRACTOR_SIZES_M[kind])
    return tuple(_MAKERS[kind](rng, dx, dy, h))


def pieces_box(pieces: tuple[BoxPiece, ...]) -> tuple[Vec3, Vec3]:
    """The box around every piece, object frame."""
    lo = np.min([p.lo_obj for p in pieces], 0)
    hi = np.max([p.hi_obj for p in pieces], 0)
    return _v(*lo), _v(*hi)
