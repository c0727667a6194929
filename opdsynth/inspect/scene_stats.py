"""`opdsynth stats` on scene images (opdsynth/scenes/): who is in each image instead of one "object" per scene.

Per image: the objects of its scene, and those with at least one annotated part (an object none of whose parts is
visible enough to annotate does not count); the share of images with two or more objects that have parts; and a
histogram of the annotated parts' `visible_fraction` (visible pixels / the part's pixels with its object alone)
and the share partly hidden (below HIDDEN_BELOW); the share of annotated parts that are open and a histogram of
their openness; per scene (its images' `scene.draws`) the drawn states redrawn and left out and the images dropped
for showing no opening; and images whose pixels repeat another's (`rgb_sha256`).
"""

from __future__ import annotations

from collections import Counter
from pathlib import Path

import numpy as np

from opdsynth.dataset.reader import instance_of, scene_of, visible_fraction_of

VISIBLE_BINS = 10  # visible_fraction histogram over [0, 1]
OPENNESS_BINS = 10  # openness histogram of the open parts over (0, 1]
HIDDEN_BELOW = 0.9  # a part with a smaller visible_fraction is partly hidden
DRAW_COUNTS = ("states_drawn", "state_redraws", "states_left_out", "images_dropped", "duplicate_images")


class SceneCounter:
    """Fed every scene image with its annotations (`add`), gives the scene block of stats.json (`result`)."""

    def __init__(self) -> None:
        self.in_scene, self.with_parts, self.visible = Counter(), Counter(), []
        self.openness: list[float] = []  # every annotated part's, 0 for a closed one
        self.draws: dict[int, dict] = {}  # scene id -> its scene.draws
        self.rgb: Counter = Counter()  # rgb_sha256 -> images

    def add(self, image: dict, annotations: list[dict]) -> None:
        scene = scene_of(image)
        assert scene is not None, image["id"]
        self.in_scene[len(scene.objects)] += 1
        self.with_parts[len({instance_of(a) for a in annotations})] += 1
        self.visible += [v for a in annotations if (v := visible_fraction_of(a)) is not None]
        self.openness += [
            0.0 if a["motion"].get("isClosed") else float(a["motion"]["openness"]) for a in annotations
        ]
        meta = image["opdsynth"]
        self.draws.setdefault(scene.scene_id, dict(scene.draws))
        if "rgb_sha256" in meta:
            self.rgb[meta["rgb_sha256"]] += 1

    def result(self) -> dict | None:
        images = sum(self.in_scene.values())
        if not images:
            return None
        counts, _ = np.histogram(self.visible, bins=VISIBLE_BINS, range=(0.0, 1.0))
        several = sum(n for k, n in self.with_parts.items() if k >= 2)
        opened = [x for x in self.openness if x > 0]
        open_counts, _ = np.histogram(opened, bins=OPENNESS_BINS, range=(0.0, 1.0))
        draws = {k: sum(int(d.get(k, 0)) for d in self.draws.values()) for k in DRAW_COUNTS}
        return {
            "scenes": len(self.draws),
            "annotated_parts": len(self.openness),
            "open_share": len(opened) / max(len(self.openness), 1),
            "openness_bins": [i / OPENNESS_BINS for i in range(OPENNESS_BINS + 1)],
            "openness_counts": [int(c) for c in open_counts],
            "hidden_share": sum(v < HIDDEN_BELOW for v in self.visible) / max(len(self.visible), 1),
            **draws,
            "images_hashed": sum(self.rgb.values()),
            "repeated_images": sum(n - 1 for n in self.rgb.values()),  # images whose pixels another image has
            "images": images,
            "objects_per_image": {str(k): self.in_scene[k] for k in sorted(self.in_scene)},
            "objects_with_parts_per_image": {str(k): self.with_parts[k] for k in sorted(self.with_parts)},
            "mean_objects_with_parts": sum(k * n for k, n in self.with_parts.items()) / images,
            "share_two_or_more_with_parts": several / images,
            "visible_fraction_bins": [i / VISIBLE_BINS for i in range(VISIBLE_BINS + 1)],
            "visible_fraction_counts": [int(c) for c in counts],
        }


def scenes_markdown(scenes: dict) -> list[str]:
    lines = ["", "## Scenes", ""]
    lines += [
        f"{scenes['images']} scene images; objects with an annotated part per image: "
        f"{scenes['mean_objects_with_parts']:.2f} on average, {100 * scenes['share_two_or_more_with_parts']:.1f}% "
        "of the images have two or more.",
        "",
        f"Annotated parts: {scenes['annotated_parts']}, open {100 * scenes['open_share']:.1f}%, partly hidden "
        f"(visible fraction below {HIDDEN_BELOW}) {100 * scenes['hidden_share']:.1f}%. Drawn states over "
        f"{scenes['scenes']} scenes: {scenes['states_drawn']}, {scenes['state_redraws']} redraws, "
        f"{scenes['states_left_out']} left out; {scenes['images_dropped']} images dropped for showing no opening, "
        f"{scenes['duplicate_images']} not written as repeats; {scenes['repeated_images']} of "
        f"{scenes['images_hashed']} hashed images repeat another.",
        "",
        "| objects | images (in the scene) | images (with an annotated part) |",
        "|---|---|---|",
    ]
    keys = sorted({*scenes["objects_per_image"], *scenes["objects_with_parts_per_image"]}, key=int)
    for k in keys:
        lines.append(
            f"| {k} | {scenes['objects_per_image'].get(k, 0)} | {scenes['objects_with_parts_per_image'].get(k, 0)} |"
        )
    edges, counts = scenes["visible_fraction_bins"], scenes["visible_fraction_counts"]
    lines += ["", "| visible fraction | parts |", "|---|---|"]
    lines += [f"| {edges[i]:.1f}-{edges[i + 1]:.1f} | {c} |" for i, c in enumerate(counts)]
    edges, counts = scenes["openness_bins"], scenes["openness_counts"]
    lines += ["", "| openness (open parts) | parts |", "|---|---|"]
    lines += [f"| {edges[i]:.1f}-{edges[i + 1]:.1f} | {c} |" for i, c in enumerate(counts)]
    return lines


def scenes_chart(scenes: dict, path: Path) -> Path:
    """Two panels: images by objects with an annotated part, and the parts' visible_fraction histogram."""
    from opdsynth.inspect.charts import figure, save_figure

    with figure(900, 320) as fig:
        left, right = fig.subplots(1, 2)
        per = scenes["objects_with_parts_per_image"]
        left.bar([int(k) for k in per], list(per.values()), color="#1f77b4")
        left.set_title(f"Objects with an annotated part ({scenes['images']} images)", loc="left")
        left.set_xlabel("objects in the image")
        left.set_ylabel("images")
        edges, counts = scenes["visible_fraction_bins"], scenes["visible_fraction_counts"]
        right.bar(edges[:-1], counts, width=np.diff(edges), align="edge", color="#ff7f0e", edgecolor="white")
        right.set_title("Visible fraction of the annotated parts", loc="left")
        right.set_xlabel("visible / unoccluded pixels")
        right.set_ylabel("parts")
        right.set_xlim(0.0, 1.0)
        return save_figure(fig, path)
