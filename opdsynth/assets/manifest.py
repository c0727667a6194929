"""The assets manifest: which parts of which objects are openable, their labels, closed states and splits.

Written by `opdsynth relabel-parts`, read by `opdsynth render`. JSON appears only in `save`/`load`.
"""

from __future__ import annotations

import csv
import io
import json
import os
from collections import Counter
from dataclasses import asdict, dataclass, field
from pathlib import Path

from opdsynth.assets.coverage import NO_PART, CoverageRow, coverage_markdown, coverage_rows

PART_LABELS = ("drawer", "door", "lid")
SPLITS = ("train", "valid", "test")
MANIFEST_VERSION = 2  # 2: continuous and other held joints, closed state from geometry, failure reasons
CLOSED_BY = ("urdf_lower", "geometry", "override")
CLOSED_FLAG = (
    "closed state"  # flags about a closed state say this after the link name: the review shows them first
)


@dataclass(frozen=True)
class PartRecord:
    part_id: int  # N of link_N: the part id in image names
    link: str
    joint: str
    raw_labels: tuple[str, ...]
    label: str  # drawer | door | lid
    joint_type: str  # revolute | prismatic
    axis_obj: tuple[float, float, float]  # unit, object frame, all parts closed
    origin_obj: tuple[float, float, float]  # metres, object frame, all parts closed
    lower: float  # URDF limits (rad or m), as SAPIEN loads them
    upper: float
    closed_value: float
    open_value: float  # the far limit from closed: "fully open"
    links: tuple[str, ...]  # every link that moves with the part
    decisions: tuple[str, ...] = ()  # how label and closed value were decided, overrides included
    closed_by: str = "urdf_lower"  # urdf_lower | geometry | override
    # evidence of the geometric check: mean distance (m) of the part's vertices outside the static body's
    # box with the part at its lower and at its upper limit; None when the body has no geometry
    outside_at_limits_m: tuple[float, float] | None = None

    @property
    def range(self) -> float:
        return self.open_value - self.closed_value


@dataclass(frozen=True)
class HeldJoint:
    """A moving joint that is not annotated (knob, wheel, button, handle, ...): held at `value` in every render."""

    joint: str
    link: str
    type: str  # continuous | revolute | prismatic
    value: float  # rad or m: 0 on a continuous joint, the lower limit otherwise

    @property
    def continuous(self) -> bool:
        return self.type == "continuous"


@dataclass(frozen=True)
class ExcludedLink:
    link: str
    joint: str
    raw_labels: tuple[str, ...]
    reason: str


@dataclass(frozen=True)
class ObjectRecord:
    model_id: int
    category: str
    split: str
    path: str  # object folder relative to the manifest's data root
    parts: tuple[PartRecord, ...]
    excluded: tuple[ExcludedLink, ...]
    flags: tuple[str, ...]  # things a reviewer should look at
    bbox_min_obj: tuple[float, float, float]  # all parts closed, metres
    bbox_max_obj: tuple[float, float, float]
    diagonal: float
    held: tuple[HeldJoint, ...] = ()  # every moving joint that is not a part, at its rest value

    def closed_qpos(self) -> dict[str, float]:
        return {p.joint: p.closed_value for p in self.parts}

    def rest_qpos(self) -> dict[str, float]:
        """The joints that are not parts, at the values they are held at."""
        return {h.joint: h.value for h in self.held}


@dataclass(frozen=True)
class Failure:
    object: str
    error: str
    category: str = "?"  # meta.json model_cat when it could be read
    reason: str = "broken file"  # the coverage table's column: broken file | unreadable


