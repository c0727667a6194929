"""Procedural articulated objects in the PartNet-Mobility folder format (the renderer's default data).

``make_objects(count, seed, out_dir)`` writes ``out_dir/<model_id>/`` folders (``mobility.urdf``,
``semantics.txt``, ``mobility_v2.json``, ``meta.json``, ``textured_objs/``, ``images/``) for the 11
OPD categories, and ``out_dir/generated_truth.json`` with the openable parts it made. Raw labels
are PartNet's (e.g. ``rotation_door``, ``drawer_box``, ``countertop``) so that the relabeller has
real work to do, and every object also carries moving distractor links (knobs, buttons, trays,
wheels, pedals, carry handles) whose labels are not openable in their category's table.

Frames: builders work in the raw mesh frame (y up, front +z); ``GeneratedPart`` reports axes and
origins in the SAPIEN object frame (z up, front -x), i.e. after the URDF root joint's rpy.
Model ids are ``9_000_000 + index`` (PartNet-Mobility ids are below 200_000), and object ``index``
is built from ``np.random.default_rng([seed, index])``, so a seed gives the same bytes.
Nothing here renders; rendering is the renderer's job.
"""

from __future__ import annotations

import json
import shutil
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from opdsynth.assets.procedural.appliances import microwave, refrigerator, washing_machine
from opdsynth.assets.procedural.containers import box_object, suitcase, trash_can
from opdsynth.assets.procedural.furniture import storage_furniture, table
from opdsynth.assets.procedural.kitchen import dishwasher, oven, safe
from opdsynth.assets.procedural.spec import ObjectBuilder, finalize
from opdsynth.assets.procedural.urdf import R_MESH_TO_OBJ, write_object

__all__ = [
    "CATEGORIES",
    "MODEL_ID_BASE",
    "GeneratedObject",
    "GeneratedPart",
    "make_object",
    "make_objects",
    "read_truth",
]

CATEGORIES: tuple[str, ...] = (
    "StorageFurniture",
    "Table",
    "TrashCan",
    "Refrigerator",
    "Microwave",
    "WashingMachine",
    "Dishwasher",
    "Oven",
    "Safe",
    "Box",
    "Suitcase",
)
MODEL_ID_BASE = 9_000_000  # far above PartNet-Mobility's ids (< 200_000)
TRUTH_FILE = "generated_truth.json"

_BUILDERS: dict[str, Callable[[ObjectBuilder], None]] = {
    "StorageFurniture": storage_furniture,
    "Table": table,
    "TrashCan": trash_can,
    "Refrigerator": refrigerator,
    "Microwave": microwave,
    "WashingMachine": washing_machine,
    "Dishwasher": dishwasher,
    "Oven": oven,
    "Safe": safe,
    "Box": box_object,
    "Suitcase": suitcase,
}


@dataclass(frozen=True)
class GeneratedPart:
    """Ground truth of one openable part the generator made (object frame: z up, front -x)."""

    link_name: str  # link_N in mobility.urdf
    joint_name: str  # joint_N
    label: str  # drawer | door | lid
    joint_type: str  # revolute | prismatic
    axis_obj: tuple[float, float, float]  # unit
    # a point on the axis, metres: the URDF joint origin, fixed in the parent link (for a hinge, on the
    # hinge line; for a slider, the closed front centre). SAPIEN's joint.get_global_pose() reports the
    # child side, which for a prismatic joint is this point + q * axis_obj.
    origin_obj: tuple[float, float, float]
    lower: float  # rad or m, as in the URDF
    upper: float
    closed_value: float  # = lower: the part is closed at its lower limit


@dataclass(frozen=True)
class GeneratedObject:
    model_id: int
    category: str
    path: Path  # the object's folder
    parts: tuple[GeneratedPart, ...]
    distractor_links: tuple[str, ...]  # moving links that are not openable (knobs, trays, ...)


def _check_category(category: str) -> None:
    if category not in _BUILDERS:
        raise ValueError(f"unknown category {category!r}; valid categories: {', '.join(CATEGORIES)}")


