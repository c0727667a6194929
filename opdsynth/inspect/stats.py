"""`opdsynth stats`: OPD's dataset tables for a rendered dataset, and a chart of part compositions.

Counts follow the paper (main Table 2, supplement Table "part and motion statistics"):
- objects / parts / images per object category and split;
- per split and part type, *part instances* (distinct openable parts over all objects), *part images*
  (images showing at least one part of that type), and per motion type *motion images* (images showing at
  least one part with that motion type).
Everything is read from the annotation files, so a part that is never visible is not counted.
"""

from __future__ import annotations

import json
import math
from collections import Counter, defaultdict
from dataclasses import dataclass
from pathlib import Path

from opdsynth.assets.manifest import PART_LABELS, SPLITS
from opdsynth.dataset.reader import annotation_path, instance_of, label_of, load_split, model_id_of, scene_objects
from opdsynth.inspect.charts import FORMATS as CHART_FORMATS
from opdsynth.inspect.charts import LABEL_COLOURS
from opdsynth.inspect.scene_stats import SceneCounter, scenes_chart, scenes_markdown

MOTION_COLUMNS = ("translation", "rotation")  # the order of the motion columns
COMPOSITION_ORDER = ("door", "drawer", "lid")  # the paper's icon order
TOP_COMPOSITIONS = 15
LEGEND_COLUMNS = 4
CATEGORY_PALETTE = (
    (31, 119, 180),
    (255, 127, 14),
    (44, 160, 44),
    (214, 39, 40),
    (148, 103, 189),
    (140, 86, 75),
    (227, 119, 194),
    (127, 127, 127),
    (188, 189, 34),
    (23, 190, 207),
    (57, 59, 121),
    (173, 73, 74),
)


@dataclass(frozen=True)
class DatasetStats:
    splits: tuple[str, ...]
    categories: dict[str, dict[str, dict[str, int]]]  # category -> split|total -> objects|parts|images
    part_types: dict[str, dict[str, dict[str, int]]]  # split|total -> parts|part_images|motion_images|annotations
    split_totals: dict[str, dict[str, int]]  # split -> objects|parts|images|annotations
    compositions: tuple[dict, ...]  # {composition, door, drawer, lid, objects, by_category}, most objects first
    scenes: dict | None = None  # scene images only (scene_stats.SceneCounter.result); None without any

    def to_json(self) -> dict:
        out = {
            "splits": list(self.splits),
            "categories": self.categories,
            "part_types": self.part_types,
            "split_totals": self.split_totals,
            "compositions": list(self.compositions),
        }
        return out if self.scenes is None else {**out, "scenes": self.scenes}


def composition_name(counts: dict[str, int]) -> str:
    """{'door': 2, 'drawer': 1} -> '2 door + 1 drawer' (door, drawer, lid order)."""
    return " + ".join(f"{counts[k]} {k}" for k in COMPOSITION_ORDER if counts.get(k)) or "none"


def dataset_stats(root: Path) -> DatasetStats:
    root = Path(root)
    present = [s for s in SPLITS if annotation_path(root, s).is_file()]
    if not present:
        raise ValueError(f"{root}/annotations has no MotionNet_<split>.json; valid splits: {SPLITS}")
    cat_objects: dict[str, dict[str, set]] = defaultdict(lambda: defaultdict(set))
    cat_parts: dict[str, dict[str, set]] = defaultdict(lambda: defaultdict(set))
    cat_images: dict[str, Counter] = defaultdict(Counter)
    part_types: dict[str, dict[str, Counter]] = {}
    split_totals: dict[str, dict[str, int]] = {}
    object_parts: dict[int, dict[str, str]] = defaultdict(dict)  # model -> part id -> label
    object_category: dict[int, str] = {}
    scenes = SceneCounter()
    for split in present:
        data = load_split(root, split)
        parts: dict[str, set] = defaultdict(set)
        part_images, motion_images, annotations = Counter(), Counter(), Counter()
        objects = set()
        for image in data.images:
            # a scene image counts each object with an annotated part under its own category, once per image
            instances = scene_objects(image)
            anns = data.annotations(image["id"])
            if instances is not None:
                scenes.add(image, anns)
                shown = {instances[instance_of(a)] for a in anns}
            else:
                shown = {(model_id_of(image), image.get("label", "?"))}
            for model, category in shown:
                objects.add(model)
                object_category[model] = category
                cat_objects[category][split].add(model)
            for category in {c for _, c in shown}:
                cat_images[category][split] += 1
            labels, motions = set(), set()
            for a in anns:
                model = instances[instance_of(a)][0] if instances is not None else model_id_of(image)
                category = object_category[model]
                label, motion = label_of(a), a["motion"]["type"]
                key = (model, str(a["motion"]["partId"]))
                parts[label].add(key)
                cat_parts[category][split].add(key)
                object_parts[model][key[1]] = label
                labels.add(label)
                motions.add(motion)
                annotations[label] += 1
            part_images.update(labels)
            motion_images.update(motions)
        part_types[split] = {
            "parts": {k: len(parts[k]) for k in PART_LABELS},
            "part_images": {k: part_images[k] for k in PART_LABELS},
            "motion_images": {k: motion_images[k] for k in MOTION_COLUMNS},
            "annotations": {k: annotations[k] for k in PART_LABELS},
        }
        split_totals[split] = {
            "objects": len(objects),
            "parts": sum(len(v) for v in parts.values()),
            "images": len(data.images),
            "annotations": sum(annotations.values()),
        }
    part_types["total"] = {
        group: {k: sum(part_types[s][group][k] for s in present) for k in keys}
        for group, keys in (
            ("parts", PART_LABELS),
            ("part_images", PART_LABELS),
            ("motion_images", MOTION_COLUMNS),
            ("annotations", PART_LABELS),
        )
    }
    split_totals["total"] = {k: sum(split_totals[s][k] for s in present) for k in split_totals[present[0]]}
    categories = {}
    for c in sorted(cat_images):
        row = {
            s: {"objects": len(cat_objects[c][s]), "parts": len(cat_parts[c][s]), "images": cat_images[c][s]}
            for s in present
        }
        row["total"] = {k: sum(row[s][k] for s in present) for k in ("objects", "parts", "images")}
        categories[c] = row
    return DatasetStats(
        tuple(present),
        categories,
        part_types,
        split_totals,
        _compositions(object_parts, object_category),
        scenes.result(),
    )


