"""Builders of Refrigerator, Microwave and WashingMachine (mesh frame, metres, closed state)."""

from __future__ import annotations

from opdsynth.assets.procedural.components import (
    GAP_M,
    SHELL,
    Cell,
    Names,
    button,
    carcass,
    choice,
    hinged_door,
    knob,
    panel,
    split,
    tray,
)
from opdsynth.assets.procedural.looks import appliance_look
from opdsynth.assets.procedural.mesh import box, cylinder
from opdsynth.assets.procedural.spec import ObjectBuilder


def refrigerator(b: ObjectBuilder) -> None:
    """One or two overlay doors: a single door, a top or bottom freezer, or side-by-side."""
    rng = b.rng
    b.body.sem_label, b.body.name = "refrigerator_body", "body"
    look = appliance_look(b)
    w, h, d = float(rng.uniform(0.6, 0.9)), float(rng.uniform(1.45, 1.85)), float(rng.uniform(0.6, 0.75))
    t, kick = 0.03, float(rng.uniform(0.04, 0.08))
    front = carcass(b, w, h - kick, d, t, kick, look.body, SHELL)
    panel(b, b.body, "frame", (-w / 2 + 0.02, 0, -d / 2), (w / 2 - 0.02, kick, d / 2 - 0.02), look.dark)
    layout = choice(rng, ["single", "top_freezer", "top_freezer", "bottom_freezer", "side_by_side"])
    hinge = choice(rng, ["left", "right"])
    td = float(rng.uniform(0.05, 0.07))
    g = GAP_M
    names = Names(choice(rng, ["door", "rotation_door"]), "door", choice(rng, ["door_frame", "door"]))
    zf, zb = front.z_front, front.z_back
    # compartments (interior cells) and the doors that cover them (overlay cells, outer extents)
    if layout == "single":
        compartments = [front]
        doors = [(Cell(-w / 2, w / 2, kick, h, zf, zb), hinge, None)]
    elif layout == "side_by_side":
        xm = float(rng.uniform(-0.08, 0.0)) * w
        panel(b, b.body, "frame", (xm - t / 2, front.y0, zb), (xm + t / 2, front.y1, zf), look.body)
        compartments = [
            Cell(front.x0, xm - t / 2, front.y0, front.y1, zf, zb),
            Cell(xm + t / 2, front.x1, front.y0, front.y1, zf, zb),
        ]
        doors = [
            (Cell(-w / 2, xm - g / 2, kick, h, zf, zb), "left", None),
            (Cell(xm + g / 2, w / 2, kick, h, zf, zb), "right", None),
        ]
    else:
        frac = float(rng.uniform(0.28, 0.38))
        ym = kick + (h - kick) * ((1 - frac) if layout == "top_freezer" else frac)
        panel(b, b.body, "frame", (front.x0, ym - t / 2, zb), (front.x1, ym + t / 2, zf), look.body)
        compartments = [
            Cell(front.x0, front.x1, ym + t / 2, front.y1, zf, zb),
            Cell(front.x0, front.x1, front.y0, ym - t / 2, zf, zb),
        ]
        upper_cell, lower_cell = (
            Cell(-w / 2, w / 2, ym + g / 2, h, zf, zb),
            Cell(-w / 2, w / 2, kick, ym - g / 2, zf, zb),
        )
        # the handles sit near the seam, each wholly on its own door (length as in hinged_door)
        half = [min(0.5 * (c.y1 - c.y0), 0.35) / 2 for c in (upper_cell, lower_cell)]
        doors = [
            (upper_cell, hinge, upper_cell.y0 + 0.04 + half[0]),
            (lower_cell, hinge, lower_cell.y1 - 0.04 - half[1]),
        ]
    style = choice(rng, ["bar", "round", "pull"])
    door_links = [
        hinged_door(b, cell, look, names, side, td, style, (1.5, 2.1), overlay=True, handle_y=hy)
        for cell, side, hy in doors
    ]
    if rng.random() < 0.35:  # a display on the first door: 'display_panel' is by_motion for fridges
        c = doors[0][0]
        x = c.cx + (0.25 if doors[0][1] == "left" else -0.25) * (c.x1 - c.x0)
        y = c.y1 - 0.35 * min(c.y1 - c.y0, 0.8)
        z = zf + g + td
        b.part(
            door_links[0],
            "display_panel",
            [box((x - 0.06, y - 0.04, z), (x + 0.06, y + 0.04, z + 0.002), look.dark)],
        )
    # shelves inside every compartment, and a pull-out tray at the bottom of the biggest one
    main = max(compartments, key=lambda c: (c.y1 - c.y0) * (c.x1 - c.x0))
    for c in compartments:
        n_shelves = int((c.y1 - c.y0) / 0.35)
        for i in range(1, n_shelves + 1):
            ys = c.y0 + i * (c.y1 - c.y0) / (n_shelves + 1)
            panel(b, b.body, "shelf", (c.x0, ys, zb), (c.x1, ys + 0.008, zf - 0.03), look.glass)
    depth = zf - 0.03 - zb - 0.01
    tray(
        b,
        main.x0 + 0.02,
        main.x1 - 0.02,
        main.y0 + 0.005,
        zb + 0.01,
        zf - 0.03,
        look,
        "translation_tray",
        0.5 * depth,
    )


