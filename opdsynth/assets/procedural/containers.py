"""Builders of Box, TrashCan and Suitcase: lids hinged at the back top edge (mesh frame, metres)."""

from __future__ import annotations

import numpy as np

from opdsynth.assets.procedural.components import Cell, Names, choice, drawer, panel, pick_handle_style, wheel
from opdsynth.assets.procedural.looks import Look, furniture_look, plastic_look
from opdsynth.assets.procedural.mesh import box, cylinder
from opdsynth.assets.procedural.spec import LinkSpec, ObjectBuilder


def _walls(
    b: ObjectBuilder,
    w: float,
    d: float,
    y0: float,
    y1: float,
    t: float,
    mat,
    names: dict[str, str],
    link: LinkSpec | None = None,
    front_from: float | None = None,
) -> None:
    """Four walls around x in [-w/2, w/2], z in [-d/2, d/2], between heights y0 and y1."""
    link = link or b.body
    panel(b, link, names["side"], (-w / 2, y0, -d / 2), (-w / 2 + t, y1, d / 2), mat)
    panel(b, link, names["side"], (w / 2 - t, y0, -d / 2), (w / 2, y1, d / 2), mat)
    panel(b, link, names["back"], (-w / 2 + t, y0, -d / 2), (w / 2 - t, y1, -d / 2 + t), mat)
    fy0 = y0 if front_from is None else front_from
    panel(b, link, names["front"], (-w / 2 + t, fy0, d / 2 - t), (w / 2 - t, y1, d / 2), mat)


def _lid(
    b: ObjectBuilder,
    w: float,
    d: float,
    h: float,
    names: Names,
    look: Look,
    skirt: float,
    travel: tuple[float, float],
) -> LinkSpec:
    """A lid on top of a w x d opening at height h, hinged along its back edge about -x (so that it
    lifts up and back for increasing value). With a skirt, the lid wraps the walls' outside and the
    hinge sits at the skirt's lower back edge, so the skirt swings away from the back wall."""
    tl = float(b.rng.uniform(0.008, 0.02))
    ts = 0.006 if skirt > 0 else 0.0
    origin = (0.0, h - skirt, -d / 2 - ts)
    lower, upper = b.limits(float(b.rng.uniform(*travel)))
    ln = b.link("hinge", names.sem_label, names.joint_name, (-1, 0, 0), origin, lower, upper, "lid")
    b.part(ln, names.surface, [box((-w / 2 - ts, h, -d / 2 - ts), (w / 2 + ts, h + tl, d / 2 + ts), look.front)])
    if skirt > 0:
        prims = [
            box((-w / 2 - ts, h - skirt, -d / 2 - ts), (-w / 2, h, d / 2 + ts), look.front),
            box((w / 2, h - skirt, -d / 2 - ts), (w / 2 + ts, h, d / 2 + ts), look.front),
            box((-w / 2, h - skirt, -d / 2 - ts), (w / 2, h, -d / 2), look.front),
            box((-w / 2, h - skirt, d / 2), (w / 2, h, d / 2 + ts), look.front),
        ]
        b.part(ln, names.surface, prims)
    return ln


def _bail(b: ObjectBuilder, pivot, along: int, width: float, drop: float, axis, look: Look) -> LinkSpec:
    """A fold-down carry handle hanging from a pivot line (along x or z): 'hinge handle'.

    The arms hang down by ``drop`` in front of the wall they are mounted on; turning about ``axis``
    swings the grip away from that wall. 'handle' is in neither Box's nor Suitcase's table.
    """
    a = 0.012
    ln = b.link("hinge", "rotation_handle", "handle", axis, pivot, 0.0, float(b.rng.uniform(1.0, 1.5)))
    p = np.asarray(pivot, dtype=float)
    prims = []
    for s in (-1, 1):
        c = p.copy()
        c[along] += s * (width / 2 - a / 2)
        prims.append(
            box((c[0] - a / 2, c[1] - drop, c[2] - a / 2), (c[0] + a / 2, c[1] + a / 2, c[2] + a / 2), look.handle)
        )
    lo, hi = p - a / 2, p + a / 2
    lo[1], hi[1] = p[1] - drop - a, p[1] - drop
    lo[along], hi[along] = p[along] - width / 2, p[along] + width / 2
    prims.append(box(lo, hi, look.handle))
    b.part(ln, "handle", prims)
    return ln


