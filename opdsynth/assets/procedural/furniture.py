"""Builders of StorageFurniture and Table (mesh frame, metres, floor at y = 0, closed state)."""

from __future__ import annotations

import numpy as np

from opdsynth.assets.procedural.components import (
    GAP_M,
    Cell,
    Names,
    carcass,
    choice,
    drawer,
    hinged_door,
    panel,
    pick_handle_style,
    sliding_doors,
    split,
    tray,
    wheel,
)
from opdsynth.assets.procedural.looks import Look, furniture_look
from opdsynth.assets.procedural.spec import ObjectBuilder


def _door_names(rng: np.random.Generator) -> Names:
    # 'rotation_door' is not in StorageFurniture's table: the relabeller must use the joint name
    return Names(
        choice(rng, ["rotation_door", "rotation_door", "door"]),
        choice(rng, ["cabinet_door", "door"]),
        "cabinet_door_surface",
    )


def _drawer_names(rng: np.random.Generator) -> Names:
    return Names("drawer", choice(rng, ["drawer", "drawer_box"]), "drawer_front")


def _casters(b: ObjectBuilder, look: Look, x0: float, x1: float, z0: float, z1: float, r: float) -> None:
    """Four caster wheels under the corners of a footprint, touching its underside at y = 2r."""
    for x in (x0 + r + 0.02, x1 - r - 0.02):
        for z in (z0 + r + 0.02, z1 - r - 0.02):
            wheel(b, (x, r, z), r, 0.022, 0, look)


def _base(b: ObjectBuilder, look: Look, w: float, d: float, casters: bool) -> float:
    """Plinth, short legs or casters under a carcass; returns the carcass's bottom height."""
    rng = b.rng
    if casters:
        r = float(rng.uniform(0.025, 0.04))
        _casters(b, look, -w / 2, w / 2, -d / 2, d / 2, r)
        return 2 * r
    if rng.random() < 0.5:  # a plinth: a recessed kick board and three other boards
        h = float(rng.uniform(0.05, 0.1))
        inset = float(rng.uniform(0.01, 0.04))
        t = 0.018
        x0, x1, z0, z1 = -w / 2 + inset, w / 2 - inset, -d / 2 + inset, d / 2 - inset
        panel(b, b.body, "base_side_panel", (x0, 0, z1 - t), (x1, h, z1), look.body)
        panel(b, b.body, "base_side_panel", (x0, 0, z0), (x1, h, z0 + t), look.body)
        panel(b, b.body, "base_side_panel", (x0, 0, z0 + t), (x0 + t, h, z1 - t), look.body)
        panel(b, b.body, "base_side_panel", (x1 - t, 0, z0 + t), (x1, h, z1 - t), look.body)
        return h
    h = float(rng.uniform(0.06, 0.16))
    s = float(rng.uniform(0.03, 0.05))
    for x in (-w / 2 + 0.01, w / 2 - 0.01 - s):
        for z in (-d / 2 + 0.01, d / 2 - 0.01 - s):
            panel(b, b.body, "leg", (x, 0, z), (x + s, h, z + s), look.handle if rng.random() < 0.3 else look.body)
    return h