def _prepare_folder(folder: Path) -> None:
    """Start from an empty folder; only ever delete a folder this generator wrote."""
    if not folder.exists():
        folder.mkdir(parents=True)
        return
    meta = folder / "meta.json"
    ours = meta.is_file() and json.loads(meta.read_text()).get("opdsynth_generated") is True
    if not ours and any(folder.iterdir()):
        raise FileExistsError(f"{folder} exists and was not written by opdsynth.assets.procedural")
    shutil.rmtree(folder)
    folder.mkdir(parents=True)


def _obj_tuple(v_mesh) -> tuple[float, float, float]:
    v = np.round(R_MESH_TO_OBJ @ np.asarray(v_mesh, dtype=float), 9) + 0.0
    return (float(v[0]), float(v[1]), float(v[2]))


def make_object(category: str, model_id: int, rng: np.random.Generator, out_dir: Path) -> GeneratedObject:
    """Build one object of ``category`` and write it to ``out_dir/<model_id>/``."""
    _check_category(category)
    if not isinstance(model_id, (int, np.integer)) or model_id < 0:
        raise ValueError(f"model_id must be a non-negative integer, got {model_id!r}")
    b = ObjectBuilder(category, rng)
    _BUILDERS[category](b)
    finalize(b)
    model_hex = rng.bytes(16).hex()
    folder = Path(out_dir) / str(int(model_id))
    _prepare_folder(folder)
    names = write_object(b, folder, int(model_id), model_hex)
    parts, distractors = [], []
    for ln in b.moving:
        link_name = names[id(ln)]
        if ln.openable is None:
            distractors.append(link_name)
            continue
        parts.append(
            GeneratedPart(
                link_name=link_name,
                joint_name="joint_" + link_name.split("_")[1],
                label=ln.openable,
                joint_type=ln.joint_type,
                axis_obj=_obj_tuple(ln.axis_mesh),
                origin_obj=_obj_tuple(ln.origin_mesh_m),
                lower=ln.lower,
                upper=ln.upper,
                closed_value=ln.lower,
            )
        )
    return GeneratedObject(int(model_id), category, folder, tuple(parts), tuple(distractors))


def make_objects(
    count: int, seed: int, out_dir: Path, categories: Sequence[str] | None = None
) -> list[GeneratedObject]:
    """Write ``count`` objects, cycling through ``categories`` (default: all 11, in CATEGORIES order),
    so that ``count=11`` gives one of each; object i has id ``MODEL_ID_BASE + i``."""
    if isinstance(count, bool) or not isinstance(count, (int, np.integer)) or count < 1:
        raise ValueError(f"count must be an integer >= 1, got {count!r}")
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise ValueError(f"seed must be a non-negative integer, got {seed!r}")
    cats = tuple(CATEGORIES if categories is None else categories)
    if not cats:
        raise ValueError(f"categories is empty; valid categories: {', '.join(CATEGORIES)}")
    for c in cats:
        _check_category(c)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    objects = [
        make_object(cats[i % len(cats)], MODEL_ID_BASE + i, np.random.default_rng([int(seed), i]), out)
        for i in range(int(count))
    ]
    truth = {
        "generator": "opdsynth.assets.procedural",
        "seed": int(seed),
        "frame": "object frame as SAPIEN loads mobility.urdf: z up, front -x, metres",
        "objects": [
            {
                "model_id": o.model_id,
                "category": o.category,
                "path": o.path.name,
                "parts": [asdict(p) for p in o.parts],
                "distractor_links": list(o.distractor_links),
            }
            for o in objects
        ],
    }
    (out / TRUTH_FILE).write_text(json.dumps(truth, indent=1) + "\n")
    return objects


def read_truth(out_dir: Path) -> list[GeneratedObject]:
    """Read ``generated_truth.json`` written by ``make_objects`` back into dataclasses."""
    out = Path(out_dir)
    data = json.loads((out / TRUTH_FILE).read_text())
    objects = []
    for o in data["objects"]:
        parts = tuple(
            GeneratedPart(**{**p, "axis_obj": tuple(p["axis_obj"]), "origin_obj": tuple(p["origin_obj"])})
            for p in o["parts"]
        )
        objects.append(
            GeneratedObject(o["model_id"], o["category"], out / o["path"], parts, tuple(o["distractor_links"]))
        )
    return objects
