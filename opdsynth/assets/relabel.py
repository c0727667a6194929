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

from opdsynth.assets.coverage import BROKEN
from opdsynth.assets.manifest import (
    CLOSED_FLAG,
    PART_LABELS,
    SPLITS,
    ExcludedLink,
    Failure,
    HeldJoint,
    Manifest,
    ObjectRecord,
    PartRecord,
)
from opdsynth.assets.partnet import AssetError, Joint, ObjectAsset, load_object

DEFAULT_LABEL_TABLE = Path(__file__).resolve().parents[2] / "assets_manifest" / "label_table.json"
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


# The geometric closed-state check, as fractions of the static body's box diagonal: a part "sits flush" at a
# limit when its vertices lie on average at most FLUSH outside the body's box, and is "clearly out" at the other
# limit when they lie at least CLEAR outside it and CLEAR_RATIO times further than at the flush end.
FLUSH_FRACTION = 0.1
CLEAR_FRACTION = 0.05
CLEAR_RATIO = 2.5


@dataclass(frozen=True)
class ClosedEvidence:
    """What the geometry says about where a part is closed."""

    outside_lower_m: float  # mean distance of the part's vertices outside the body's box, part at lower
    outside_upper_m: float  # the same at the upper limit
    best_value: float  # the sampled joint value where the part sits most inside the box (lowest of ties)
    body_diagonal_m: float

    @property
    def flush_end(self) -> str | None:
        """'lower' or 'upper' when the geometry is decisive (flush at that end, clearly out at the other)."""
        flush, clear = FLUSH_FRACTION * self.body_diagonal_m, CLEAR_FRACTION * self.body_diagonal_m
        for end, here, there in (
            ("lower", self.outside_lower_m, self.outside_upper_m),
            ("upper", self.outside_upper_m, self.outside_lower_m),
        ):
            if here <= flush and there >= max(clear, CLEAR_RATIO * here):
                return end
        return None


def closed_state_evidence(asset: ObjectAsset, joint_name: str, samples: int = 25) -> ClosedEvidence | None:
    """How far the part sticks out of the static body's bounding box along its range.

    None when the body or the part has no geometry to compare. Other joints stay at their rest values.
    """
    moving = {link for j in asset.moving_joints for link in asset.subtree(j.child)}
    body = tuple(link.name for link in asset.links if link.name not in moving)
    qpos = asset.rest_qpos()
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
    diagonal = float(np.linalg.norm(hi - lo))
    best = np.flatnonzero(scores <= scores.min() + 1e-3 * diagonal)
    return ClosedEvidence(float(scores[0]), float(scores[-1]), float(values[best[0]]), diagonal)


def closed_value_from_geometry(asset: ObjectAsset, joint_name: str, samples: int = 25) -> float | None:
    """The joint value at which the part sits most inside the bounding box of the static body."""
    ev = closed_state_evidence(asset, joint_name, samples)
    return None if ev is None else ev.best_value


@dataclass(frozen=True)
class ClosedDecision:
    closed_value: float
    open_value: float
    closed_by: str  # urdf_lower | geometry
    evidence: ClosedEvidence | None
    decision: str  # for the part's decisions
    flag: str | None  # for the reviewer


def decide_closed_state(asset: ObjectAsset, joint, link_name: str) -> ClosedDecision:
    """The geometry's end where it is decisive; otherwise the URDF lower limit, flagged when geometry disagrees."""
    ev = closed_state_evidence(asset, joint.name)
    lower, upper = joint.lower, joint.upper
    end = ev.flush_end if ev is not None else None
    if ev is not None:
        seen = f"{ev.outside_lower_m:.3g} m at the lower limit, {ev.outside_upper_m:.3g} m at the upper"
    if end == "upper":
        return ClosedDecision(
            upper,
            lower,
            "geometry",
            ev,
            f"closed {upper:.6g}: geometry, the URDF upper limit (the part sits flush with the body there and "
            f"clearly out at the lower limit; outside the body box: {seen})",
            f"{link_name}: {CLOSED_FLAG} at the URDF upper limit {upper:.4g}, decided by geometry ({seen})",
        )
    if end == "lower":
        return ClosedDecision(
            lower,
            upper,
            "geometry",
            ev,
            f"closed {lower:.6g}: geometry agrees with the URDF lower limit ({seen})",
            None,
        )
    why = "no body geometry to compare" if ev is None else f"outside the body box: {seen}"
    best = "" if ev is None else f", the geometry's best fit is {ev.best_value:.4g}"
    flag = (
        f"{link_name}: {CLOSED_FLAG} not decided by geometry ({why}{best}); using the URDF lower limit "
        f"{lower:.4g} (correct it with set_closed)"
    )
    return ClosedDecision(lower, upper, "urdf_lower", ev, f"closed {lower:.6g}: the URDF lower limit; {why}", flag)


