"""Tiny PartNet-Mobility folders written in code: a box body with one hinged door."""

from __future__ import annotations

import json
from pathlib import Path

_BOX_FACES = (
    (1, 3, 2), (1, 4, 3), (5, 6, 7), (5, 7, 8), (1, 2, 6), (1, 6, 5),
    (2, 3, 7), (2, 7, 6), (3, 4, 8), (3, 8, 7), (4, 1, 5), (4, 5, 8),
)  # fmt: skip


def box_obj(lo: tuple[float, float, float], hi: tuple[float, float, float]) -> str:
    """An axis-aligned box from corner `lo` to `hi` (metres) as Wavefront OBJ text (12 triangles)."""
    (x0, y0, z0), (x1, y1, z1) = lo, hi
    corners = [(x0, y0, z0), (x1, y0, z0), (x1, y1, z0), (x0, y1, z0)]
    corners += [(x, y, z1) for x, y, _ in corners]
    lines = [f"v {x:g} {y:g} {z:g}" for x, y, z in corners] + [f"f {a} {b} {c}" for a, b, c in _BOX_FACES]
    return "\n".join(lines) + "\n"


BOX_OBJ = box_obj((-0.5, -0.5, -0.5), (0.5, 0.5, 0.5))
DOOR_OBJ = box_obj((-0.5, -0.5, 0.5), (0.5, 0.5, 0.52))  # a 2 cm slab on the body's +z face


def urdf_text(
    joint_type: str = "revolute",
    lower: str = "0",
    upper: str = "1.5707963",
    door_mesh: str = "textured_objs/door.obj",
    prolog: str = "",
    axis: str = "0 1 0",
    extra: str = "",
) -> str:
    limit = f'<limit lower="{lower}" upper="{upper}"/>' if joint_type not in ("fixed", "continuous") else ""
    return f"""<?xml version="1.0" ?>
{prolog}<robot name="tiny">
  <link name="base"/>
  <link name="link_0">
    <visual name="cabinet_door_surface-1"><origin xyz="0.5 0 -0.5"/>
      <geometry><mesh filename="{door_mesh}"/></geometry></visual>
  </link>
  <joint name="joint_0" type="{joint_type}">
    <origin xyz="-0.5 0 0.5"/><axis xyz="{axis}"/>
    <child link="link_0"/><parent link="link_1"/>{limit}
  </joint>
  <link name="link_1">
    <visual name="frame-2"><origin xyz="0 0 0"/>
      <geometry><mesh filename="textured_objs/body.obj"/></geometry></visual>
  </link>
  <joint name="joint_1" type="fixed">
    <origin rpy="1.570796326794897 0 -1.570796326794897" xyz="0 0 0"/>
    <child link="link_1"/><parent link="base"/>
  </joint>
{extra}</robot>
"""


# A knob on the body's +x side (mesh frame), on a continuous joint about its own axis; the wide door overhangs
# that side so the knob stays inside the object's box: with or without the knob, the cameras are the same.
WIDE_DOOR_OBJ = box_obj((-0.5, -0.5, 0.5), (0.6, 0.5, 0.52))
KNOB_OBJ = box_obj((0.5, -0.06, -0.06), (0.58, 0.06, 0.06))
KNOB_LINK = """  <link name="link_2">
    <visual name="knob-3"><origin xyz="0 0 0"/>
      <geometry><mesh filename="textured_objs/knob.obj"/></geometry></visual>
  </link>
  <joint name="joint_2" type="continuous">
    <origin xyz="0 0 0"/><axis xyz="1 0 0"/>
    <child link="link_2"/><parent link="link_1"/>
  </joint>
"""
TEXTURED_MTL = "newmtl door\nKd 0.5 0.5 0.5\nmap_Kd {texture}\n"


def write_tiny_object(
    root: Path,
    model_id: int,
    category: str = "StorageFurniture",
    knob: bool = False,
    wide_door: bool = False,
    texture: str | None = None,
    write_texture: bool = True,
    door_label: str = "rotation_door",
    **urdf_kw,
) -> Path:
    """The box with one door. `knob` adds a knob on a continuous joint (link_2); `wide_door` makes the door
    overhang the knob's side; `texture` gives the door an MTL whose map_Kd names that file (relative to the
    OBJ's folder), written as a small JPEG when `write_texture`."""
    d = Path(root) / str(model_id)
    (d / "textured_objs").mkdir(parents=True, exist_ok=True)
    (d / "textured_objs" / "body.obj").write_text(BOX_OBJ)
    door = WIDE_DOOR_OBJ if wide_door else DOOR_OBJ
    if texture is not None:
        (d / "textured_objs" / "door.mtl").write_text(TEXTURED_MTL.format(texture=texture))
        door = "mtllib door.mtl\nusemtl door\n" + door
        if write_texture:
            import cv2
            import numpy as np

            tex = d / "textured_objs" / texture
            tex.parent.mkdir(parents=True, exist_ok=True)
            cv2.imwrite(str(tex), np.full((8, 8, 3), 90, np.uint8))
    (d / "textured_objs" / "door.obj").write_text(door)
    if knob:
        (d / "textured_objs" / "knob.obj").write_text(KNOB_OBJ)
        urdf_kw["extra"] = KNOB_LINK
    (d / "mobility.urdf").write_text(urdf_text(**urdf_kw))
    semantics = f"link_0 hinge {door_label}\nlink_1 heavy furniture_body\n" + (
        "link_2 hinge knob\n" if knob else ""
    )
    (d / "semantics.txt").write_text(semantics)
    (d / "meta.json").write_text(json.dumps({"model_cat": category}))
    mv2 = [
        {
            "id": 0,
            "parent": 1,
            "joint": "hinge",
            "name": "cabinet_door",
            "parts": [{"id": 1, "name": "cabinet_door_surface", "children": []}],
            "jointData": {
                "axis": {"origin": [-0.5, 0, 0.5], "direction": [0, 1, 0]},
                "limit": {"a": 0, "b": 90, "noLimit": False},
            },
        },
        {
            "id": 1,
            "parent": -1,
            "joint": "heavy",
            "name": "frame",
            "parts": [{"id": 2, "name": "frame", "children": []}],
            "jointData": {},
        },
    ]
    if knob:
        mv2.append(
            {
                "id": 2,
                "parent": 1,
                "joint": "hinge",
                "name": "knob",
                "parts": [{"id": 3, "name": "knob", "children": []}],
                "jointData": {
                    "axis": {"origin": [0, 0, 0], "direction": [1, 0, 0]},
                    "limit": {"a": 0, "b": 0, "noLimit": True},
                },
            }
        )
    (d / "mv2.tmp").write_text(json.dumps(mv2))
    (d / "mv2.tmp").rename(d / "mobility_v2.json")
    return d
