"""What benchmarks/bench_render.py measures of `--randomize`: full against none as a user runs it and object by
object in one renderer, each part of full alone, and what an environment map costs lavapipe. Each a function
returning a dict; temporary folders are removed before it returns.
"""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
from render_measures import FIRST_FRAME_SAMPLE, cpu_s, render_cli

from opdsynth.assets.relabel import relabel_parts
from opdsynth.render.plan import RenderConfig, plan_object
from opdsynth.render.sapien_renderer import SapienRenderer

# `--randomize full`'s images/s over `none`'s, for objects (bench_render.py) and scenes (bench_scenes.py): 0.85
# since full has the camera's effects (issue 23; 0.9 before, for light, materials, environment maps, depth noise)
FULL_VS_NONE_TARGET = 0.85


def randomize_cost(
    samples: Path, out: Path, trials: int, views: int, random_states: int, size: int, workers: int = 2
) -> dict:
    """Images/s and CPU per image of `--randomize full` against `none` over the seven samples as a user runs
    them: `opdsynth render --workers N` in a fresh process each time (start-up, the workers' first frames and
    environment maps, the merge: all counted), the two alternating and each order equally often. On a shared,
    loaded machine single runs swing by 2x, so three summaries of `trials` pairs: the median of the ratios
    within each pair (the two runs of a pair are adjacent and see about the same load), the ratio of the
    medians, and the ratio of the best runs (the least disturbed: most images/s, least CPU per image). Target:
    full >= 0.85 x none in images/s (FULL_VS_NONE_TARGET)."""
    manifest_path = out.parent / "randomize_manifest.json"
    relabel_parts(samples).save(manifest_path)
    shape = ("--views", str(views), "--random-states", str(random_states), "--size", str(size))
    runs: dict[str, list[dict]] = {"none": [], "full": []}
    for k in range(trials):
        for name in ("none", "full") if k % 2 == 0 else ("full", "none"):
            run = render_cli(samples, manifest_path, out, workers, (*shape, "--randomize", name))
            runs[name].append(
                {key: run[key] for key in ("images", "seconds", "images_per_s", "cpu_s", "cpu_ms_per_image")}
            )
    full, none = runs["full"], runs["none"]

    def summaries(key: str, best) -> dict:
        return {
            "median_of_pair_ratios": float(np.median([f[key] / n[key] for f, n in zip(full, none, strict=True)])),
            "ratio_of_medians": float(np.median([f[key] for f in full]) / np.median([n[key] for n in none])),
            "ratio_of_best": best(f[key] for f in full) / best(n[key] for n in none),
        }

    return {
        "command": f"opdsynth render --data-root SAMPLES --objects all --workers {workers} {' '.join(shape)} "
        "--randomize none|full",
        "workers": workers,
        "views": views,
        "random_states": random_states,
        "size": size,
        "runs": runs,
        "full_vs_none_images_per_s": summaries("images_per_s", max),
        "full_vs_none_cpu_per_image": summaries("cpu_ms_per_image", min),
    }


def randomize_variants(which: str) -> dict:
    """`none` and `full`, or (which="breakdown") also each part of `full` alone: light, materials, environment
    maps, depth noise, the camera's effects."""
    from dataclasses import replace

    from opdsynth.render.randomize import preset

    full = preset("full")
    out = {"none": preset("none"), "full": full}
    if which == "breakdown":
        off = {"light": None, "materials": None, "environment": None, "depth": None, "camera": None}
        for part in off:
            out[part] = replace(full, **{k: v for k, v in off.items() if k != part})
    return out


def randomize_interleaved(
    samples: Path, out: Path, trials: int, views: int, random_states: int, size: int, which: str = "full"
) -> dict:
    """`--randomize full` (and with which="breakdown" each of its parts alone) against `none`, object by object
    in one renderer: each object rendered with each, the order reversed per object and per trial, so that the
    load of a shared machine, which swings runs of whole datasets by 2x, hits all alike within seconds. CPU
    seconds of this process (its encoder threads included) and wall seconds, summed per mode over `trials`
    passes of the seven samples."""
    from opdsynth.batch.tasks import render_committed
    from opdsynth.render.backgrounds import load_backgrounds
    from opdsynth.render.pipeline import ObjectRenderer, ObjectTask

    manifest = relabel_parts(samples)
    cfgs = {
        n: RenderConfig(views=views, random_states=random_states, size=size, randomize=rz)
        for n, rz in randomize_variants(which).items()
    }
    backgrounds = load_backgrounds(None, size)
    renderer = SapienRenderer(cfgs["none"])
    objects = ObjectRenderer(renderer, backgrounds)
    sums = {n: {"cpu_s": 0.0, "seconds": 0.0, "images": 0} for n in cfgs}
    for rec in manifest.objects:  # untimed: this process's first scene, mesh reads and environment maps
        for cfg in cfgs.values():
            composites = min(cfg.backgrounds_per_image, len(backgrounds))
            task = ObjectTask(rec, str(samples / rec.path), cfg, 0, str(out / "warm"), None, "warm", composites)
            render_committed(task, objects)
    k = 0
    for _ in range(trials):
        for rec in manifest.objects:
            k += 1
            for name in list(cfgs) if k % 2 else list(cfgs)[::-1]:
                shutil.rmtree(out / name, ignore_errors=True)
                composites = min(cfgs[name].backgrounds_per_image, len(backgrounds))
                task = ObjectTask(
                    rec, str(samples / rec.path), cfgs[name], 0, str(out / name), None, name, composites
                )
                c0, t0 = time.process_time(), time.perf_counter()
                res = render_committed(task, objects)
                sums[name]["cpu_s"] += time.process_time() - c0
                sums[name]["seconds"] += time.perf_counter() - t0
                sums[name]["images"] += res.images
    renderer.close()
    shutil.rmtree(out, ignore_errors=True)
    for v in sums.values():
        v["images_per_s"] = v["images"] / v["seconds"]
        v["cpu_ms_per_image"] = 1000 * v["cpu_s"] / v["images"]
        v["vs_none_images_per_s"] = v["images_per_s"] / sums["none"]["images_per_s"]
        v["vs_none_cpu_per_image"] = v["cpu_ms_per_image"] / sums["none"]["cpu_ms_per_image"]
    return {
        "trials": trials,
        "views": views,
        "random_states": random_states,
        "size": size,
        "sums": sums,
        "full_vs_none_images_per_s": sums["full"]["vs_none_images_per_s"],
        "full_vs_none_cpu_per_image": sums["full"]["vs_none_cpu_per_image"],
    }


