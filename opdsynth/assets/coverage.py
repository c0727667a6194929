"""What a run kept and what it lost, per category: the table `relabel-parts` and `render` end with.

A row per category: objects found, kept, and dropped by reason. The reasons are a small fixed vocabulary so
that a user running all of PartNet-Mobility can add them up; `drop_reason` maps a failure's text to one.
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Iterable, Sequence
from dataclasses import dataclass

NO_PART = "no openable part"
BROKEN = "broken file"
NOT_VISIBLE_ERROR = "no openable part visible"  # how the pipeline words an object that gave no image
REASONS = (
    NO_PART,
    BROKEN,
    "unreadable",
    "not visible",  # rendered, but no openable part covered min_part_pixels in any view
    "meshes too large",
    "timed out",
    "renderer crashed",
    "render error",
)


@dataclass(frozen=True)
class CoverageRow:
    category: str
    found: int
    kept: int
    dropped: dict[str, int]  # reason -> objects; only reasons that occur


def drop_reason(error: str | None) -> str:
    """The coverage reason of a failed object, from its error text (as the executors and pipeline write it)."""
    text = error or ""
    if text.startswith(NOT_VISIBLE_ERROR):
        return "not visible"
    if text.startswith(NO_PART):
        return NO_PART
    if text.startswith("AssetError") or "AssetError:" in text:
        return BROKEN
    if "MeshTooLarge" in text or "over the limit of" in text:
        return "meshes too large"
    if text.startswith("timed out"):
        return "timed out"
    if "worker process died" in text:
        return "renderer crashed"
    if text.startswith(("OSError", "FileNotFoundError", "PermissionError")):
        return "unreadable"
    return "render error"


def coverage_rows(outcomes: Iterable[tuple[str, str | None]]) -> list[CoverageRow]:
    """Rows from (category, None when kept or the drop reason), sorted by category."""
    found, kept, dropped = Counter(), Counter(), {}
    for category, reason in outcomes:
        found[category] += 1
        if reason is None:
            kept[category] += 1
        else:
            dropped.setdefault(category, Counter())[reason] += 1
    return [
        CoverageRow(c, found[c], kept[c], dict(sorted(dropped.get(c, {}).items(), key=_reason_order)))
        for c in sorted(found)
    ]


def _reason_order(item: tuple[str, int]) -> int:
    return REASONS.index(item[0]) if item[0] in REASONS else len(REASONS)


def result_outcomes(results: Sequence) -> list[tuple[str, str | None]]:
    """Render: from task results (dataset.runs.TaskResult); complete objects skipped on a rerun count as kept."""
    return [(r.category, None if r.ok else (r.reason or drop_reason(r.error))) for r in results]


def reason_columns(rows: Sequence[CoverageRow]) -> list[str]:
    present = {k for r in rows for k in r.dropped}
    return [r for r in REASONS if r in present] + sorted(present - set(REASONS))


def coverage_json(rows: Sequence[CoverageRow]) -> dict:
    """The same counts for report.json: per category and in total."""
    total = Counter()
    for r in rows:
        total["found"] += r.found
        total["kept"] += r.kept
        for k, v in r.dropped.items():
            total[k] += v
    return {
        "per_category": {r.category: {"found": r.found, "kept": r.kept, "dropped": r.dropped} for r in rows},
        "total": {
            "found": total["found"],
            "kept": total["kept"],
            "dropped": {k: total[k] for k in reason_columns(rows)},
        },
    }


def coverage_table(rows: Sequence[CoverageRow]) -> list[list[str]]:
    """Header and rows as text cells, the last row the total (for rich or Markdown)."""
    cols = reason_columns(rows)
    table = [["category", "found", "kept", *(f"dropped: {c}" for c in cols)]]
    for r in rows:
        table.append([r.category, str(r.found), str(r.kept), *(str(r.dropped.get(c, 0)) for c in cols)])
    totals = coverage_json(rows)["total"]
    table.append(["total", str(totals["found"]), str(totals["kept"]), *(str(totals["dropped"][c]) for c in cols)])
    return table


def coverage_markdown(rows: Sequence[CoverageRow]) -> str:
    table = coverage_table(rows)
    lines = ["| " + " | ".join(table[0]) + " |", "|---" * len(table[0]) + "|"]
    lines += ["| " + " | ".join(r) + " |" for r in table[1:]]
    return "\n".join(lines) + "\n"