def _compositions(object_parts: dict[int, dict[str, str]], object_category: dict[int, str]) -> tuple[dict, ...]:
    groups: dict[tuple[int, ...], Counter] = defaultdict(Counter)
    for model, parts in object_parts.items():
        counts = Counter(parts.values())
        groups[tuple(counts[k] for k in COMPOSITION_ORDER)][object_category[model]] += 1
    rows = []
    for key, by_cat in groups.items():
        counts = dict(zip(COMPOSITION_ORDER, key, strict=True))
        rows.append(
            {
                "composition": composition_name(counts),
                **counts,
                "objects": sum(by_cat.values()),
                "by_category": dict(sorted(by_cat.items())),
            }
        )
    rows.sort(key=lambda r: (-r["objects"], sum(r[k] for k in COMPOSITION_ORDER), r["composition"]))
    return tuple(rows)


# ------------------------------------------------------------------------------------------------------
# Markdown


def _table(header: list[str], rows: list[list]) -> list[str]:
    out = [
        "| " + " | ".join(header) + " |",
        "|" + "|".join("---:" if i else "---" for i in range(len(header))) + "|",
    ]
    out += ["| " + " | ".join(str(v) for v in r) + " |" for r in rows]
    return out


def stats_markdown(stats: DatasetStats) -> str:
    cols = [*stats.splits, "total"]
    lines = ["# Dataset statistics", "", "## Objects, parts and images per category", ""]
    rows = []
    for c, row in stats.categories.items():
        rows.append([c, *(f"{row[s]['objects']} / {row[s]['parts']} / {row[s]['images']}" for s in cols)])
    tot = stats.split_totals
    rows.append(["**total**", *(f"{tot[s]['objects']} / {tot[s]['parts']} / {tot[s]['images']}" for s in cols)])
    lines += ["Each cell: objects / parts / images.", ""]
    lines += _table(["category", *cols], rows)
    lines += [
        "",
        "## Part and motion types",
        "",
        "parts: distinct part instances; part images: images showing a part of the type; "
        "motion images: images showing a part with the motion type.",
        "",
    ]
    header = [
        "split",
        *(f"parts {k}" for k in PART_LABELS),
        *(f"part images {k}" for k in PART_LABELS),
        *(f"motion images {k}" for k in MOTION_COLUMNS),
    ]
    rows = []
    for s in cols:
        p = stats.part_types[s]
        rows.append(
            [
                f"**{s}**" if s == "total" else s,
                *(p["parts"][k] for k in PART_LABELS),
                *(p["part_images"][k] for k in PART_LABELS),
                *(p["motion_images"][k] for k in MOTION_COLUMNS),
            ]
        )
    lines += _table(header, rows)
    lines += ["", f"## Part compositions (top {TOP_COMPOSITIONS})", ""]
    rows = [
        [r["composition"], r["objects"], ", ".join(f"{c} {n}" for c, n in r["by_category"].items())]
        for r in stats.compositions[:TOP_COMPOSITIONS]
    ]
    lines += _table(["composition", "objects", "by category"], rows)
    if stats.scenes is not None:
        lines += scenes_markdown(stats.scenes)
    return "\n".join(lines) + "\n"


# ------------------------------------------------------------------------------------------------------
# Chart


