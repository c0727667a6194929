"""Relabel PartNet-Mobility parts as drawer/door/lid, find closed states, split by object.

Pass one is automatic (a per-category label table, `assets_manifest/label_table.json`); pass two merges a
human overrides file. Pure given the object folders: no SAPIEN.
"""

from __future__ import annotations

import json
import os
import zlib
from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from .assets import AssetError, ObjectAsset, load_object
from .manifest import PART_LABELS, SPLITS, ExcludedLink, Failure, Manifest, ObjectRecord, PartRecord

DEFAULT_LABEL_TABLE = Path(__file__).resolve().parent.parent / "assets_manifest" / "label_table.json"
SPLIT_RATIOS = (0.70, 0.15, 0.15)
OVERRIDE_ACTIONS = ("accept", "reject", "relabel", "set_closed")


@dataclass(frozen=True)
class LabelTable:
    categories: dict[str, dict[str, str]]
    revolute_label: dict[str, str]

    def revolute_label_for(self, category: str) -> str:
        return self.revolute_label.get(category, self.revolute_label.get("default", "door"))


def load_label_table(path: Path | None = None) -> LabelTable:
    path = Path(path or DEFAULT_LABEL_TABLE)
    d = json.loads(path.read_text())
    for cat, mapping in d["categories"].items():
        for raw, label in mapping.items():
            if label not in (*PART_LABELS, "by_motion"):
                raise ValueError(f"{path}: {cat}.{raw} maps to {label!r}; valid: {PART_LABELS + ('by_motion',)}")
    return LabelTable(d["categories"], d.get("revolute_label", {"default": "door"}))


@dataclass(frozen=True)
class Override:
    model_id: int
    link: str
    action: str  # accept | reject | relabel | set_closed
    label: str | None = None
    closed_value: float | None = None
    note: str = ""


def load_overrides(path: Path) -> list[Override]:
    """Overrides file: {"decisions": [{"model_id", "link", "action", "label"?, "closed_value"?, "note"?}]}."""
    path = Path(path)
    try:
        d = json.loads(path.read_text())
    except (OSError, json.JSONDecodeError) as e:
        raise ValueError(f"overrides {path}: cannot read: {e}") from None
    out = []
    for i, e in enumerate(d.get("decisions", [])):
        action = e.get("action")
        if action not in OVERRIDE_ACTIONS:
            raise ValueError(f"overrides {path}: decision {i}: action {action!r}; valid: {OVERRIDE_ACTIONS}")
        label = e.get("label")
        if label is not None and label not in PART_LABELS:
            raise ValueError(f"overrides {path}: decision {i}: label {label!r}; valid: {PART_LABELS}")
        if action == "relabel" and label is None:
            raise ValueError(f"overrides {path}: decision {i}: 'relabel' needs a label")
        cv = e.get("closed_value")
        if action == "set_closed" and cv is None:
            raise ValueError(f"overrides {path}: decision {i}: 'set_closed' needs a closed_value")
        out.append(
            Override(
                int(e["model_id"]),
                str(e["link"]),
                action,
                label,
                None if cv is None else float(cv),
                str(e.get("note", "")),
            )
        )
    return out


# ------------------------------------------------------------------------------------------------------
# Pass one


def classify_link(asset: ObjectAsset, link_name: str, table: LabelTable) -> tuple[str | None, str]:
    """(label, reason) for one moving link: its joint name, semantics label, then part names, in order."""
    mapping = table.categories.get(asset.category)
    link = asset.link(link_name)
    if mapping is None:
        return None, f"category {asset.category!r} has no openable labels; known: {sorted(table.categories)}"
    joint = asset.joint_of_child(link_name)
    for raw in link.raw_labels:
        label = mapping.get(raw)
        if label == "by_motion":
            label = "drawer" if joint.type == "prismatic" else table.revolute_label_for(asset.category)
        if label:
            return label, f"raw label {raw!r} is openable for {asset.category}"
    return None, f"raw labels {list(link.raw_labels)} are not openable for {asset.category}"


def closed_value_from_geometry(asset: ObjectAsset, joint_name: str, samples: int = 25) -> float | None:
    """The joint value at which the part sits most inside the bounding box of the static body.

    None when the body has no geometry to compare with. Other joints stay at their lower limits.
    """
    moving = {link for j in asset.moving_joints for link in asset.subtree(j.child)}
    body = tuple(link.name for link in asset.links if link.name not in moving)
    qpos = {j.name: j.lower for j in asset.moving_joints}
    body_pts = asset.points_obj(qpos, body)
    if len(body_pts) == 0:
        return None
    lo, hi = body_pts.min(0), body_pts.max(0)
    joint = next(j for j in asset.joints if j.name == joint_name)
    links = asset.subtree(joint.child)
    values = np.linspace(joint.lower, joint.upper, samples)
    scores = []
    for v in values:
        pts = asset.points_obj({**qpos, joint_name: float(v)}, links)
        if len(pts) == 0:
            return None
        outside = np.maximum(np.maximum(lo - pts, pts - hi), 0.0)
        scores.append(float(np.linalg.norm(outside, axis=1).mean()))
    scores = np.array(scores)
    tol = 1e-3 * float(np.linalg.norm(hi - lo))
    best = np.flatnonzero(scores <= scores.min() + tol)
    return float(values[best[0]])  # the lowest value among equally good ones