def box_object(b: ObjectBuilder) -> None:
    """An open box with a top lid hinged at the back; sometimes a drawer below; side handles."""
    rng = b.rng
    b.body.sem_label, b.body.name = "box_body", choice(rng, ["box_body", "frame"])
    look = furniture_look(b) if rng.random() < 0.5 else plastic_look(b)
    has_drawer = rng.random() < 0.3
    w, d = float(rng.uniform(0.3, 0.8)), float(rng.uniform(0.25, 0.6))
    h = float(rng.uniform(0.25, 0.45) if has_drawer else rng.uniform(0.12, 0.4))
    t = float(rng.uniform(0.008, 0.02))
    names = {"side": "vertical_side_panel", "back": "back_panel", "front": "vertical_front_panel"}
    # with a drawer the bottom runs to the front edge, under the drawer front
    bz1 = d / 2 if has_drawer else d / 2 - t
    panel(b, b.body, "bottom_panel", (-w / 2 + t, 0, -d / 2 + t), (w / 2 - t, t, bz1), look.inner)
    ys = t + (h - t) * float(rng.uniform(0.3, 0.45)) if has_drawer else None
    _walls(b, w, d, 0.0, h, t, look.body, names, front_from=None if ys is None else ys + t)
    if ys is not None:
        panel(b, b.body, "shelf", (-w / 2 + t, ys, -d / 2 + t), (w / 2 - t, ys + t, d / 2), look.inner)
        cell = Cell(-w / 2 + t, w / 2 - t, t, ys, d / 2, -d / 2 + t)
        drawer(b, cell, look, Names("drawer", "drawer", "drawer_front"), choice(rng, ["knob", "pull", "bar"]))
    skirt = float(rng.uniform(0.02, 0.25 * h)) if rng.random() < 0.4 else 0.0
    # three spellings the relabeller must resolve: by joint name, by semantics label, by part name
    lid_names = choice(
        rng,
        [
            Names("rotation_lid", "countertop", "countertop"),
            Names("rotation_lid", "lid", "lid_surface"),
            Names("lid", "other_leaf", "lid_surface"),
        ],
    )
    _lid(b, w, d, h, lid_names, look, skirt, (1.5, 2.6))
    y_pivot = (h - skirt) * 0.75
    drop = min(0.05, 0.35 * (h - skirt))
    width = min(0.12, 0.5 * d)
    for s in (-1, 1):
        pivot = (s * (w / 2 + 0.002 + 0.006), y_pivot, 0.0)
        _bail(b, pivot, 2, width, drop, (0, 0, s), look)


