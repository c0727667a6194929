"""Tiny PartNet-Mobility folders written in code: a box body with one hinged door."""

from __future__ import annotations

import json
from pathlib import Path

BOX_OBJ = """v -0.5 -0.5 -0.5
v 0.5 -0.5 -0.5
v 0.5 0.5 -0.5
v -0.5 0.5 -0.5
v -0.5 -0.5 0.5
v 0.5 -0.5 0.5
v 0.5 0.5 0.5
v -0.5 0.5 0.5
f 1 3 2
f 1 4 3
f 5 6 7
f 5 7 8
f 1 2 6
f 1 6 5
f 2 3 7
f 2 7 6
f 3 4 8
f 3 8 7
f 4 1 5
f 4 5 8
"""
DOOR_OBJ = """v -0.5 -0.5 0.5
v 0.5 -0.5 0.5
v 0.5 0.5 0.5
v -0.5 0.5 0.5
v -0.5 -0.5 0.52
v 0.5 -0.5 0.52
v 0.5 0.5 0.52
v -0.5 0.5 0.52
f 1 3 2
f 1 4 3
f 5 6 7
f 5 7 8
f 1 2 6
f 1 6 5
f 2 3 7
f 2 7 6
f 3 4 8
f 3 8 7
f 4 1 5
f 4 5 8
"""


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
