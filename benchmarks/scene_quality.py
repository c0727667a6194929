"""What scenes teach, counted on a rendered scene dataset: identical images (sha256 of the PNG files), drawn-state
images that show no opened part, the open share of the annotated parts, the share partly hidden by something
else (visible_fraction below 0.9), and the scenes' redraw counts. Renders first when `--data-root` is given.

    python benchmarks/scene_quality.py --data-root DIR --scenes 12 --size 128 --views 3 --out OUT [--json FILE]
    python benchmarks/scene_quality.py --out OUT            # count an existing scene dataset

Prints one JSON object.
"""

from __future__ import annotations

import argparse
import hashlib
import json
from collections import Counter
from pathlib import Path

HIDDEN_BELOW = 0.9


def render(args) -> None:
    from opdsynth.batch.runner import RunConfig, ScenesJob, run_dataset
    from opdsynth.render.plan import RenderConfig
    from opdsynth.scenes.records import SceneConfig

    scene = SceneConfig(render=RenderConfig(size=args.size), views=args.views, distractors=args.distractors)
    cfg = RunConfig(
        out=args.out, job=ScenesJob(scene, args.scenes), data_root=args.data_root, manifest=args.manifest,
        objects="all", seed=args.seed, workers=args.workers,
    )  # fmt: skip
    report = run_dataset(cfg)
    if report.failed:
        raise SystemExit(f"error: {len(report.failed)} scenes failed: {report.failed[0].error}")


def count(out: Path, min_openness: float) -> dict:
    from opdsynth.dataset.reader import SPLITS, annotation_path, read_annotations

    files = [p for s in SPLITS for p in sorted((out / s).glob("*.png"))]
    digests = Counter(hashlib.sha256(p.read_bytes()).hexdigest() for p in files)
    parts = open_parts = hidden = drawn_images = drawn_without_opening = 0
    draws = Counter()
    for split in SPLITS:
        path = annotation_path(out, split)
        if not path.is_file():
            continue
        coco = read_annotations(path)
        by_image = {}
        for a in coco["annotations"]:
            by_image.setdefault(a["image_id"], []).append(a)
        for img in coco["images"]:
            meta = img["opdsynth"]
            anns = by_image.get(img["id"], [])
            parts += len(anns)
            open_parts += sum(not a["motion"]["isClosed"] for a in anns)
            hidden += sum(float(a.get("visible_fraction", 1.0)) < HIDDEN_BELOW for a in anns)
            if meta["state_index"] >= 1:
                drawn_images += 1
                drawn_without_opening += not any(
                    float(a["motion"]["openness"]) >= min_openness - 1e-9 for a in anns
                )
            draws[meta["scene"]["scene_id"]] = meta["scene"].get("draws") or {}
    totals = Counter()
    for d in draws.values():
        totals.update({k: v for k, v in d.items() if isinstance(v, int)})
    return {
        "images": len(files),
        "identical_copies": sum(n - 1 for n in digests.values()),
        "drawn_state_images": drawn_images,
        "drawn_state_images_without_opening": drawn_without_opening,
        "annotated_parts": parts,
        "open_share": open_parts / max(parts, 1),
        "partly_hidden_share": hidden / max(parts, 1),
        "scenes": len(draws),
        "draws": dict(totals),
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument("--data-root", type=Path)
    ap.add_argument("--manifest", type=Path)
    ap.add_argument("--scenes", type=int, default=12)
    ap.add_argument("--size", type=int, default=128)
    ap.add_argument("--views", type=int, default=3)
    ap.add_argument("--distractors", type=int, default=4)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--json", type=Path)
    args = ap.parse_args()
    if args.data_root is not None:
        render(args)
    elif not (args.out / "annotations").is_dir():
        raise SystemExit(f"error: {args.out}: no scene dataset (give --data-root to render one)")
    from opdsynth.scenes.records import SceneConfig

    result = count(args.out, SceneConfig().min_openness)
    text = json.dumps(result, indent=1)
    print(text)
    if args.json:
        args.json.write_text(text + "\n")


if __name__ == "__main__":
    main()