@dataclass(frozen=True)
class Manifest:
    data_root: str
    objects: tuple[ObjectRecord, ...]
    failures: tuple[Failure, ...] = ()
    seed: int = 0
    overrides_file: str | None = None
    notes: tuple[str, ...] = field(default=())

    def object(self, model_id: int) -> ObjectRecord:
        for o in self.objects:
            if o.model_id == model_id:
                return o
        raise KeyError(f"model {model_id} is not in the manifest; it has {[o.model_id for o in self.objects]}")

    def coverage(self) -> list[CoverageRow]:
        """Per category: objects found, kept (an openable part), dropped by reason (no part, broken file)."""
        outcomes = [(o.category, None if o.parts else NO_PART) for o in self.objects]
        outcomes += [(f.category, f.reason) for f in self.failures]
        return coverage_rows(outcomes)

    # ---- output --------------------------------------------------------------------------------------
    def to_json(self) -> dict:
        return {"version": MANIFEST_VERSION, **asdict(self)}

    def save(self, path: Path) -> list[Path]:
        """Write the manifest JSON, the opdParts.csv-style CSV and the per-category table beside it."""
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        _atomic_write(path, json.dumps(self.to_json(), indent=1) + "\n")
        csv_path, md_path = path.with_suffix(".csv"), path.with_suffix(".md")
        _atomic_write(csv_path, self.parts_csv())
        _atomic_write(md_path, self.table_markdown())
        return [path, csv_path, md_path]

    def parts_csv(self) -> str:
        """OPD's opdParts.csv columns: model_cat,model_id,part_id,part_label,close_state."""
        buf = io.StringIO()
        w = csv.writer(buf, lineterminator="\n")
        w.writerow(["model_cat", "model_id", "part_id", "part_label", "close_state"])
        for o in self.objects:
            for p in o.parts:
                w.writerow([o.category, o.model_id, p.part_id, p.label, repr(float(p.closed_value))])
        return buf.getvalue()

    def table_rows(self) -> list[dict]:
        rows = {}
        for o in self.objects:
            r = rows.setdefault(o.category, Counter())
            r["objects"] += 1
            r[o.split] += 1
            for p in o.parts:
                r["parts"] += 1
                r[p.label] += 1
        return [
            {"category": c, **{k: rows[c][k] for k in ("objects", *SPLITS, "parts", *PART_LABELS)}}
            for c in sorted(rows)
        ]

    def table_markdown(self) -> str:
        cols = ("objects", *SPLITS, "parts", *PART_LABELS)
        lines = ["| category | " + " | ".join(cols) + " |", "|---" * (len(cols) + 1) + "|"]
        total = Counter()
        for r in self.table_rows():
            lines.append(f"| {r['category']} | " + " | ".join(str(r[c]) for c in cols) + " |")
            total.update({c: r[c] for c in cols})
        lines.append("| **total** | " + " | ".join(str(total[c]) for c in cols) + " |")
        lines += ["", "Coverage (objects found, kept, dropped by reason):", "", coverage_markdown(self.coverage())]
        if self.failures:
            lines += ["", f"{len(self.failures)} object(s) failed:"]
            lines += [f"- {f.object}: {f.error}" for f in self.failures]
        return "\n".join(lines) + "\n"


class ManifestError(ValueError):
    """A manifest that cannot be used: the message names the file, the object, the field and the bad value."""


JOINT_TYPES = ("revolute", "prismatic")
HELD_TYPES = ("continuous", "revolute", "prismatic")
_MISSING = object()


@dataclass(frozen=True)
class _Fields:
    """One JSON object of a manifest file and where it sits in it ('object 7179, part 2'), read field by field:
    a missing or mistyped field raises a ManifestError that names the file, the place, the field and the value."""

    path: Path
    where: str
    data: dict

    def error(self, key: str, problem: str) -> ManifestError:
        at = f", {self.where}" if self.where else ""
        return ManifestError(f"manifest {self.path}{at}: field {key!r} {problem}")

    def raw(self, key: str, default=_MISSING):
        if key in self.data:
            return self.data[key]
        if default is _MISSING:
            raise self.error(key, "is missing")
        return default

    def integer(self, key: str, default=_MISSING) -> int:
        v = self.raw(key, default)
        if isinstance(v, bool) or not isinstance(v, int):
            raise self.error(key, f"must be an integer, got {_shown(v)}")
        return v

    def number(self, key: str) -> float:
        v = self.raw(key)
        if not _is_number(v):
            raise self.error(key, f"must be a number, got {_shown(v)}")
        return float(v)

    def text(self, key: str, choices: tuple[str, ...] | None = None, default=_MISSING) -> str:
        v = self.raw(key, default)
        if not isinstance(v, str):
            raise self.error(key, f"must be a string, got {_shown(v)}")
        if choices is not None and v not in choices:
            raise self.error(key, f"is {v!r}; valid: {', '.join(choices)}")
        return v

    def optional_str(self, key: str) -> str | None:
        return None if self.raw(key, None) is None else self.text(key)

    def floats(self, key: str, n: int) -> tuple[float, ...]:
        v = self.raw(key)
        if not isinstance(v, list) or len(v) != n or not all(_is_number(x) for x in v):
            raise self.error(key, f"must be a list of {n} numbers, got {_shown(v)}")
        return tuple(float(x) for x in v)

    def strs(self, key: str, default=_MISSING) -> tuple[str, ...]:
        v = self.raw(key, default)
        if not isinstance(v, (list, tuple)) or not all(isinstance(x, str) for x in v):
            raise self.error(key, f"must be a list of strings, got {_shown(v)}")
        return tuple(v)

    def records(self, key: str, name: str, default=_MISSING) -> list[_Fields]:
        """The list of JSON objects under `key`, each placed as '<where>, <name> #i'."""
        v = self.raw(key, default)
        if not isinstance(v, list):
            raise self.error(key, f"must be a list, got {_shown(v)}")
        prefix = f"{self.where}, " if self.where else ""
        out = []
        for i, item in enumerate(v):
            if not isinstance(item, dict):
                raise self.error(key, f"item {i} must be a JSON object, got {_shown(item)}")
            out.append(_Fields(self.path, f"{prefix}{name} #{i}", item))
        return out

    def at(self, where: str) -> _Fields:
        return _Fields(self.path, where, self.data)


