"""How much `--randomize full` changes a picture, measured as issue 23 measured it, and what it costs.

Renders real objects (a few of the seven samples) with `--randomize none`, with `full` less the camera's effects
(the looks before render/camera_effects.py) and with `full`, same seed and plan, and compares each written RGB
image with its `none` twin: the mean per-pixel |full - none| in levels of 0..255 (over all channels, then over
images: mean and median), and the spread of image brightness, the standard deviation of the per-image mean level,
as a ratio to `none`'s. Plain images (white background) and `+bg` composites are also reported apart. Targets:
a mean change of at least 20 levels and a spread at least 1.2 x `none`'s.

`--cost-trials N` also runs benchmarks/bench_render.py's interleaved cost measure (object by object in one
renderer, the order reversed per object) on the same objects: full's images/s over none's (target >= 0.85).
`--side-by-side PNG` writes rows of (none | full) for a look by eye. Prints one JSON object.

    .venv/bin/python benchmarks/bench_looks.py --objects 40147,7179,45780 --views 2 --random-states 1 \
        --side-by-side out/looks_side_by_side.png
"""

from __future__ import annotations

import argparse
import json
import shutil
import sys
import tempfile
from dataclasses import replace
from pathlib import Path

import cv2
import numpy as np

sys.path.insert(0, str(Path(__file__).parent))
from bench_render import DEFAULT_SAMPLES, randomize_interleaved  # noqa: E402


def _root(samples: Path, ids: list[str], into: Path) -> Path:
    into.mkdir(parents=True, exist_ok=True)
    for mid in ids:
        (into / mid).symlink_to((samples / mid).resolve(), target_is_directory=True)
    return into


def _render(root: Path, out: Path, randomize, views: int, states: int, bgs: int, size: int) -> None:
    from opdsynth.batch.runner import ObjectsJob, RunConfig, run_dataset
    from opdsynth.render.plan import RenderConfig

    cfg = RenderConfig(
        views=views, random_states=states, backgrounds_per_image=bgs, size=size, randomize=randomize
    )
    report = run_dataset(RunConfig(out=out, job=ObjectsJob(cfg), data_root=root, objects="all", workers=0, seed=0))
    if report.failed:
        raise RuntimeError(f"rendering failed: {report.failed}")


def _images(folder: Path) -> dict[str, np.ndarray]:
    return {p.name: cv2.imread(str(p))[..., ::-1] for p in sorted(folder.glob("[tv]*/*.png"))}


def compare(none: dict[str, np.ndarray], other: dict[str, np.ndarray]) -> dict:
    """Per-pixel change against `none` and the brightness spread ratio, over all images and by kind."""
    if set(none) != set(other):
        raise RuntimeError(f"different images: {sorted(set(none) ^ set(other))[:5]}")
    out = {}
    for kind, pick in (("all", lambda n: True), ("plain", lambda n: "+bg" not in n), ("bg", lambda n: "+bg" in n)):
        names = [n for n in none if pick(n)]
        if not names:
            continue
        change = np.array([np.abs(other[n].astype(np.int16) - none[n]).mean() for n in names])
        b_none = np.array([none[n].mean() for n in names])
        b_other = np.array([other[n].mean() for n in names])
        out[kind] = {
            "images": len(names),
            "mean_abs_change_levels": float(change.mean()),
            "median_abs_change_levels": float(np.median(change)),
            "brightness_std_none": float(b_none.std()),
            "brightness_std": float(b_other.std()),
            "brightness_std_ratio": float(b_other.std() / max(b_none.std(), 1e-9)),
        }
    return out


def side_by_side(none: dict, full: dict, path: Path, rows: int = 8) -> None:
    names = sorted(none)
    pick = [names[int(i)] for i in np.linspace(0, len(names) - 1, min(rows, len(names)))]
    grid = np.concatenate(
        [np.concatenate([none[n], np.full((none[n].shape[0], 4, 3), 255, np.uint8), full[n]], 1) for n in pick], 0
    )
    path.parent.mkdir(parents=True, exist_ok=True)
    cv2.imwrite(str(path), grid[..., ::-1])


def main() -> int:
    from opdsynth.render.randomize import preset

    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--samples", type=Path, default=DEFAULT_SAMPLES)
    ap.add_argument("--objects", default="40147,7179,45780", help="comma-separated ids of --samples")
    ap.add_argument("--views", type=int, default=2)
    ap.add_argument("--random-states", type=int, default=1)
    ap.add_argument("--backgrounds-per-image", type=int, default=4)
    ap.add_argument("--size", type=int, default=256)
    ap.add_argument("--cost-trials", type=int, default=0, help="interleaved cost passes (0: skip)")
    ap.add_argument("--side-by-side", type=Path, default=None, help="PNG of (none | full) rows")
    ap.add_argument("--out", type=Path, default=None, help="also write the JSON here")
    args = ap.parse_args()
    tmp = Path(tempfile.mkdtemp(prefix="opdsynth-looks-"))
    try:
        root = _root(args.samples, args.objects.split(","), tmp / "root")
        full = preset("full")
        variants = {"none": preset("none"), "full_without_camera": replace(full, camera=None), "full": full}
        shape = (args.views, args.random_states, args.backgrounds_per_image, args.size)
        images = {}
        for name, rz in variants.items():
            _render(root, tmp / name, rz, *shape)
            images[name] = _images(tmp / name)
        result = {
            "objects": args.objects.split(","),
            "views": args.views,
            "random_states": args.random_states,
            "backgrounds_per_image": args.backgrounds_per_image,
            "size": args.size,
            "full_without_camera": compare(images["none"], images["full_without_camera"]),
            "full": compare(images["none"], images["full"]),
        }
        a = result["full"]["all"]
        result["targets"] = {
            "mean_change_at_least_20": a["mean_abs_change_levels"] >= 20.0,
            "spread_ratio_at_least_1.2": a["brightness_std_ratio"] >= 1.2,
        }
        if args.side_by_side is not None:
            side_by_side(images["none"], images["full"], args.side_by_side)
            result["side_by_side"] = str(args.side_by_side)
        if args.cost_trials > 0:
            il = randomize_interleaved(
                root, tmp / "il", args.cost_trials, args.views, args.random_states, args.size
            )
            result["cost"] = {
                "full_vs_none_images_per_s": il["full_vs_none_images_per_s"],
                "full_vs_none_cpu_per_image": il["full_vs_none_cpu_per_image"],
                "sums": il["sums"],
                "target_at_least_0.85": il["full_vs_none_images_per_s"] >= 0.85,
            }
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    text = json.dumps(result, indent=1)
    if args.out is not None:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(text)
    print(text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
