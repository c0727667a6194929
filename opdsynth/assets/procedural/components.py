"""Reusable pieces: carcasses, drawers, doors, lids' hardware, knobs, buttons, trays, wheels.

Everything is in the mesh frame (y up, front +z), metres, closed state. The kinematic conventions
(checked by tests/test_procedural.py) are those of the real PartNet-Mobility files:
- drawers and trays slide along +z (out of the front) for increasing joint value;
- a door hinged on its left edge turns about -y, one hinged on its right edge about +y, a drop-down
  door about +x at its bottom edge: all three swing out of the front for increasing value;
- an inset part leaves ``GAP_M`` to the panels around its opening and its front face is flush
  with the body's front plane, so that closed parts never overlap the body.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from opdsynth.assets.procedural.looks import Look
from opdsynth.assets.procedural.mesh import Material, Prim, box, cylinder
from opdsynth.assets.procedural.spec import LinkSpec, ObjectBuilder

GAP_M = 0.003  # clearance between a moving part and the panels around it
SHELL = {"side": "frame", "top": "frame", "bottom": "frame", "back": "frame"}  # a carcass's panels' names


def choice(rng: np.random.Generator, options: list):
    """One of `options`, by one `rng.integers` draw (every builder draws its choices this way)."""
    return options[int(rng.integers(len(options)))]


@dataclass(frozen=True)
class Cell:
    """A front opening: x/y extents between the surrounding panels, and the cavity's depth."""

    x0: float
    x1: float
    y0: float
    y1: float
    z_front: float  # the body's front plane
    z_back: float  # the inner face of the back panel

    @property
    def cx(self) -> float:
        return (self.x0 + self.x1) / 2

    @property
    def cy(self) -> float:
        return (self.y0 + self.y1) / 2


@dataclass(frozen=True)
class Names:
    """Raw PartNet-Mobility labels of one moving link."""

    sem_label: str  # semantics.txt, e.g. rotation_door
    joint_name: str  # mobility_v2 'name', e.g. cabinet_door
    surface: str  # the main part's name, e.g. cabinet_door_surface


def panel(b: ObjectBuilder, link: LinkSpec, name: str, lo, hi, mat: Material) -> None:
    b.part(link, name, [box(lo, hi, mat)])


def split(lo: float, hi: float, weights: list[float], divider_m: float) -> list[tuple[float, float]]:
    """Split [lo, hi] into len(weights) intervals separated by dividers of thickness ``divider_m``."""
    free = hi - lo - divider_m * (len(weights) - 1)
    total = float(sum(weights))
    out, at = [], lo
    for w in weights:
        size = free * w / total
        out.append((at, at + size))
        at += size + divider_m
    return out


def carcass(
    b: ObjectBuilder,
    w: float,
    h: float,
    d: float,
    t: float,
    y0: float,
    mat: Material,
    names: dict[str, str],
    xc: float = 0.0,
) -> Cell:
    """Open-front box of panels centred on x = ``xc``, z = 0 (sides full height and depth), standing
    on y = ``y0``; returns the whole front opening."""
    x0, x1, z0, z1 = xc - w / 2, xc + w / 2, -d / 2, d / 2
    tb = min(t, 0.012)
    panel(b, b.body, names.get("side", "vertical_side_panel"), (x0, y0, z0), (x0 + t, y0 + h, z1), mat)
    panel(b, b.body, names.get("side", "vertical_side_panel"), (x1 - t, y0, z0), (x1, y0 + h, z1), mat)
    panel(b, b.body, names.get("top", "top_panel"), (x0 + t, y0 + h - t, z0), (x1 - t, y0 + h, z1), mat)
    panel(b, b.body, names.get("bottom", "bottom_panel"), (x0 + t, y0, z0), (x1 - t, y0 + t, z1), mat)
    panel(b, b.body, names.get("back", "back_panel"), (x0 + t, y0 + t, z0), (x1 - t, y0 + h - t, z0 + tb), mat)
    return Cell(x0 + t, x1 - t, y0 + t, y0 + h - t, z1, z0 + tb)