def _exclusion(asset: ObjectAsset, joint, table: LabelTable) -> tuple[str | None, str, str | None, str | None]:
    """(label, the label's reason, exclusion reason, flag) of one moving link: an exclusion reason means it is
    held, not annotated."""
    link = asset.link(joint.child)
    label, reason = classify_link(asset, joint.child, table)
    if joint.is_continuous:
        if label is not None:
            why = (
                f"{reason}, but its joint {joint.name!r} is continuous (unbounded rotation): it has no range "
                f"to annotate, so it is held at {joint.rest_value:g} rad"
            )
            return label, reason, why, f"{link.name}: openable label on a continuous joint, excluded: {why}"
        why = f"continuous joint {joint.name!r} (a knob, dial, wheel or turntable): not an openable part"
        return None, reason, why, None
    if label is None:
        return None, reason, reason, None
    if link.part_id is None:
        return label, reason, f"link name {link.name!r} is not link_N, so it has no part id", None
    if joint.upper - joint.lower <= 1e-6:
        return label, reason, f"degenerate limits [{joint.lower}, {joint.upper}]: the part cannot move", None
    return label, reason, None, None


def _part_record(asset: ObjectAsset, joint, label: str, reason: str) -> tuple[PartRecord, list[str]]:
    link = asset.link(joint.child)
    closed = decide_closed_state(asset, joint, link.name)
    flags = [closed.flag] if closed.flag else []
    mv2 = asset.mobility_v2_limits.get(link.name)
    if mv2 is not None:
        lo2, hi2 = sorted(mv2)
        if abs(lo2 - joint.lower) > 1e-3 or abs(hi2 - joint.upper) > 1e-3:
            flags.append(
                f"{link.name}: mobility_v2.json limits [{lo2:.4g}, {hi2:.4g}] differ from mobility.urdf "
                f"[{joint.lower:.4g}, {joint.upper:.4g}]; using the URDF (what the renderer loads)"
            )
    ev = closed.evidence
    part = PartRecord(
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
        closed_value=closed.closed_value,
        open_value=closed.open_value,
        links=asset.rigid_subtree(link.name),
        decisions=(f"label {label}: {reason}", closed.decision),
        closed_by=closed.closed_by,
        outside_at_limits_m=None if ev is None else (ev.outside_lower_m, ev.outside_upper_m),
    )
    return part, flags


def relabel_object(
    asset: ObjectAsset, table: LabelTable, data_root: Path, folder: Path | None = None
) -> ObjectRecord:
    """Pass one for one object; the split is filled in later ("" here). `folder` is the object's folder as
    found under the data root (it may be a symlink; the record keeps that name, not its target).

    Every moving link is either a part or excluded with its reason and held at its rest value in every render
    (continuous joints at 0 rad, the others at their lower limit)."""
    parts, excluded, held, flags = [], [], [], []
    for joint in asset.moving_joints:
        link = asset.link(joint.child)
        label, reason, why_not, flag = _exclusion(asset, joint, table)
        if flag:
            flags.append(flag)
        if why_not is not None:
            excluded.append(ExcludedLink(link.name, joint.name, link.raw_labels, why_not))
            held.append(HeldJoint(joint.name, link.name, joint.type, joint.rest_value))
            continue
        part, part_flags = _part_record(asset, joint, label, reason)
        parts.append(part)
        flags.extend(part_flags)
    flags.extend(_fixed_openable_flags(asset, table))
    record = ObjectRecord(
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
        tuple(held),
    )
    return _with_bbox(asset, record)