_ENV_FIRST_FRAME = """
import json, sys, time
t0, c0 = time.perf_counter(), time.process_time()
from pathlib import Path
from opdsynth.render.envmaps import environment_maps
from opdsynth.render.plan import RenderConfig, LightSpec, look_at_T_world_cam
from opdsynth.render.sapien_renderer import SapienRenderer
r = SapienRenderer(RenderConfig())
r.load(Path(sys.argv[1]), LightSpec(0.5, ((0.3, 0.2, -0.93), (-0.5, 0.4, -0.77)), (0.9, 0.45)))
t1, c1 = time.perf_counter(), time.process_time()
if sys.argv[2] == "map":
    r.set_environment_map(environment_maps()[0])
r.render(look_at_T_world_cam([-2.5, -0.8, 1.0], [0.0, 0.0, 0.0]))
t2, c2 = time.perf_counter(), time.process_time()
print(json.dumps({"first_frame_s": t2 - t1, "first_frame_cpu_s": c2 - c1, "process_to_frame_s": t2 - t0}))
"""


def environment_switch(samples: Path, renders: int = 12, rounds: int = 4) -> dict:
    """What a change of environment map costs lavapipe: sample 7179, `renders` views per block; per block one
    map (the black one that stands for none, then opdsynth's four, the order reversed each round). The CPU of a
    block's first render (right after the change) against that of its other renders, and each map's steady
    CPU per render against the black one's."""
    from opdsynth.render.envmaps import black_map

    manifest = relabel_parts(samples)
    rec = next(r for r in manifest.objects if r.model_id == FIRST_FRAME_SAMPLE)
    cfg = RenderConfig()
    r = SapienRenderer(cfg)
    plan = plan_object(cfg, 0, rec, 1)
    r.load(samples / rec.path / "mobility.urdf", plan.light)
    Ts = [np.array(it.view.T_world_cam) for it in plan.items[:renders]]
    maps = {"black": black_map(), **{m.name.split("-")[0]: m for m in r.environment_maps(None).values()}}
    for m in maps.values():  # first use of each map in this process: not what a change costs
        r.set_environment_map(m)
        r.render(Ts[0])
    first, steady = {n: 0.0 for n in maps}, {n: 0.0 for n in maps}
    for k in range(rounds):
        for name in list(maps) if k % 2 else list(maps)[::-1]:
            c0 = time.process_time()
            r.set_environment_map(maps[name])
            r.render(Ts[0])
            c1 = time.process_time()
            for T in Ts[1:]:
                r.render(T)
            first[name] += c1 - c0
            steady[name] += time.process_time() - c1
    r.close()
    per_steady = {n: steady[n] / (rounds * (len(Ts) - 1)) for n in maps}
    change = [first[n] / rounds - per_steady[n] for n in maps]
    return {
        "model_id": FIRST_FRAME_SAMPLE,
        "renders_per_block": len(Ts),
        "rounds": rounds,
        "change_cpu_ms": 1000 * float(np.median(change)),
        "steady_cpu_ms_per_render": {n: 1000 * v for n, v in per_steady.items()},
        "steady_vs_black": {n: v / per_steady["black"] for n, v in per_steady.items()},
    }


def environment_first_frame(samples: Path, trials: int) -> dict:
    """A fresh renderer process's first frame on sample 7179 without and with one of opdsynth's environment maps
    (its KTX already cached: the conversion, once per machine, is timed apart in a fresh cache), medians."""
    from opdsynth.render.envmaps import KINDS, latlong

    urdf = samples / str(FIRST_FRAME_SAMPLE) / "mobility.urdf"
    code = "import sapien, sys; sapien.Scene(); from opdsynth.render.envmaps import *; ktx_for(latlong(sys.argv[1]), 'x', Path(sys.argv[2]))"
    with tempfile.TemporaryDirectory() as fresh:
        c0, t0 = cpu_s(), time.perf_counter()
        subprocess.run([sys.executable, "-c", "from pathlib import Path; " + code, KINDS[0], fresh], check=True)
        convert = {
            "seconds": time.perf_counter() - t0,
            "cpu_s": cpu_s() - c0,
            "width": latlong(KINDS[0]).shape[1],
        }
    subprocess.run([sys.executable, "-c", _ENV_FIRST_FRAME, str(urdf), "map"], check=True, capture_output=True)
    out: dict = {"model_id": FIRST_FRAME_SAMPLE, "trials": trials, "ktx_conversion_once": convert}
    for mode in ("none", "map"):
        runs = []
        for _ in range(trials):
            p = subprocess.run(
                [sys.executable, "-c", _ENV_FIRST_FRAME, str(urdf), mode],
                check=True,
                capture_output=True,
                text=True,
            )
            runs.append(json.loads(p.stdout.strip().splitlines()[-1]))
        out[mode] = {k: float(np.median([r[k] for r in runs])) for k in runs[0]}
    return out