def handle_prims(
    style: str, x: float, y: float, z_face: float, along: int, length: float, mat: Material
) -> list[Prim]:
    """A handle on a front face at ``z_face``: 'bar' (posts and a grip), 'round' (cylinder grip),
    'knob', or 'pull' (a thin strip); ``along`` is the grip's axis (0 x, 1 y)."""
    g = 0.014  # grip cross-section
    stand = 0.025  # how far the grip stands off the face
    if style == "knob":
        r = 0.016
        return [cylinder((x, y, z_face + 0.0125), r, 0.025, 2, mat, segments=16)]
    if style == "pull":
        lo, hi = np.array([x, y, z_face]), np.array([x, y, z_face + 0.012])
        lo[along] -= length / 2
        hi[along] += length / 2
        lo[1 - along] -= 0.006
        hi[1 - along] += 0.006
        return [box(lo, hi, mat)]
    prims = []
    for end in (-1, 1):  # two posts
        c = np.array([x, y])
        c[along] += end * (length / 2 - g / 2)
        prims.append(box((c[0] - g / 2, c[1] - g / 2, z_face), (c[0] + g / 2, c[1] + g / 2, z_face + stand), mat))
    centre = np.array([x, y, z_face + stand + g / 2])
    if style == "round":
        prims.append(cylinder(centre, g * 0.6, length, along, mat, segments=12))
    else:
        lo, hi = centre - g / 2, centre + g / 2
        lo[along], hi[along] = centre[along] - length / 2, centre[along] + length / 2
        prims.append(box(lo, hi, mat))
    return prims


def pick_handle_style(rng: np.random.Generator, allow_knob: bool = True) -> str:
    styles = ["bar", "round", "pull"] + (["knob"] if allow_knob else [])
    return styles[int(rng.integers(len(styles)))]


def drawer(
    b: ObjectBuilder, cell: Cell, look: Look, names: Names, handle_style: str, parent: LinkSpec | None = None
) -> LinkSpec:
    """An inset drawer filling ``cell``: front, two sides, back, bottom and a handle."""
    g, tf, ts = GAP_M, 0.018, 0.012
    zf = cell.z_front
    depth = (zf - tf - cell.z_back - 0.01) * float(b.rng.uniform(0.8, 1.0))
    travel = depth * float(b.rng.uniform(0.55, 0.85))
    lower, upper = b.limits(travel)
    origin = (cell.cx, cell.cy, zf)
    ln = b.link("slider", names.sem_label, names.joint_name, (0, 0, 1), origin, lower, upper, "drawer", parent)
    x0, x1, y0, y1 = cell.x0 + g, cell.x1 - g, cell.y0 + g, cell.y1 - g
    b.part(ln, "drawer_front", [box((x0, y0, zf - tf), (x1, y1, zf), look.front)])
    m = 0.008  # the box is a little narrower than the front
    bz0, bz1 = zf - tf - depth, zf - tf
    by0, by1 = y0 + m, y0 + m + (y1 - y0 - 2 * m) * 0.8
    b.part(ln, "drawer_side", [box((x0 + m, by0, bz0), (x0 + m + ts, by1, bz1), look.inner)])
    b.part(ln, "drawer_side", [box((x1 - m - ts, by0, bz0), (x1 - m, by1, bz1), look.inner)])
    b.part(ln, "drawer_back", [box((x0 + m + ts, by0, bz0), (x1 - m - ts, by1, bz0 + ts), look.inner)])
    b.part(ln, "drawer_bottom", [box((x0 + m + ts, by0, bz0 + ts), (x1 - m - ts, by0 + ts, bz1), look.inner)])
    length = min(0.6 * (x1 - x0), 0.22)
    hy = cell.cy if (y1 - y0) < 0.3 else y1 - 0.08  # tall drawers: handle near the top
    b.part(ln, "handle", handle_prims(handle_style, cell.cx, hy, zf, 0, length, look.handle))
    return ln