def storage_furniture(b: ObjectBuilder) -> None:
    """Cabinet with 1-4 drawers and 0-4 doors (hinged left/right, sliding pairs or drop-down)."""
    rng = b.rng
    b.body.sem_label, b.body.name = "furniture_body", choice(rng, ["cabinet_frame", "shelf", "frame"])
    look = furniture_look(b)
    n_drawers = int(rng.integers(1, 5))
    n_doors = int(rng.integers(0, 5))
    style = choice(rng, ["hinged", "hinged", "hinged", "sliding", "dropdown"])
    cols = 2 if n_drawers in (2, 4) and rng.random() < 0.5 else 1
    rows: list[tuple[str, int]] = [("drawer", cols)] * (n_drawers // cols)
    door_rows: list[tuple[str, int]] = []
    if n_doors and style == "hinged":
        door_rows = [("hinged", 2)] * (n_doors // 2) + [("hinged", 1)] * (n_doors % 2)
    elif n_doors and style == "sliding":
        door_rows = [("sliding", 2)] * max(1, n_doors // 2)
    elif n_doors:
        door_rows = [("dropdown", 1)] * min(n_doors, 2)
    rows = rows + door_rows if rng.random() < 0.7 else door_rows + rows
    if rng.random() < 0.3:
        rows.insert(int(rng.integers(len(rows) + 1)), ("open", 1))
    heights = {
        "drawer": (0.14, 0.24),
        "hinged": (0.35, 0.7),
        "sliding": (0.35, 0.6),
        "dropdown": (0.28, 0.42),
        "open": (0.22, 0.36),
    }
    row_h = [float(rng.uniform(*heights[kind])) for kind, _ in rows]
    wide = any(n == 2 for _, n in rows)
    w = float(rng.uniform(0.75, 1.4) if wide else rng.uniform(0.45, 0.9))
    if any(kind == "sliding" for kind, _ in rows):
        w = max(w, float(rng.uniform(0.9, 1.5)))
    d = float(rng.uniform(0.35, 0.6))
    t = float(rng.uniform(0.016, 0.025))
    casters = rng.random() < 0.35
    no_door_cavity = not any(kind in ("hinged", "dropdown") for kind, _ in rows)
    casters = casters or no_door_cavity  # every cabinet gets a distractor: casters or a tray
    y0 = _base(b, look, w, d, casters)
    h = sum(row_h) + t * (len(rows) + 1)
    top_name = choice(rng, ["top_panel", "countertop"])
    front = carcass(b, w, h, d, t, y0, look.body, {"top": top_name})
    if rng.random() < 0.35:  # an overhanging top board
        o = float(rng.uniform(0.005, 0.03))
        panel(
            b,
            b.body,
            "countertop",
            (-w / 2 - o, y0 + h, -d / 2),
            (w / 2 + o, y0 + h + 0.025, d / 2 + o),
            look.front,
        )
    handle_style = pick_handle_style(rng)
    intervals = split(front.y0, front.y1, row_h[::-1], t)[::-1]  # split goes bottom-up; rows are top first
    tray_done = casters
    for (kind, n), (ry0, ry1) in zip(rows, intervals, strict=True):
        if ry1 < front.y1 - 1e-9:  # a shelf above every row but the top one
            panel(b, b.body, "shelf", (front.x0, ry1, front.z_back), (front.x1, ry1 + t, front.z_front), look.body)
        row = Cell(front.x0, front.x1, ry0, ry1, front.z_front, front.z_back)
        if kind == "drawer":
            xs = split(row.x0, row.x1, [1.0] * n, t)
            for i, (cx0, cx1) in enumerate(xs):
                if i:
                    panel(
                        b,
                        b.body,
                        "vertical_divider_panel",
                        (xs[i - 1][1], ry0, row.z_back),
                        (cx0, ry1, row.z_front),
                        look.body,
                    )
                drawer(
                    b, Cell(cx0, cx1, ry0, ry1, row.z_front, row.z_back), look, _drawer_names(rng), handle_style
                )
            continue
        if kind == "open":
            continue
        # a shelf inside every door row, behind the doors (sliding doors use two tracks)
        z_shelf = row.z_front - 2 * 0.018 - GAP_M - 0.02
        if ry1 - ry0 > 0.3:
            ys = (ry0 + ry1) / 2
            panel(b, b.body, "shelf", (row.x0, ys, row.z_back), (row.x1, ys + t, z_shelf), look.inner)
        if kind == "sliding":
            sliding_doors(
                b,
                row,
                look,
                Names("translation_door", choice(rng, ["door", "cabinet_door"]), "cabinet_door_surface"),
            )
            continue
        if kind == "dropdown":
            hinged_door(b, row, look, _door_names(rng), "bottom", 0.018, handle_style, (1.35, 1.5708))
        else:
            xs = split(row.x0, row.x1, [1.0] * n, 0.0)
            sides = ["left", "right"] if n == 2 else [choice(rng, ["left", "right"])]
            for (cx0, cx1), side in zip(xs, sides, strict=True):
                cell = Cell(cx0, cx1, ry0, ry1, row.z_front, row.z_back)
                hinged_door(b, cell, look, _door_names(rng), side, 0.018, handle_style, window=rng.random() < 0.15)
        if not tray_done:  # a pull-out tray low in the first door cavity: not openable here
            tray(
                b,
                row.x0 + 0.02,
                row.x1 - 0.02,
                ry0 + 0.005,
                row.z_back + 0.01,
                z_shelf,
                look,
                "translation_tray",
                0.5 * (z_shelf - row.z_back),
            )
            tray_done = True


def table(b: ObjectBuilder) -> None:
    """Table or desk with 1-3 drawers, in the front apron or in a pedestal; sometimes on casters."""
    rng = b.rng
    b.body.sem_label, b.body.name = "furniture_body", "tabletop"
    look = furniture_look(b)
    w, d, h = float(rng.uniform(0.9, 1.6)), float(rng.uniform(0.5, 0.85)), float(rng.uniform(0.68, 0.78))
    tt, o, lw = float(rng.uniform(0.022, 0.04)), float(rng.uniform(0.01, 0.05)), float(rng.uniform(0.035, 0.07))
    ta = 0.02
    casters = rng.random() < 0.4
    r = float(rng.uniform(0.025, 0.035)) if casters else 0.0
    y_floor = 2 * r
    n = int(rng.integers(1, 4))
    y_top = h - tt  # underside of the top board
    panel(b, b.body, "board", (-w / 2, y_top, -d / 2), (w / 2, h, d / 2), look.front)
    zf, zb = d / 2 - o, -d / 2 + o  # front and back faces of the legs
    lx = [-w / 2 + o, w / 2 - o - lw]  # x of the legs' left faces
    pedestal = rng.random() < 0.45
    side = int(rng.integers(2))  # which side the pedestal is on
    legs = [(x, z) for x in lx for z in (zb, zf - lw)]
    if pedestal:
        legs = [(x, z) for x, z in legs if (x == lx[1 - side])]
    for x, z in legs:
        panel(b, b.body, "leg", (x, y_floor, z), (x + lw, y_top, z + lw), look.body)
        if casters:
            wheel(b, (x + lw / 2, r, z + lw / 2), r, 0.02, 0, look)
    ah = float(rng.uniform(0.09, 0.15))
    ya0 = y_top - ah
    names = Names("drawer", choice(rng, ["drawer_box", "drawer", "drawer_box"]), "drawer_front")
    handle_style = pick_handle_style(rng)
    # side and back aprons, flush with the legs' outer faces
    for x in (lx[0], lx[1] + lw - ta):
        if pedestal and (x < 0) == (side == 0):
            continue
        panel(b, b.body, "bar", (x, ya0, zb + lw), (x + ta, y_top, zf - lw), look.body)
    if not pedestal:
        fx0, fx1 = lx[0] + lw, lx[1]
        panel(b, b.body, "bar", (fx0, ya0, zb), (fx1, y_top, zb + ta), look.body)
        tb = 0.012
        panel(b, b.body, "bottom_panel", (fx0, ya0, zb + ta), (fx1, ya0 + tb, zf), look.inner)
        dw = min(0.55, (fx1 - fx0 - (n + 1) * 0.04) / n)
        gap = (fx1 - fx0 - n * dw) / (n + 1)
        for i in range(n + 1):  # front apron bars between and beside the drawers
            bx0 = fx0 + i * (gap + dw)
            panel(b, b.body, "bar", (bx0, ya0 + tb, zf - ta), (bx0 + gap, y_top, zf), look.body)
        for i in range(n):
            cx0 = fx0 + gap + i * (gap + dw)
            drawer(b, Cell(cx0, cx0 + dw, ya0 + tb, y_top, zf, zb + ta), look, names, handle_style)
        return
    # pedestal: a cabinet of stacked drawers under one end of the top
    pw = float(rng.uniform(0.35, 0.48))
    xc = -w / 2 + o + pw / 2 if side == 0 else w / 2 - o - pw / 2
    t = 0.018
    front = carcass(b, pw, y_top - y_floor, zf - zb, t, y_floor, look.body, {"top": "top_panel"}, xc)
    if casters:  # the pedestal's own casters (front and back, under its middle)
        wheel(b, (xc, r, zf - r - 0.02), r, 0.02, 0, look)
        wheel(b, (xc, r, zb + r + 0.02), r, 0.02, 0, look)
    # the remaining aprons run from the pedestal to the free legs
    px = xc + pw / 2 if side == 0 else xc - pw / 2
    fx = lx[1] if side == 0 else lx[0] + lw
    ax0, ax1 = min(px, fx), max(px, fx)
    panel(b, b.body, "bar", (ax0, ya0, zb), (ax1, y_top, zb + ta), look.body)
    panel(b, b.body, "bar", (ax0, ya0, zf - ta), (ax1, y_top, zf), look.body)
    weights = sorted((float(rng.uniform(0.6, 1.4)) for _ in range(n)), reverse=True)  # small drawer on top
    for i, (ry0, ry1) in enumerate(split(front.y0, front.y1, weights, t)):
        if i:
            panel(b, b.body, "shelf", (front.x0, ry0 - t, front.z_back), (front.x1, ry0, front.z_front), look.body)
        drawer(b, Cell(front.x0, front.x1, ry0, ry1, front.z_front, front.z_back), look, names, handle_style)
