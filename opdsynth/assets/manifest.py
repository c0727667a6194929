"""The assets manifest: which parts of which objects are openable, their labels, closed states and splits.

Written by `opdsynth relabel-parts`, read by `opdsynth render`. JSON appears only in `save`/`load`.
"""

from __future__ import annotations

import csv
import io
import json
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


def load_manifest(path: Path) -> Manifest:
    path = Path(path)
    try:
        d = json.loads(path.read_text())
    except (OSError, json.JSONDecodeError) as e:
        raise ValueError(f"manifest {path}: cannot read: {e}") from None
    if d.get("version") != MANIFEST_VERSION:
        raise ValueError(
            f"manifest {path}: version {d.get('version')!r}, expected {MANIFEST_VERSION}: "
            "re-run `opdsynth relabel-parts` on its data root"
        )
    objects = []
    for o in d["objects"]:
        parts = tuple(_part_from(p) for p in o["parts"])
        excluded = tuple(
            ExcludedLink(e["link"], e["joint"], tuple(e["raw_labels"]), e["reason"]) for e in o["excluded"]
        )
        objects.append(
            ObjectRecord(
                int(o["model_id"]),
                o["category"],
                o["split"],
                o["path"],
                parts,
                excluded,
                tuple(o["flags"]),
                tuple(o["bbox_min_obj"]),
                tuple(o["bbox_max_obj"]),
                float(o["diagonal"]),
                tuple(HeldJoint(h["joint"], h["link"], h["type"], float(h["value"])) for h in o["held"]),
            )
        )
    return Manifest(
        d["data_root"],
        tuple(objects),
        tuple(Failure(**f) for f in d.get("failures", [])),
        int(d.get("seed", 0)),
        d.get("overrides_file"),
        tuple(d.get("notes", ())),
    )


def _part_from(p: dict) -> PartRecord:
    return PartRecord(
        int(p["part_id"]),
        p["link"],
        p["joint"],
        tuple(p["raw_labels"]),
        p["label"],
        p["joint_type"],
        tuple(p["axis_obj"]),
        tuple(p["origin_obj"]),
        float(p["lower"]),
        float(p["upper"]),
        float(p["closed_value"]),
        float(p["open_value"]),
        tuple(p["links"]),
        tuple(p.get("decisions", ())),
        p["closed_by"],
        None if p["outside_at_limits_m"] is None else tuple(p["outside_at_limits_m"]),
    )


def _atomic_write(path: Path, text: str) -> None:
    tmp = path.with_name(f".{path.name}.tmp")
    tmp.write_text(text)
    tmp.replace(path)