def fixed_openable_joints(asset: ObjectAsset, table: LabelTable) -> list[tuple[Joint, str, str]]:
    """(joint, label, the label's reason) of each link that semantics.txt says moves (hinge or slider) and whose
    label is openable, but that a fixed joint holds to the static body (not inside a moving link's rigid
    subtree): it looks like a part in every image but is never annotated (assets whose movable joints were made
    fixed, e.g. GenSim2's copies of PartNet-Mobility objects)."""
    moving = {name for j in asset.moving_joints for name in asset.rigid_subtree(j.child)}
    out = []
    for joint in asset.joints:
        if joint.is_moving or joint.child in moving:
            continue
        if asset.link(joint.child).semantics_joint not in ("hinge", "slider"):
            continue  # the body and what is fixed to it in PartNet-Mobility too
        label, reason = classify_link(asset, joint.child, table)
        if label is not None:
            out.append((joint, label, reason))
    return out


def _fixed_openable_flags(asset: ObjectAsset, table: LabelTable) -> list[str]:
    """A flag per `fixed_openable_joints` link: a detector that finds it is charged a false positive."""
    return [
        f"{joint.child}: openable label on a fixed joint {joint.name!r} ({reason}): visible in every image but "
        "never annotated, so a detector that finds it is charged a false positive"
        for joint, _, reason in fixed_openable_joints(asset, table)
    ]


def _with_bbox(asset: ObjectAsset, rec: ObjectRecord) -> ObjectRecord:
    lo, hi = asset.bbox_obj(asset.rest_qpos() | rec.closed_qpos())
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
    held = {h.joint: h for h in rec.held}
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
                joint = next(j for j in asset.joints if j.name == p.joint)
                held[p.joint] = HeldJoint(joint.name, p.link, joint.type, joint.rest_value)
            continue
        if o.link in excluded and o.action in ("accept", "relabel"):
            e = excluded.pop(o.link)
            joint = next(j for j in asset.joints if j.name == e.joint)
            if joint.is_continuous or asset.link(o.link).part_id is None:
                raise ValueError(
                    f"override {o.action} for model {o.model_id}: link {o.link!r} cannot be a part: {e.reason}"
                )
            label = o.label or (
                "drawer" if joint.type == "prismatic" else table.revolute_label_for(asset.category)
            )
            part, _ = _part_record(asset, joint, label, f"{tag} (was excluded: {e.reason})")
            parts[o.link] = part
            held.pop(joint.name, None)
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
                closed_by="override",
            )
    ordered = tuple(sorted(parts.values(), key=lambda p: p.part_id))
    rec = replace(
        rec,
        parts=ordered,
        excluded=tuple(excluded[k] for k in sorted(excluded)),
        held=tuple(held[k] for k in sorted(held)),
    )
    return _with_bbox(asset, rec)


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


def _category_of(folder: Path) -> str:
    """meta.json's model_cat of a folder that failed to load, for the coverage table; '?' when unreadable."""
    try:
        cat = json.loads((Path(folder) / "meta.json").read_text(encoding="utf-8")).get("model_cat")
    except (OSError, ValueError, AttributeError):
        return "?"
    return cat if isinstance(cat, str) and cat else "?"


def find_object_dirs(data_root: Path, ids: Sequence[int] | None = None) -> list[Path]:
    data_root = Path(data_root)
    if not data_root.is_dir():
        raise ValueError(f"data root {data_root} is not a directory")
    if ids is not None:
        return [data_root / str(i) for i in ids]
    found = sorted((p for p in data_root.iterdir() if p.is_dir() and p.name.isdigit()), key=lambda p: int(p.name))
    if not found:
        raise ValueError(f"data root {data_root} has no object folders (named by PartNet-Mobility model id)")
    return found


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
            reason = BROKEN if isinstance(e, AssetError) else "unreadable"
            failures.append(Failure(folder.name, str(e), _category_of(folder), reason))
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