def composition_chart(stats: DatasetStats, path: Path, top: int = TOP_COMPOSITIONS) -> Path:
    """The supplement's composition figure, written to `path` (.png, .svg or .pdf): one row per composition,
    an icon of its doors, drawers and lids, and a bar of its objects stacked by category."""
    from opdsynth.inspect.charts import figure, save_figure

    rows = list(stats.compositions[:top])
    cats = sorted({c for r in rows for c in r["by_category"]})
    n_objects = sum(r["objects"] for r in stats.compositions)
    legend_rows = math.ceil((len(cats) + len(COMPOSITION_ORDER)) / LEGEND_COLUMNS)
    with figure(900, 90 + 28 * max(len(rows), 1) + 22 * legend_rows) as fig:
        icon_ax, bar_ax = fig.subplots(1, 2, sharey=True, width_ratios=(1, 3))
        fig.suptitle(
            f"Part compositions: {n_objects} objects, top {len(rows)} of {len(stats.compositions)}",
            x=0.01,
            ha="left",
        )
        _composition_icons(icon_ax, rows)
        handles = _composition_bars(bar_ax, rows, cats)
        if handles:
            fig.legend(handles=handles, loc="outside lower center", ncols=LEGEND_COLUMNS)
        return save_figure(fig, path)


def _composition_icons(ax, rows: list[dict]) -> None:
    """Per row one square per part (up to 8 of a type, then '+n'), the composition's name as the tick."""
    from matplotlib.patches import Rectangle

    from opdsynth.inspect.charts import rgb

    widest = 1.0
    for i, r in enumerate(rows):
        x = 0.0
        for k in COMPOSITION_ORDER:
            for _ in range(min(r[k], 8)):
                ax.add_patch(Rectangle((x, i - 0.3), 0.8, 0.6, facecolor=rgb(LABEL_COLOURS[k]), edgecolor="0.25"))
                x += 1.0
            if r[k] > 8:
                ax.text(x, i, f"+{r[k] - 8}", va="center", fontsize=8)
                x += 1.5
            if r[k]:
                x += 0.5
        widest = max(widest, x)
    ax.set_xlim(-0.2, widest + 0.2)
    ax.set_ylim(max(len(rows), 1) - 0.5, -0.5)  # the most common composition on top
    ax.set_yticks(range(len(rows)), [r["composition"] for r in rows])
    ax.set_xticks([])
    ax.grid(False)
    for side in ("top", "right", "bottom", "left"):
        ax.spines[side].set_visible(False)
    ax.tick_params(axis="y", length=0)


def _composition_bars(ax, rows: list[dict], cats: list[str]) -> list:
    """Stacked horizontal bars of objects by category with the row's total at the end; the legend handles
    (categories, then the icon's part types)."""
    from matplotlib.patches import Patch
    from matplotlib.ticker import MaxNLocator

    from opdsynth.inspect.charts import rgb

    colour = {c: rgb(CATEGORY_PALETTE[i % len(CATEGORY_PALETTE)]) for i, c in enumerate(cats)}
    if not rows:
        ax.text(0.5, 0.5, "no parts", transform=ax.transAxes, ha="center", va="center", color="0.4")
        return []
    for i, r in enumerate(rows):
        left = 0
        for c, n in r["by_category"].items():
            ax.barh(i, n, left=left, height=0.6, color=colour[c])
            left += n
        ax.text(left, i, f" {r['objects']}", va="center")
    ax.set_xlabel("objects")
    ax.xaxis.set_major_locator(MaxNLocator(integer=True))
    ax.grid(axis="y", visible=False)
    ax.tick_params(axis="y", length=0)
    parts = [
        Patch(facecolor=rgb(LABEL_COLOURS[k]), edgecolor="0.25", label=f"{k} (icon)") for k in COMPOSITION_ORDER
    ]
    return [Patch(color=colour[c], label=c) for c in cats] + parts


def write_stats(
    root: Path, out_dir: Path | None = None, chart_format: str = "png"
) -> tuple[DatasetStats, dict[str, Path]]:
    """stats.md, stats.json and compositions.<chart_format> (png | svg | pdf) into out_dir (default: the
    dataset folder)."""
    if f".{chart_format}" not in CHART_FORMATS:
        raise ValueError(
            f"unknown chart format {chart_format!r}; valid: {', '.join(f[1:] for f in CHART_FORMATS)}"
        )
    stats = dataset_stats(root)
    out_dir = Path(out_dir or root)
    out_dir.mkdir(parents=True, exist_ok=True)
    paths = {
        "markdown": out_dir / "stats.md",
        "json": out_dir / "stats.json",
        "chart": out_dir / f"compositions.{chart_format}",
    }
    paths["markdown"].write_text(stats_markdown(stats))
    paths["json"].write_text(json.dumps(stats.to_json(), indent=1) + "\n")
    composition_chart(stats, paths["chart"])
    if stats.scenes is not None:
        paths["scenes_chart"] = scenes_chart(stats.scenes, out_dir / f"scenes.{chart_format}")
    return stats, paths
