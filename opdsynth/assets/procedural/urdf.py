"""Writing a finalized object in the PartNet-Mobility folder layout.

``<dir>/mobility.urdf``, ``semantics.txt``, ``mobility_v2.json``, ``meta.json``,
``textured_objs/original-<n>.obj|.mtl`` and ``images/texture_<k>.png``, following the real files
(see samples 40147 and 45780): links ``link_0..link_{n-1}`` move, the body is the last link, and a
fixed joint ``base -> body`` carries the rpy that turns the y-up, front +z mesh frame into SAPIEN's
z-up, front -x object frame. Every link frame sits at its joint's origin with no rotation, so each
visual is offset by minus the link's (cumulative) origin: the meshes stay in the common frame.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from opdsynth.assets.procedural.mesh import mtl_text, obj_text
from opdsynth.assets.procedural.spec import LinkSpec, ObjectBuilder
from opdsynth.assets.procedural.textures import write_png

ROOT_RPY = "1.570796326794897 0 -1.570796326794897"
# The same rotation as a matrix: object = R_MESH_TO_OBJ @ mesh, i.e. (x, y, z) -> (-z, -x, y).
R_MESH_TO_OBJ = np.array([[0.0, 0.0, -1.0], [-1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])


def fmt(x: float) -> str:
    """Short, fixed float text (no exponent, no -0) so that a seed gives the same bytes."""
    s = f"{float(np.round(x, 9)) + 0.0:.9f}".rstrip("0").rstrip(".")
    return "0" if s in ("-0", "") else s


def fmt3(v) -> str:
    return " ".join(fmt(x) for x in v)


def _json_num(x: float) -> float | int:
    x = float(np.round(x, 9)) + 0.0
    return int(x) if x.is_integer() else x


def link_order(b: ObjectBuilder) -> list[LinkSpec]:
    """Moving links first (link_0..), the body last, as in the real files."""
    return [*b.moving, b.body]


def write_object(b: ObjectBuilder, folder: Path, model_id: int, model_hex: str) -> dict[int, str]:
    """Write every file of ``b`` (already finalized) into ``folder``; returns {id(link): 'link_N'}."""
    (folder / "textured_objs").mkdir(parents=True, exist_ok=True)
    (folder / "images").mkdir(exist_ok=True)
    links = link_order(b)
    names = {id(ln): f"link_{i}" for i, ln in enumerate(links)}
    index = {id(ln): i for i, ln in enumerate(links)}

    # textures, numbered in order of first use so that the numbering is deterministic
    tex_files: dict[str, str] = {}
    mesh_files: dict[int, list[str]] = {}  # id(part) -> obj paths
    n_obj = 0
    for ln in links:
        for part in ln.parts:
            files = []
            for prim in part.prims:
                key = prim.material.texture
                if key is not None and key not in tex_files:
                    tex_files[key] = f"texture_{len(tex_files)}.png"
                    write_png(b.textures[key], folder / "images" / tex_files[key])
                stem = f"original-{n_obj}"
                n_obj += 1
                tex_rel = f"../images/{tex_files[key]}" if key is not None else None
                (folder / "textured_objs" / f"{stem}.obj").write_text(obj_text(prim, stem))
                (folder / "textured_objs" / f"{stem}.mtl").write_text(mtl_text(prim.material, tex_rel))
                files.append(f"textured_objs/{stem}.obj")
            mesh_files[id(part)] = files

    (folder / "mobility.urdf").write_text(_urdf_text(links, names, mesh_files, model_hex))
    sem = [f"{names[id(ln)]} {ln.sem_joint} {ln.sem_label}" for ln in links]
    (folder / "semantics.txt").write_text("\n".join(sem) + "\n")
    (folder / "mobility_v2.json").write_text(json.dumps(_mobility(links, index)))
    meta = {
        "model_cat": b.category,
        "anno_id": str(model_id),
        "model_id": model_hex,
        "version": "3",
        "opdsynth_generated": True,
        "generator": "opdsynth.assets.procedural",
    }
    (folder / "meta.json").write_text(json.dumps(meta))
    return names


def _urdf_text(
    links: list[LinkSpec], names: dict[int, str], mesh_files: dict[int, list[str]], model_hex: str
) -> str:
    out = ['<?xml version="1.0" ?>', f'<robot name="partnet_{model_hex}">', '\t<link name="base"/>']
    for ln in links:
        name = names[id(ln)]
        vis_origin = fmt3(-ln.origin_mesh_m) if ln.parent is not None else "0 0 0"
        out.append(f'\t<link name="{name}">')
        for tag in ("visual", "collision"):
            for part in ln.parts:
                for f in mesh_files[id(part)]:
                    head = (
                        f'\t\t<visual name="{part.name}-{part.part_id}">' if tag == "visual" else "\t\t<collision>"
                    )
                    out += [
                        head,
                        f'\t\t\t<origin xyz="{vis_origin}"/>',
                        "\t\t\t<geometry>",
                        f'\t\t\t\t<mesh filename="{f}"/>',
                        "\t\t\t</geometry>",
                        f"\t\t</{tag}>",
                    ]
        out.append("\t</link>")
        jname = "joint_" + name.split("_")[1]
        if ln.parent is None:
            out += [
                f'\t<joint name="{jname}" type="fixed">',
                f'\t\t<origin rpy="{ROOT_RPY}" xyz="0 0 0"/>',
                f'\t\t<child link="{name}"/>',
                '\t\t<parent link="base"/>',
                "\t</joint>",
            ]
        else:
            parent_origin = ln.parent.origin_mesh_m if ln.parent.parent is not None else np.zeros(3)
            out += [
                f'\t<joint name="{jname}" type="{ln.joint_type}">',
                f'\t\t<origin xyz="{fmt3(ln.origin_mesh_m - parent_origin)}"/>',
                f'\t\t<axis xyz="{fmt3(ln.axis_mesh)}"/>',
                f'\t\t<child link="{name}"/>',
                f'\t\t<parent link="{names[id(ln.parent)]}"/>',
                *([] if ln.continuous else [f'\t\t<limit lower="{fmt(ln.lower)}" upper="{fmt(ln.upper)}"/>']),
                "\t</joint>",
            ]
    out.append("</robot>")
    return "\n".join(out) + "\n"


def _mobility(links: list[LinkSpec], index: dict[int, int]) -> list[dict]:
    """mobility_v2.json: hinge limits in degrees, slider limits in metres, origins absolute."""
    entries = []
    for ln in links:
        parts = [{"id": p.part_id, "name": p.name, "children": []} for p in ln.parts]
        if ln.parent is None:
            joint_data: dict = {}
            parent = -1
        else:
            parent = index[id(ln.parent)]
            to_unit = 180.0 / np.pi if ln.sem_joint == "hinge" else 1.0
            joint_data = {
                "axis": {
                    "origin": [_json_num(x) for x in ln.origin_mesh_m],
                    "direction": [_json_num(x) for x in ln.axis_mesh],
                },
                "limit": {
                    "a": _json_num(ln.lower * to_unit),
                    "b": _json_num(ln.upper * to_unit),
                    "noLimit": ln.continuous,
                },
            }
        entries.append(
            {
                "id": index[id(ln)],
                "parent": parent,
                "joint": ln.sem_joint,
                "name": ln.name,
                "parts": parts,
                "jointData": joint_data,
            }
        )
    return entries