def relabel_object(
    asset: ObjectAsset, table: LabelTable, data_root: Path, folder: Path | None = None
) -> ObjectRecord:
    """Pass one for one object; the split is filled in later ("" here). `folder` is the object's folder as
    found under the data root (it may be a symlink; the record keeps that name, not its target)."""
    parts, excluded, flags = [], [], []
    for joint in asset.moving_joints:
        link = asset.link(joint.child)
        label, reason = classify_link(asset, joint.child, table)
        if label is None:
            excluded.append(ExcludedLink(link.name, joint.name, link.raw_labels, reason))
            continue
        if link.part_id is None:
            excluded.append(
                ExcludedLink(
                    link.name,
                    joint.name,
                    link.raw_labels,
                    f"link name {link.name!r} is not link_N, so it has no part id",
                )
            )
            continue
        if joint.upper - joint.lower <= 1e-6:
            excluded.append(
                ExcludedLink(
                    link.name,
                    joint.name,
                    link.raw_labels,
                    f"degenerate limits [{joint.lower}, {joint.upper}]: the part cannot move",
                )
            )
            continue
        decisions = [f"label {label}: {reason}", f"closed {joint.lower:.6g}: the URDF lower limit"]
        geo = closed_value_from_geometry(asset, joint.name)
        if geo is not None and abs(geo - joint.lower) > 0.1 * (joint.upper - joint.lower):
            flags.append(
                f"{link.name}: geometry puts the closed state at {geo:.4g}, the URDF lower limit is "
                f"{joint.lower:.4g}; using the lower limit (override with set_closed)"
            )
        mv2 = asset.mobility_v2_limits.get(link.name)
        if mv2 is not None:
            lo2, hi2 = sorted(mv2)
            if abs(lo2 - joint.lower) > 1e-3 or abs(hi2 - joint.upper) > 1e-3:
                note = (
                    f"{link.name}: mobility_v2.json limits [{lo2:.4g}, {hi2:.4g}] differ from mobility.urdf "
                    f"[{joint.lower:.4g}, {joint.upper:.4g}]; using the URDF (what the renderer loads)"
                )
                flags.append(note)
        parts.append(
            PartRecord(
                part_id=link.part_id,
                link=link.name,
                joint=joint.name,
                raw_labels=link.raw_labels,
                label=label,
                joint_type=joint.type,
                axis_obj=joint.axis_obj,
                origin_obj=joint.origin_obj,
                lower=joint.lower,
                upper=joint.upper,
                closed_value=joint.lower,
                open_value=joint.upper,
                links=asset.subtree(link.name),
                decisions=tuple(decisions),
            )
        )
    return _with_bbox(
        asset,
        ObjectRecord(
            asset.model_id,
            asset.category,
            "",
            _relpath(folder if folder is not None else asset.root, data_root),
            tuple(parts),
            tuple(excluded),
            tuple(flags),
            (0.0,) * 3,
            (0.0,) * 3,
            0.0,
        ),
    )


def _with_bbox(asset: ObjectAsset, rec: ObjectRecord) -> ObjectRecord:
    lo, hi = asset.bbox_obj({j.name: j.lower for j in asset.moving_joints} | rec.closed_qpos())
    return replace(
        rec,
        bbox_min_obj=tuple(map(float, lo)),
        bbox_max_obj=tuple(map(float, hi)),
        diagonal=float(np.linalg.norm(hi - lo)),
    )


def _relpath(path: Path, root: Path) -> str:
    path, root = Path(os.path.abspath(path)), Path(os.path.abspath(root))  # lexical: symlinks stay as named
    try:
        return str(path.relative_to(root))
    except ValueError:
        return str(path)


# ------------------------------------------------------------------------------------------------------
# Pass two