def microwave(b: ObjectBuilder) -> None:
    """Side-hinged door with a window, a control panel on the right, knobs or buttons, turntable."""
    rng = b.rng
    b.body.sem_label, b.body.name = "microwave_body", "frame"
    look = appliance_look(b)
    w, h, d = float(rng.uniform(0.45, 0.6)), float(rng.uniform(0.26, 0.36)), float(rng.uniform(0.33, 0.45))
    t = 0.015
    front = carcass(b, w, h, d, t, float(rng.uniform(0.0, 0.01)), look.body, SHELL)
    if front.y0 > t:  # small feet
        for x in (-w / 2 + 0.03, w / 2 - 0.05):
            for z in (-d / 2 + 0.03, d / 2 - 0.05):
                panel(b, b.body, "frame", (x, 0, z), (x + 0.02, front.y0 - t, z + 0.02), look.dark)
    cp_w = float(rng.uniform(0.22, 0.3)) * w
    x_div = front.x1 - cp_w
    zf, zb = front.z_front, front.z_back
    panel(b, b.body, "frame", (x_div - t, front.y0, zb), (x_div, front.y1, zf - 0.02), look.inner)
    panel(
        b,
        b.body,
        "control_panel",
        (x_div - t, front.y0, zf - 0.02),
        (front.x1, front.y1, zf),
        look.dark if rng.random() < 0.5 else look.body,
    )
    cavity = Cell(front.x0, x_div - t, front.y0, front.y1, zf, zb)
    names = Names(choice(rng, ["door", "rotation_door"]), "door", choice(rng, ["door_frame", "door"]))
    style = choice(rng, ["bar", "pull", None])
    hinged_door(b, cavity, look, names, "left", 0.03, style, (1.4, 1.9), window=True)
    # control panel: a display, then knobs or buttons below it
    pcx = (x_div - t + front.x1) / 2
    ph = front.y1 - front.y0
    y_disp = front.y1 - 0.18 * ph
    panel(
        b,
        b.body,
        "display_panel",
        (pcx - 0.3 * cp_w, y_disp - 0.05 * ph, zf),
        (pcx + 0.3 * cp_w, y_disp + 0.05 * ph, zf + 0.002),
        look.glass,
    )
    if rng.random() < 0.5:
        n = int(rng.integers(1, 3))
        for i in range(n):
            knob(b, pcx, front.y0 + ph * (0.55 - 0.3 * i if n == 2 else 0.4), zf, min(0.3 * cp_w, 0.025), look)
    else:
        rows, cols = int(rng.integers(1, 3)), 2
        for r in range(rows):
            for c in range(cols):
                x = pcx + (c - 0.5) * 0.4 * cp_w
                y = front.y0 + ph * (0.55 - 0.2 * r)
                button(b, x, y, zf, 0.3 * cp_w, 0.08 * ph, look)
    if rng.random() < 0.6:  # the glass turntable: 'hinge rotation_tray', not openable
        r = 0.42 * min(cavity.x1 - cavity.x0, zf - 0.03 - zb)
        c = (cavity.cx, cavity.y0 + 0.01, (zb + zf - 0.03) / 2)
        ln = b.link("hinge", "rotation_tray", "tray", (0, 1, 0), c, 0.0, 0.0, continuous=True)
        b.part(ln, "tray", [cylinder((c[0], c[1] + 0.003, c[2]), r, 0.006, 1, look.glass)])


def washing_machine(b: ObjectBuilder) -> None:
    """Front loader: a round side-hinged door over a porthole, a program knob and buttons."""
    rng = b.rng
    b.body.sem_label, b.body.name = "washing_machine_body", "body"
    look = appliance_look(b)
    w, h, d = float(rng.uniform(0.58, 0.66)), float(rng.uniform(0.8, 0.9)), float(rng.uniform(0.5, 0.62))
    t = 0.02
    front = carcass(b, w, h, d, t, 0.0, look.body, SHELL)
    zf = front.z_front
    panel(b, b.body, "frame", (front.x0, front.y0, zf - t), (front.x1, front.y1, zf), look.body)
    cs = float(rng.uniform(0.09, 0.13))  # control strip height
    panel(b, b.body, "control_panel", (-w / 2, h - cs, zf), (w / 2, h, zf + 0.01), look.inner)
    r = min(0.36 * w, 0.36 * (h - cs))
    cx = float(rng.uniform(-0.03, 0.03))
    cy = (h - cs) * 0.52
    # the dark porthole, very slightly proud of the front panel, and the door in front of it
    b.part(b.body, "other_leaf", [cylinder((cx, cy, zf - 0.002), 0.82 * r, 0.006, 2, look.dark, segments=32)])
    z0 = zf + 0.0015
    td = float(rng.uniform(0.04, 0.06))
    travel = float(rng.uniform(1.2, 1.5708))
    lower, upper = b.limits(travel)
    names = Names(choice(rng, ["door", "rotation_door"]), "door", "door_frame")
    door = b.link("hinge", names.sem_label, names.joint_name, (0, -1, 0), (cx - r, cy, z0), lower, upper, "door")
    b.part(door, names.surface, [cylinder((cx, cy, z0 + td / 2), r, td, 2, look.front, segments=32)])
    b.part(door, "glass", [cylinder((cx, cy, z0 + td + 0.002), 0.68 * r, 0.004, 2, look.glass, segments=32)])
    b.part(
        door,
        "handle",
        [box((cx + 0.82 * r, cy - 0.06, z0 + td), (cx + 0.95 * r, cy + 0.06, z0 + td + 0.02), look.handle)],
    )
    # controls on the strip: one program knob, some buttons
    zc = zf + 0.01
    yc = h - cs / 2
    knob(b, -w / 2 + 0.12, yc, zc, min(0.035, cs * 0.35), look)
    n_buttons = int(rng.integers(1, 4))
    for bx0, bx1 in split(w * 0.05, w / 2 - 0.05, [1.0] * n_buttons, 0.015):
        button(b, (bx0 + bx1) / 2, yc, zc, bx1 - bx0, cs * 0.25, look)