def hinged_door(
    b: ObjectBuilder,
    cell: Cell,
    look: Look,
    names: Names,
    hinge: str,
    thickness: float,
    handle_style: str | None,
    range_rad: tuple[float, float] = (1.4, 2.0),
    overlay: bool = False,
    window: bool = False,
    leaf: bool = True,
    handle_y: float | None = None,
) -> LinkSpec:
    """A door over ``cell`` hinged on its 'left', 'right' or 'bottom' edge (drop-down).

    Inset doors fill the opening with their front face flush at ``z_front`` and turn about their
    front edge; overlay doors cover ``cell`` entirely in front of ``z_front`` and turn about their
    back edge. Either way no point of the door goes behind the front plane inside the body.
    """
    g, td, zf = GAP_M, thickness, cell.z_front
    if overlay:
        x0, x1, y0, y1, z0, z1 = cell.x0, cell.x1, cell.y0, cell.y1, zf + g, zf + g + td
        zh = z0
    else:
        x0, x1, y0, y1, z0, z1 = cell.x0 + g, cell.x1 - g, cell.y0 + g, cell.y1 - g, zf - td, zf
        zh = z1
    axis = {"left": (0, -1, 0), "right": (0, 1, 0), "bottom": (1, 0, 0)}[hinge]
    origin = {
        "left": (x0, (y0 + y1) / 2, zh),
        "right": (x1, (y0 + y1) / 2, zh),
        "bottom": ((x0 + x1) / 2, y0, zh),
    }[hinge]
    travel = float(b.rng.uniform(*range_rad))
    lower, upper = b.limits(travel, leaf)
    ln = b.link("hinge", names.sem_label, names.joint_name, axis, origin, lower, upper, "door")
    b.part(ln, names.surface, [box((x0, y0, z0), (x1, y1, z1), look.front)])
    if window:
        mx, my = 0.18 * (x1 - x0), 0.2 * (y1 - y0)
        if hinge == "bottom":
            lo, hi = (x0 + mx * 0.6, y0 + my * 1.2, z1), (x1 - mx * 0.6, y1 - my * 1.4, z1 + 0.0015)
        else:
            lo, hi = (x0 + mx, y0 + my * 0.7, z1), (x1 - mx, y1 - my * 0.7, z1 + 0.0015)
        b.part(ln, "glass", [box(lo, hi, look.glass)])
    if handle_style is not None:
        hz = z1 + (0.0015 if window else 0.0)
        margin = 0.045 if handle_style != "knob" else 0.035
        if hinge == "bottom":
            length = min(0.7 * (x1 - x0), 0.5)
            prims = handle_prims(handle_style, (x0 + x1) / 2, y1 - margin, hz, 0, length, look.handle)
        else:
            hx = x1 - margin if hinge == "left" else x0 + margin
            hy = (y0 + y1) / 2 if handle_y is None else handle_y
            length = min(0.5 * (y1 - y0), 0.35)
            prims = handle_prims(handle_style, hx, hy, hz, 1, length, look.handle)
        b.part(ln, "handle", prims)
    return ln


def sliding_doors(b: ObjectBuilder, cell: Cell, look: Look, names: Names) -> list[LinkSpec]:
    """Two sliding panels on a front and a back track; each slides across to the other side."""
    g, td, zf, overlap = GAP_M, 0.016, cell.z_front, 0.03
    span = cell.x1 - cell.x0 - 2 * g
    w = span / 2 + overlap / 2
    travel = span - w
    y0, y1 = cell.y0 + g, cell.y1 - g
    out = []
    tracks = [  # (x range, z range, sliding direction)
        ((cell.x0 + g, cell.x0 + g + w), (zf - td, zf), (1, 0, 0)),
        ((cell.x1 - g - w, cell.x1 - g), (zf - 2 * td - g, zf - td - g), (-1, 0, 0)),
    ]
    for (x0, x1), (z0, z1), axis in tracks:
        lower, upper = b.limits(travel)
        origin = ((x0 + x1) / 2, (y0 + y1) / 2, z1)
        ln = b.link("slider", names.sem_label, names.joint_name, axis, origin, lower, upper, "door")
        b.part(ln, names.surface, [box((x0, y0, z0), (x1, y1, z1), look.front)])
        # a flush pull near the outer edge, thinner than the gap so the panels pass each other
        px = x0 + 0.03 if axis[0] > 0 else x1 - 0.03
        lo, hi = (px - 0.006, (y0 + y1) / 2 - 0.08, z1), (px + 0.006, (y0 + y1) / 2 + 0.08, z1 + 0.001)
        b.part(ln, "handle", [box(lo, hi, look.dark)])
        out.append(ln)
    return out


