"""Builders of Dishwasher, Oven and Safe (mesh frame, metres, floor at y = 0, closed state)."""

from __future__ import annotations

import numpy as np

from opdsynth.assets.procedural.components import (
    SHELL,
    Cell,
    Names,
    button,
    carcass,
    choice,
    handle_prims,
    hinged_door,
    knob,
    panel,
    split,
    tray,
)
from opdsynth.assets.procedural.looks import appliance_look, furniture_look
from opdsynth.assets.procedural.mesh import box, cylinder
from opdsynth.assets.procedural.spec import ObjectBuilder


def dishwasher(b: ObjectBuilder) -> None:
    """Drop-down door hinged at its bottom edge (axis along the width), racks inside."""
    rng = b.rng
    b.body.sem_label, b.body.name = "dishwasher_body", choice(rng, ["frame", "surface"])
    look = appliance_look(b)
    w, h, d = float(rng.uniform(0.45, 0.62)), float(rng.uniform(0.8, 0.87)), float(rng.uniform(0.55, 0.62))
    if w < 0.52:
        w = 0.45  # slim models come in one width
    t, kick = 0.02, float(rng.uniform(0.08, 0.12))
    panel(b, b.body, "frame", (-w / 2 + 0.01, 0, -d / 2), (w / 2 - 0.01, kick, d / 2 - 0.05), look.dark)
    front = carcass(b, w, h - kick, d, t, kick, look.body, {**SHELL, "top": "surface"})
    names = Names(choice(rng, ["rotation_door", "door"]), "door", "door_frame")
    style = choice(rng, ["bar", "round", "pull"])
    td = float(rng.uniform(0.045, 0.06))
    door = hinged_door(b, front, look, names, "bottom", td, style, (1.4, 1.5708), leaf=True)
    if rng.random() < 0.5:  # a display strip at the top of the door ('display_panel' is by_motion here)
        y1 = front.y1 - 0.003
        b.part(
            door,
            "display_panel",
            [
                box(
                    (front.cx - 0.12, y1 - 0.025, front.z_front),
                    (front.cx + 0.12, y1 - 0.005, front.z_front + 0.002),
                    look.dark,
                )
            ],
        )
    # racks: 'slider tray' named 'tray', behind the door
    zb, z1 = front.z_back + 0.01, front.z_front - td - 0.02
    heights = [0.04, 0.5] if rng.random() < 0.7 else [0.04]
    for f in heights:
        y = front.y0 + f * (front.y1 - front.y0)
        tray(
            b,
            front.x0 + 0.015,
            front.x1 - 0.015,
            y,
            zb,
            z1,
            look,
            choice(rng, ["tray", "translation_tray"]),
            float(rng.uniform(0.5, 0.8)) * (z1 - zb),
        )