def apply_overrides(
    asset: ObjectAsset, rec: ObjectRecord, overrides: Sequence[Override], table: LabelTable
) -> ObjectRecord:
    parts = {p.link: p for p in rec.parts}
    excluded = {e.link: e for e in rec.excluded}
    for o in overrides:
        tag = f"override {o.action}" + (f" ({o.note})" if o.note else "")
        if o.link not in parts and o.link not in excluded:
            raise ValueError(
                f"override for model {o.model_id}: link {o.link!r} is not a moving link; "
                f"moving links: {sorted([*parts, *excluded])}"
            )
        if o.action == "reject":
            if o.link in parts:
                p = parts.pop(o.link)
                excluded[o.link] = ExcludedLink(p.link, p.joint, p.raw_labels, f"rejected by reviewer: {tag}")
            continue
        if o.link in excluded and o.action in ("accept", "relabel"):
            e = excluded.pop(o.link)
            joint = next(j for j in asset.joints if j.name == e.joint)
            label = o.label or (
                "drawer" if joint.type == "prismatic" else table.revolute_label_for(asset.category)
            )
            parts[o.link] = PartRecord(
                asset.link(o.link).part_id,
                o.link,
                joint.name,
                e.raw_labels,
                label,
                joint.type,
                joint.axis_obj,
                joint.origin_obj,
                joint.lower,
                joint.upper,
                joint.lower,
                joint.upper,
                asset.subtree(o.link),
                (f"label {label}: {tag} (was excluded: {e.reason})",),
            )
            continue
        if o.link not in parts:
            raise ValueError(
                f"override {o.action} for model {o.model_id}: link {o.link!r} is excluded; accept it first"
            )
        p = parts[o.link]
        if o.action in ("accept", "relabel"):
            label = o.label or p.label
            parts[o.link] = replace(p, label=label, decisions=(*p.decisions, f"label {label}: {tag}"))
        elif o.action == "set_closed":
            lo, hi = p.lower, p.upper
            if not lo - 1e-6 <= o.closed_value <= hi + 1e-6:
                raise ValueError(
                    f"override set_closed for model {o.model_id} {o.link}: closed_value "
                    f"{o.closed_value} is outside the limits [{lo}, {hi}]"
                )
            far = hi if abs(hi - o.closed_value) >= abs(o.closed_value - lo) else lo
            parts[o.link] = replace(
                p,
                closed_value=o.closed_value,
                open_value=far,
                decisions=(*p.decisions, f"closed {o.closed_value:.6g}: {tag}"),
            )
    ordered = tuple(sorted(parts.values(), key=lambda p: p.part_id))
    return _with_bbox(asset, replace(rec, parts=ordered, excluded=tuple(excluded[k] for k in sorted(excluded))))


# ------------------------------------------------------------------------------------------------------
# Splits and the batch


def assign_splits(objects: Sequence[tuple[int, str]], seed: int, ratios=SPLIT_RATIOS) -> dict[int, str]:
    """Deterministic object-level splits, stratified by category.

    Objects are shuffled within each category (a seeded permutation), the categories laid end to end, and
    each object goes to the split furthest below its running quota, so every category is spread over the
    splits in proportion and the totals follow `ratios`.
    """
    by_cat: dict[str, list[int]] = {}
    for model_id, cat in objects:
        by_cat.setdefault(cat, []).append(model_id)
    order = []
    for cat in sorted(by_cat):
        ids = sorted(by_cat[cat])
        rng = np.random.default_rng([seed, zlib.crc32(cat.encode())])
        order.extend(ids[i] for i in rng.permutation(len(ids)))
    counts = [0, 0, 0]
    out = {}
    for i, model_id in enumerate(order):
        deficits = [ratios[k] * (i + 1) - counts[k] for k in range(3)]
        k = int(np.argmax(deficits))
        counts[k] += 1
        out[model_id] = SPLITS[k]
    return out


def find_object_dirs(data_root: Path, ids: Sequence[int] | None = None) -> list[Path]:
    data_root = Path(data_root)
    if not data_root.is_dir():
        raise ValueError(f"data root {data_root} is not a directory")
    if ids is not None:
        return [data_root / str(i) for i in ids]
    return sorted((p for p in data_root.iterdir() if p.is_dir() and p.name.isdigit()), key=lambda p: int(p.name))


def relabel_parts(
    data_root: Path,
    ids: Sequence[int] | None = None,
    overrides_path: Path | None = None,
    table_path: Path | None = None,
    seed: int = 0,
    on_object: Callable[[str, str | None], None] | None = None,
) -> Manifest:
    """Both passes over a data root. A bad object is recorded as a failure and the batch goes on."""
    table = load_label_table(table_path)
    overrides = load_overrides(overrides_path) if overrides_path else []
    records, failures = [], []
    for folder in find_object_dirs(data_root, ids):
        try:
            asset = load_object(folder)
            rec = relabel_object(asset, table, data_root, folder)
            mine = [o for o in overrides if o.model_id == asset.model_id]
            if mine:
                rec = apply_overrides(asset, rec, mine, table)
            if not rec.parts:
                rec = replace(rec, flags=(*rec.flags, "no openable part: the renderer will skip this object"))
            records.append(rec)
            if on_object:
                on_object(folder.name, None)
        except (AssetError, OSError) as e:
            failures.append(Failure(folder.name, str(e)))
            if on_object:
                on_object(folder.name, str(e))
    known = {r.model_id for r in records}
    stray = sorted({o.model_id for o in overrides} - known)
    notes = (f"overrides name objects not in this batch: {stray}",) if stray else ()
    splits = assign_splits([(r.model_id, r.category) for r in records if r.parts], seed)
    records = [replace(r, split=splits.get(r.model_id, "none")) for r in records]
    return Manifest(
        str(data_root),
        tuple(records),
        tuple(failures),
        seed,
        str(overrides_path) if overrides_path else None,
        notes,
    )