def knob(
    b: ObjectBuilder,
    x: float,
    y: float,
    z_face: float,
    radius: float,
    look: Look,
    parent: LinkSpec | None = None,
) -> LinkSpec:
    """A rotary knob or dial on a front face: 'hinge knob' on a continuous joint, as PartNet-Mobility has them
    (`noLimit: true`); a distractor in every category's table."""
    depth = radius * 0.9
    ln = b.link("hinge", "knob", "knob", (0, 0, 1), (x, y, z_face), 0.0, 0.0, None, parent, continuous=True)
    pointer = box(
        (x - radius * 0.12, y + radius * 0.3, z_face + depth),
        (x + radius * 0.12, y + radius * 0.85, z_face + depth + 0.002),
        look.dark if look.accent.kd_rgb[0] > 0.5 else look.handle,
    )
    b.part(ln, "knob", [cylinder((x, y, z_face + depth / 2), radius, depth, 2, look.accent), pointer])
    return ln


def button(
    b: ObjectBuilder,
    x: float,
    y: float,
    z_face: float,
    w: float,
    h: float,
    look: Look,
    parent: LinkSpec | None = None,
) -> LinkSpec:
    """A push button standing off a face; it slides into the face (-z): 'slider button'."""
    depth = 0.008
    ln = b.link("slider", "button", "button", (0, 0, -1), (x, y, z_face), 0.0, depth * 0.6, None, parent)
    b.part(
        ln, "button", [box((x - w / 2, y - h / 2, z_face), (x + w / 2, y + h / 2, z_face + depth), look.accent)]
    )
    return ln


def tray(
    b: ObjectBuilder,
    x0: float,
    x1: float,
    y: float,
    z0: float,
    z1: float,
    look: Look,
    sem_label: str,
    travel: float,
) -> LinkSpec:
    """A rack or tray inside a cavity sliding out of the front: name 'tray', a distractor."""
    ln = b.link("slider", sem_label, "tray", (0, 0, 1), ((x0 + x1) / 2, y, z1), 0.0, travel, None)
    t, rim = 0.006, 0.02
    prims = [box((x0, y, z0), (x1, y + t, z1), look.accent)]
    for lo, hi in (
        ((x0, y + t, z0), (x0 + t, y + rim, z1)),
        ((x1 - t, y + t, z0), (x1, y + rim, z1)),
        ((x0 + t, y + t, z0), (x1 - t, y + rim, z0 + t)),
        ((x0 + t, y + t, z1 - t), (x1 - t, y + rim, z1)),
    ):
        prims.append(box(lo, hi, look.accent))
    b.part(ln, "tray", prims)
    return ln


def wheel(b: ObjectBuilder, centre, radius: float, width: float, axis: int, look: Look) -> LinkSpec:
    """A caster or luggage wheel spinning about its own axle: 'hinge wheel' on a continuous joint, a distractor."""
    direction = np.zeros(3)
    direction[axis] = 1.0
    ln = b.link("hinge", "wheel", "wheel", direction, centre, 0.0, 0.0, None, continuous=True)
    b.part(ln, "wheel", [cylinder(centre, radius, width, axis, look.dark, segments=16)])
    return ln