def oven(b: ObjectBuilder) -> None:
    """Range or wall oven: 1-2 drop-down doors with windows, knobs on a control strip, trays."""
    rng = b.rng
    b.body.sem_label, b.body.name = "oven_body", "frame"
    b.body.sem_joint = "static"  # as sample 7179
    look = appliance_look(b)
    w, h, d = float(rng.uniform(0.56, 0.76)), float(rng.uniform(0.82, 0.95)), float(rng.uniform(0.55, 0.68))
    t = 0.025
    front = carcass(b, w, h, d, t, 0.0, look.body, SHELL)
    zf, zb = front.z_front, front.z_back
    cs = float(rng.uniform(0.09, 0.14))
    panel(b, b.body, "control_panel", (front.x0, front.y1 - cs, zb), (front.x1, front.y1, zf), look.body)
    kick = float(rng.uniform(0.06, 0.12))
    panel(b, b.body, "frame", (front.x0, front.y0, zf - 0.03), (front.x1, front.y0 + kick, zf), look.dark)
    if rng.random() < 0.5:  # a cooktop with four burners
        for x in (-w / 4, w / 4):
            for z in (-d / 4, d / 5):
                b.part(b.body, "heating_element", [cylinder((x, h + 0.004, z), 0.075, 0.008, 1, look.dark)])
    n_doors = 2 if rng.random() < 0.3 else 1
    region = (front.y0 + kick + t, front.y1 - cs - t)
    panel(b, b.body, "frame", (front.x0, front.y0 + kick, zb), (front.x1, front.y0 + kick + t, zf), look.inner)
    panel(b, b.body, "frame", (front.x0, front.y1 - cs - t, zb), (front.x1, front.y1 - cs, zf), look.inner)
    weights = [1.0] if n_doors == 1 else [1.0, float(rng.uniform(0.6, 1.0))]
    style = choice(rng, ["bar", "round"])
    td = float(rng.uniform(0.04, 0.055))
    cells = split(*region, weights, t)
    for i, (y0, y1) in enumerate(cells):
        if i:
            panel(b, b.body, "frame", (front.x0, y0 - t, zb), (front.x1, y0, zf), look.inner)
        cell = Cell(front.x0, front.x1, y0, y1, zf, zb)
        names = Names(choice(rng, ["door", "rotation_door"]), "door", "door_frame")
        hinged_door(b, cell, look, names, "bottom", td, style, (1.35, 1.5708), window=True)
        z1 = zf - td - 0.02
        n_trays = int(rng.integers(1, 3)) if y1 - y0 > 0.3 else 1
        for k in range(n_trays):
            y = y0 + (y1 - y0) * (0.25 + 0.35 * k)
            tray(
                b,
                front.x0 + 0.01,
                front.x1 - 0.01,
                y,
                zb + 0.01,
                z1,
                look,
                "translation_tray",
                float(rng.uniform(0.45, 0.75)) * (z1 - zb),
            )
    # knobs across the control strip, a clock display in the middle
    n_knobs = int(rng.integers(2, 6))
    yc = front.y1 - cs / 2
    panel(b, b.body, "display_panel", (-0.06, yc - 0.02, zf), (0.06, yc + 0.02, zf + 0.002), look.glass)
    n_left = (n_knobs + 1) // 2
    left = np.linspace(front.x0 + 0.06, -0.1, n_left)
    right = np.linspace(0.1, front.x1 - 0.06, n_knobs // 2) if n_knobs // 2 else []
    spacing = (-0.1 - front.x0 - 0.06) / max(n_left - 1, 1)
    r = min(0.028, cs * 0.3, 0.4 * spacing)  # knobs never touch each other
    for x in [*left, *right]:
        knob(b, float(x), yc, zf, r, look)


def safe(b: ObjectBuilder) -> None:
    """Thick-walled box with a side-hinged door carrying a dial (or keypad) and a handle."""
    rng = b.rng
    b.body.sem_label, b.body.name = "safe_body", "frame"
    look = appliance_look(b) if rng.random() < 0.6 else furniture_look(b)
    w, h, d = float(rng.uniform(0.35, 0.6)), float(rng.uniform(0.3, 0.7)), float(rng.uniform(0.3, 0.5))
    t = float(rng.uniform(0.03, 0.05))
    front = carcass(b, w, h, d, t, 0.0, look.body, SHELL)
    if h > 0.45:
        panel(
            b,
            b.body,
            "shelf",
            (front.x0, front.cy, front.z_back),
            (front.x1, front.cy + 0.01, front.z_front - t - 0.01),
            look.inner,
        )
    side = choice(rng, ["left", "right"])
    names = Names(choice(rng, ["door", "rotation_door"]), "door", choice(rng, ["door_frame", "door_surface"]))
    td = t * 0.9
    rotating_handle = rng.random() < 0.5
    door = hinged_door(b, front, look, names, side, td, None, (1.4, 1.9), leaf=False)
    zf = front.z_front
    free = 1 if side == "left" else -1  # towards the door's free edge
    dial_x = front.cx + free * 0.1 * (front.x1 - front.x0)
    dial_y = front.cy + 0.15 * (front.y1 - front.y0)
    if rng.random() < 0.6:  # a combination dial: 'hinge knob', child of the door
        knob(b, dial_x, dial_y, zf, min(0.04, 0.12 * w), look, parent=door)
    else:  # a keypad: 'slider button' x3, children of the door
        panel(
            b,
            door,
            "display_panel",
            (dial_x - 0.04, dial_y + 0.02, zf),
            (dial_x + 0.04, dial_y + 0.045, zf + 0.002),
            look.glass,
        )
        for bx0, bx1 in split(dial_x - 0.045, dial_x + 0.045, [1.0, 1.0, 1.0], 0.008):
            button(b, (bx0 + bx1) / 2, dial_y - 0.01, zf, bx1 - bx0, 0.02, look, parent=door)
    hx = front.cx + free * 0.32 * (front.x1 - front.x0)
    hy = front.cy - 0.15 * (front.y1 - front.y0)
    if rotating_handle:  # a lever handle turning about its hub: 'hinge handle' (not in Safe's table)
        ln = b.link(
            "hinge",
            "rotation_handle",
            "handle",
            (0, 0, 1),
            (hx, hy, zf),
            0.0,
            float(rng.uniform(0.8, 1.4)),
            None,
            door,
        )
        lever = min(0.09, 0.2 * w)
        b.part(
            ln,
            "handle",
            [
                cylinder((hx, hy, zf + 0.015), 0.02, 0.03, 2, look.handle),
                box((hx - 0.012, hy - lever, zf + 0.02), (hx + 0.012, hy, zf + 0.04), look.handle),
            ],
        )
    else:
        b.part(door, "handle", handle_prims("bar", hx, hy, zf, 1, min(0.12, 0.3 * h), look.handle))
