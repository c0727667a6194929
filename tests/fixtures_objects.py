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
) -> str:
    limit = f'<limit lower="{lower}" upper="{upper}"/>' if joint_type != "fixed" else ""
    return f"""<?xml version="1.0" ?>
{prolog}<robot name="tiny">
  <link name="base"/>
  <link name="link_0">
    <visual name="cabinet_door_surface-1"><origin xyz="0.5 0 -0.5"/>
      <geometry><mesh filename="{door_mesh}"/></geometry></visual>
  </link>
  <joint name="joint_0" type="{joint_type}">
    <origin xyz="-0.5 0 0.5"/><axis xyz="0 1 0"/>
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
</robot>
"""


def write_tiny_object(root: Path, model_id: int, category: str = "StorageFurniture", **urdf_kw) -> Path:
    d = Path(root) / str(model_id)
    (d / "textured_objs").mkdir(parents=True, exist_ok=True)
    (d / "textured_objs" / "body.obj").write_text(BOX_OBJ)
    (d / "textured_objs" / "door.obj").write_text(DOOR_OBJ)
    (d / "mobility.urdf").write_text(urdf_text(**urdf_kw))
    (d / "semantics.txt").write_text("link_0 hinge rotation_door\nlink_1 heavy furniture_body\n")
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
    (d / "mv2.tmp").write_text(json.dumps(mv2))
    (d / "mv2.tmp").rename(d / "mobility_v2.json")
    return d
