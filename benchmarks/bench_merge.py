"""`opdsynth merge` at the paper's size, on synthetic shards (no rendering): seconds and peak memory (make bench).

OPDSynth has 683 objects, 151,375 images and about 300k annotations. The shards made here have that shape:
each object gets 25 + 100 x parts images (5 views, each plain and on 4 backgrounds; all parts closed, then 4
states per part) and one annotation per part in every image; 43 objects of one part, 620 of two and 20 of three
make 151,375 images and 303,875 annotations. Records come from writer.image_record / annotation_record with random
cameras and motions and polygons of the length that 256 px part masks give (2.1 kB a mask on average, as in a
render of the seven samples), so that records weigh what real ones do: 1.1 kB an image, 3.3 kB an annotation.

The merge runs in a fresh child process; its peak RSS (ru_maxrss) is reported with the RSS the child has after its
imports, before merging, and the peak RSS of its worker processes (merge_shards decodes and encodes the shards in
one process per core); CPU seconds are those of the child and its workers. Targets: under 60 s and a few GB. Results go to out/bench_merge.json.

    python benchmarks/bench_merge.py                      # the paper's size, shards in a temporary folder
    python benchmarks/bench_merge.py --shards /tmp/s      # keep (and on later runs reuse) the shards there
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from types import SimpleNamespace

import numpy as np

PARTS_MIX = {1: 43, 2: 620, 3: 20}  # objects with that many openable parts
VIEWS, STATES_PER_PART, BACKGROUNDS = 5, 4, 4
SPLIT_SHARES = (("train", 0.7), ("valid", 0.15), ("test", 0.15))
SIZE = 256


def _polygon(rng: np.random.Generator) -> list[list[float]]:
    n = int(rng.integers(60, 285))  # vertices: 2.1 kB of polygon on average, as the seven samples' masks at 256 px
    return [[float(v) for v in np.round(rng.uniform(0, SIZE, 2 * n) * 4) / 4 + 0.25]]


def _motion(rng: np.random.Generator, part_id: int, value: float):
    from opdsynth.dataset.records import MotionRecord

    def v3():
        return tuple(float(x) for x in rng.normal(size=3))

    return MotionRecord(
        part_id,
        "door",
        "rotation",
        *(v3() for _ in range(12)),
        0.0,
        1.5707963267948966,
        value,
        0.0,
        1.5707963267948966,
    )


def synthetic_shard(model_id: int, parts: int, split: str, rng: np.random.Generator) -> dict:
    from opdsynth.dataset.records import PartAnnotation
    from opdsynth.dataset.writer import SHARD_VERSION, annotation_record, image_record
    from opdsynth.render.plan import intrinsic_K

    K = intrinsic_K(SIZE, 50.0)
    states = [(None, 0, 0.0)] + [(p, s, float(rng.uniform(0, 1.57))) for p in range(parts) for s in range(1, 5)]
    images, annotations = [], []
    for part_id, state_index, value in states:
        for view_index in range(VIEWS):
            T_world_cam = np.eye(4)
            T_world_cam[:3, :3] = np.linalg.qr(rng.normal(size=(3, 3)))[0]
            T_world_cam[:3, 3] = rng.normal(size=3)
            view = SimpleNamespace(
                azimuth_deg=float(rng.uniform(-90, 90)),
                elevation_deg=float(rng.uniform(-10, 40)),
                distance_scale=float(rng.uniform(1.5, 2.5)),
                distance_m=float(rng.uniform(1, 4)),
                mode=int(rng.integers(0, 2)),
            )
            anns = [
                PartAnnotation(2, _polygon(rng), (10.0, 20.0, 30.0, 40.0), 1200, 1200, _motion(rng, p, value))
                for p in range(parts)
            ]
            stem = (
                f"{model_id}-0-{view_index}"
                if part_id is None
                else f"{model_id}-{part_id}-{state_index}-{view_index}"
            )
            for b in (None, *range(BACKGROUNDS)):
                extra = {
                    "model_id": model_id,
                    "part_id": None if part_id is None else str(part_id),
                    "state_index": state_index,
                    "view_index": view_index,
                    "background": b,
                    "background_file": None if b is None else f"room{b}.png",
                    "qpos": {f"joint_{p}": value if p == part_id else 0.0 for p in range(parts)},
                }
                name = stem if b is None else f"{stem}+bg{b}"
                image_id = len(images) + 1
                images.append(
                    image_record(image_id, name, SIZE, 50.0, K, T_world_cam, "Table", 1.8, 0, view, extra)
                )
                for a in anns:
                    annotations.append(annotation_record(len(annotations) + 1, image_id, a, SIZE))
    return {
        "version": SHARD_VERSION,
        "task_id": model_id,
        "category": "Table",
        "split": split,
        "content_hash": "0" * 16,
        "seed": 0,
        "images": images,
        "annotations": annotations,
        "urdf_attr": {"diameter": 1.8, "min_bound": [-0.5, -0.5, -0.5], "max_bound": [0.5, 0.5, 0.5]},
        "renders": len(images) // (1 + BACKGROUNDS),
    }


def make_shards(root: Path, parts_mix: dict[int, int], seed: int) -> dict:
    from opdsynth.dataset.writer import DatasetPaths, atomic_write_json

    rng = np.random.default_rng(seed)
    parts = [p for p, n in sorted(parts_mix.items()) for _ in range(n)]
    rng.shuffle(parts)
    model_ids = sorted(int(m) for m in rng.choice(np.arange(100, 104_000), size=len(parts), replace=False))
    bounds = np.cumsum([0.0] + [s for _, s in SPLIT_SHARES]) * len(parts)
    paths = DatasetPaths(root)
    images = annotations = 0
    for i, (model_id, p) in enumerate(zip(model_ids, parts, strict=True)):
        split = SPLIT_SHARES[int(np.searchsorted(bounds, i, side="right")) - 1][0]
        shard = synthetic_shard(model_id, p, split, rng)
        atomic_write_json(paths.shard(model_id), shard)
        images += len(shard["images"])
        annotations += len(shard["annotations"])
    return {"objects": len(parts), "images": images, "annotations": annotations}


def merge_child(root: Path, workers: int | None) -> None:
    """In a fresh process: import, merge, print wall and CPU seconds and peak RSS (its own and that of its
    worker processes, the largest of them) as JSON."""
    from opdsynth.dataset.writer import merge_shards

    before = resource.getrusage(resource.RUSAGE_SELF)
    t0 = time.perf_counter()
    counts = merge_shards(root, workers=workers)
    seconds = time.perf_counter() - t0
    me, kids = resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(resource.RUSAGE_CHILDREN)
    cpu_s = me.ru_utime + me.ru_stime - before.ru_utime - before.ru_stime + kids.ru_utime + kids.ru_stime
    result = {
        "seconds": seconds,
        "cpu_s": cpu_s,
        "peak_rss_mb": me.ru_maxrss / 1024,
        "rss_after_imports_mb": before.ru_maxrss / 1024,
        "worker_peak_rss_mb": kids.ru_maxrss / 1024,
        **vars(counts),
    }
    print(json.dumps(result))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--shards", type=Path, default=None, help="folder for the dataset (default: a temporary one)")
    ap.add_argument("--scale", type=float, default=1.0, help="fraction of the paper's object count (quick runs)")
    ap.add_argument("--repeat", type=int, default=3, help="merges to time (the median is reported)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument(
        "--workers", type=int, default=None, help="merge processes (default: merge_shards' own choice)"
    )
    ap.add_argument("--out", type=Path, default=Path("out/bench_merge.json"))
    ap.add_argument("--merge-child", type=Path, default=None, help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.merge_child is not None:
        merge_child(args.merge_child, args.workers)
        return
    mix = {p: max(1, round(n * args.scale)) for p, n in PARTS_MIX.items()}
    tmp = None
    root = args.shards
    if root is None:
        tmp = tempfile.mkdtemp(prefix="bench_merge_")
        root = Path(tmp)
    try:
        stamp = root / "bench_merge_shards.json"
        wanted = {"parts_mix": {str(k): v for k, v in mix.items()}, "seed": args.seed}
        if stamp.is_file() and json.loads(stamp.read_text())["params"] == wanted:
            made = json.loads(stamp.read_text())["made"]
            gen_s = None
        else:
            shutil.rmtree(root / "shards", ignore_errors=True)
            t0 = time.perf_counter()
            made = make_shards(root, mix, args.seed)
            gen_s = time.perf_counter() - t0
            stamp.write_text(json.dumps({"params": wanted, "made": made}))
        shard_bytes = sum(p.stat().st_size for p in (root / "shards").glob("*.json"))
        cmd = [sys.executable, __file__, "--merge-child", str(root)]
        cmd += ["--workers", str(args.workers)] if args.workers else []
        runs, load_before = [], os.getloadavg()
        for _ in range(args.repeat):
            child = subprocess.run(cmd, capture_output=True, text=True, check=True)
            runs.append(json.loads(child.stdout.strip().splitlines()[-1]))
        out_bytes = sum(p.stat().st_size for p in (root / "annotations").glob("*.json"))
        assert sum(runs[-1]["images"].values()) == made["images"], (runs[-1], made)
        assert sum(runs[-1]["annotations"].values()) == made["annotations"], (runs[-1], made)
        median = sorted(runs, key=lambda r: r["seconds"])[len(runs) // 2]
        result = {
            "command": " ".join([Path(sys.executable).name, *sys.argv]),
            "dataset": {**made, "shard_mb": shard_bytes / 2**20, "split_files_mb": out_bytes / 2**20},
            "generate_s": gen_s,
            "merge_s_median": median["seconds"],
            "merge_s_all": [r["seconds"] for r in runs],
            "merge_cpu_s_all": [r["cpu_s"] for r in runs],
            # the machine may be shared: wall time grows with its load (1-minute averages), CPU time much less
            "load_average_before_after": [load_before[0], os.getloadavg()[0]],
            "cores": len(os.sched_getaffinity(0)),
            "workers": args.workers,
            "peak_rss_mb_max": max(r["peak_rss_mb"] for r in runs),
            "worker_peak_rss_mb_max": max(r["worker_peak_rss_mb"] for r in runs),
            "rss_after_imports_mb": median["rss_after_imports_mb"],
            "images_per_split": median["images"],
            "annotations_per_split": median["annotations"],
            "targets": {"merge_s": 60, "peak_rss_mb": 4096},
        }
        # at most: the merging process plus every worker at its peak at once
        cores_used = args.workers or min(result["cores"], made["objects"] // 32)
        result["peak_rss_mb_bound"] = (
            result["peak_rss_mb_max"] + (cores_used if cores_used > 1 else 0) * result["worker_peak_rss_mb_max"]
        )
        result["ok"] = result["merge_s_median"] < 60 and result["peak_rss_mb_bound"] < 4096
    finally:
        if tmp is not None:
            shutil.rmtree(tmp, ignore_errors=True)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(result, indent=2) + "\n")
    print(json.dumps(result, indent=2))


if __name__ == "__main__":
    main()