def trash_can(b: ObjectBuilder) -> None:
    """Round or square bin with a lid hinged at the back; a pedal or wheels; sometimes a drawer."""
    rng = b.rng
    b.body.sem_label, b.body.name = "trashcan_body", "container"
    look = plastic_look(b)
    round_ = rng.random() < 0.5
    has_drawer = (not round_) and rng.random() < 0.35
    h = float(rng.uniform(0.4, 0.75))
    t = 0.01
    lid_names = choice(
        rng,
        [
            Names("lid", "cover_lid", "cover"),
            Names("rotation_lid", "lid", "lid_surface"),
            Names("rotation_lid", "cover", "cover"),
            Names("rotation_lid", "frame", "cover_lid"),
        ],
    )
    if round_:
        r = float(rng.uniform(0.14, 0.22))
        half_w = half_d = r
        b.part(
            b.body,
            "container_side",
            [cylinder((0, h / 2, 0), r, h, 1, look.body, segments=32, inner_radius_m=r - t)],
        )
        o, tl = 0.006, float(rng.uniform(0.012, 0.03))
        lower, upper = b.limits(float(rng.uniform(1.4, 2.0)))
        lid = b.link(
            "hinge", lid_names.sem_label, lid_names.joint_name, (-1, 0, 0), (0, h, -r - o), lower, upper, "lid"
        )
        b.part(lid, lid_names.surface, [cylinder((0, h + tl / 2, 0), r + o, tl, 1, look.front, segments=32)])
        b.part(lid, "handle", [box((-0.04, h + tl, r * 0.55), (0.04, h + tl + 0.015, r * 0.7), look.handle)])
    else:
        w, d = float(rng.uniform(0.25, 0.45)), float(rng.uniform(0.25, 0.4))
        half_w, half_d = w / 2, d / 2
        names = {"side": "container_side", "back": "container_side", "front": "container_side"}
        bz1 = d / 2 if has_drawer else d / 2 - t
        panel(b, b.body, "container_bottom", (-w / 2 + t, 0, -d / 2 + t), (w / 2 - t, t, bz1), look.inner)
        ys = h * float(rng.uniform(0.45, 0.65)) if has_drawer else None
        _walls(b, w, d, 0.0, h, t, look.body, names, front_from=None if ys is None else ys + t)
        if ys is not None:  # a pull-out bin at the bottom: 'drawer' is in TrashCan's table
            panel(b, b.body, "shelf", (-w / 2 + t, ys, -d / 2 + t), (w / 2 - t, ys + t, d / 2), look.inner)
            cell = Cell(-w / 2 + t, w / 2 - t, t, ys, d / 2, -d / 2 + t)
            drawer(b, cell, look, Names("drawer", "drawer", "drawer_front"), pick_handle_style(rng, False))
        _lid(b, w, d, h, lid_names, look, 0.0, (1.4, 2.0))
    if not has_drawer and rng.random() < 0.7:  # a foot pedal: 'hinge pedal', not openable
        pw = min(0.12, 0.5 * half_w * 2)
        zf = half_d
        ln = b.link("hinge", "pedal", "pedal", (1, 0, 0), (0, 0.0275, zf), 0.0, float(rng.uniform(0.15, 0.3)))
        b.part(ln, "pedal", [box((-pw / 2, 0.02, zf), (pw / 2, 0.035, zf + 0.07), look.dark)])
    else:  # two wheels outside the sides at the back
        rw = float(rng.uniform(0.04, 0.06))
        for s in (-1, 1):
            wheel(b, (s * (half_w + 0.012), rw, -half_d + rw), rw, 0.02, 0, look)


def suitcase(b: ObjectBuilder) -> None:
    """A suitcase lying on its back: the top shell is the lid, hinged along the back edge."""
    rng = b.rng
    b.body.sem_label, b.body.name = "suitcase_body", "body"
    look = plastic_look(b)
    w, d, h = float(rng.uniform(0.5, 0.8)), float(rng.uniform(0.35, 0.5)), float(rng.uniform(0.18, 0.3))
    t = float(rng.uniform(0.006, 0.012))
    ys = h * float(rng.uniform(0.45, 0.6))
    names = {"side": "shell", "back": "shell", "front": "shell"}
    panel(b, b.body, "shell", (-w / 2, 0, -d / 2), (w / 2, t, d / 2), look.body)
    _walls(b, w, d, t, ys, t, look.body, names)
    lid_names = choice(
        rng,
        [
            Names("rotation_lid", "lid", "shell"),
            Names("lid", "lid", "lid_surface"),
            Names("lid", "other_leaf", "shell"),
        ],
    )
    lower, upper = b.limits(float(rng.uniform(1.3, 1.9)))
    lid = b.link(
        "hinge", lid_names.sem_label, lid_names.joint_name, (-1, 0, 0), (0, ys, -d / 2), lower, upper, "lid"
    )
    b.part(lid, lid_names.surface, [box((-w / 2, h - t, -d / 2), (w / 2, h, d / 2), look.front)])
    _walls(
        b,
        w,
        d,
        ys,
        h - t,
        t,
        look.front,
        {"side": lid_names.surface, "back": lid_names.surface, "front": lid_names.surface},
        link=lid,
    )
    # the carry handle on the front wall, hanging below the seam
    drop = min(0.05, 0.5 * (ys - 0.03))
    _bail(b, (0.0, ys - 0.012, d / 2 + 0.008), 0, min(0.16, 0.4 * w), drop, (-1, 0, 0), look)
    if rng.random() < 0.5:  # wheels at one end
        rw = 0.03
        for s in (-1, 1):
            wheel(b, (-w / 2 - rw - 0.002, rw, s * (d / 2 - rw - 0.01)), rw, 0.02, 2, look)