def _is_number(v) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool)


def _shown(v) -> str:
    text = json.dumps(v) if not isinstance(v, tuple) else repr(v)
    return text if len(text) <= 60 else text[:57] + "..."


def load_manifest(path: Path) -> Manifest:
    """Read a manifest written by `Manifest.save`; every field is checked (ManifestError, a ValueError)."""
    path = Path(path)
    try:
        d = json.loads(path.read_text())
    except (OSError, json.JSONDecodeError) as e:
        raise ManifestError(f"manifest {path}: cannot read: {e}") from None
    if not isinstance(d, dict):
        raise ManifestError(f"manifest {path}: expected a JSON object, got {_shown(d)}")
    if d.get("version") != MANIFEST_VERSION:
        raise ManifestError(
            f"manifest {path}: version {d.get('version')!r}, expected {MANIFEST_VERSION}: "
            "re-run `opdsynth relabel-parts` on its data root"
        )
    top = _Fields(path, "", d)
    return Manifest(
        top.text("data_root"),
        tuple(_object_from(o) for o in top.records("objects", "object")),
        tuple(_failure_from(f) for f in top.records("failures", "failure", default=[])),
        top.integer("seed", default=0),
        top.optional_str("overrides_file"),
        top.strs("notes", default=()),
    )


def _object_from(o: _Fields) -> ObjectRecord:
    model_id = o.integer("model_id")
    o = o.at(f"object {model_id}")
    return ObjectRecord(
        model_id,
        o.text("category"),
        o.text("split", (*SPLITS, "none")),  # none: no openable part
        o.text("path"),
        tuple(_part_from(p) for p in o.records("parts", "part")),
        tuple(
            ExcludedLink(e.text("link"), e.text("joint"), e.strs("raw_labels"), e.text("reason"))
            for e in o.records("excluded", "excluded link")
        ),
        o.strs("flags"),
        o.floats("bbox_min_obj", 3),
        o.floats("bbox_max_obj", 3),
        o.number("diagonal"),
        tuple(
            HeldJoint(h.text("joint"), h.text("link"), h.text("type", HELD_TYPES), h.number("value"))
            for h in o.records("held", "held joint")
        ),
    )


def _part_from(p: _Fields) -> PartRecord:
    part_id = p.integer("part_id")
    p = p.at(p.where.rsplit(", ", 1)[0] + f", part {part_id}")
    outside = None if p.raw("outside_at_limits_m") is None else p.floats("outside_at_limits_m", 2)
    return PartRecord(
        part_id,
        p.text("link"),
        p.text("joint"),
        p.strs("raw_labels"),
        p.text("label", PART_LABELS),
        p.text("joint_type", JOINT_TYPES),
        p.floats("axis_obj", 3),
        p.floats("origin_obj", 3),
        p.number("lower"),
        p.number("upper"),
        p.number("closed_value"),
        p.number("open_value"),
        p.strs("links"),
        p.strs("decisions", default=()),
        p.text("closed_by", CLOSED_BY),
        outside,
    )


def _failure_from(f: _Fields) -> Failure:
    return Failure(
        f.text("object"),
        f.text("error"),
        f.text("category", default="?"),
        f.text("reason", default="broken file"),
    )


def _atomic_write(path: Path, text: str) -> None:
    tmp = path.with_name(f".{path.name}.tmp")
    try:
        with open(tmp, "w") as f:
            f.write(text)
        tmp.replace(path)
    except OSError as e:  # a write's OSError names neither the file nor, often, the reason
        tmp.unlink(missing_ok=True)
        reason = e.strerror or (os.strerror(e.errno) if e.errno else str(e))
        raise OSError(e.errno, f"could not write {path}: {reason}") from None
