"""Scene throughput and a renderer process's memory over many scenes (opdsynth/scenes/).

`rate`: the same `--scenes` scenes are rendered in one process with one renderer, once unmeasured (the first
load of each object's meshes and textures), then alternately per scene raw (build the room, and for every image
of the scene set its joint state and render it: the SAPIEN work that no pipeline can skip) and through the
pipeline (`render_scene`: the same renders plus the solo renders for
`visible_fraction`, annotation, PNG encoding, obj_info and the shard). Target: pipeline images/s >= 0.5 x raw
images/s. `memory`: `--rss-scenes` tiny scenes through one renderer in one process, its RSS after each; target:
flat after the first 20 (the growth from scene 20 to the last under 10% of the RSS at scene 20). `randomize`:
`--randomize-scenes` scenes through the pipeline with `--randomize none` and `full` in one renderer, each scene
with each preset, the order reversed per scene (as bench_render.py's interleaved measure for objects), once
unmeasured first; full's images/s over none's, target >= 0.85 (randomize_measures.FULL_VS_NONE_TARGET).

The pool of objects is the seven PartNet-Mobility samples by default (`--data-root` for another folder).
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

from opdsynth.assets.relabel import relabel_parts
from opdsynth.render.pipeline import current_rss_mb
from opdsynth.render.plan import RenderConfig
from opdsynth.render.randomize import preset
from opdsynth.scenes.geometry import object_geometry
from opdsynth.scenes.pipeline import render_scene
from opdsynth.scenes.plan import plan_scene
from opdsynth.scenes.records import FIRST_SCENE_ID, SceneConfig
from opdsynth.scenes.sapien_scene import SceneRenderer

sys.path.insert(0, str(Path(__file__).parent))
from randomize_measures import FULL_VS_NONE_TARGET  # noqa: E402

DEFAULT_SAMPLES = Path(__file__).resolve().parents[2] / "shared" / "partnet_mobility_samples"


def _pool(root: Path):
    records = [r for r in relabel_parts(root, seed=0).objects if r.parts]
    return records, {r.model_id: object_geometry(r, root) for r in records}


def raw_render(renderer: SceneRenderer, plan, root: Path) -> tuple[int, float, float]:
    """(images, build seconds, state + render seconds) of every image of `plan`, nothing else."""
    t0 = time.perf_counter()
    renderer.build(plan, root)
    t1 = time.perf_counter()
    n = 0
    for state in plan.states:
        renderer.set_state(state)
        for view in plan.views_of(state):  # drawn states have their own views
            renderer.render(np.array(view.T_world_cam))
            n += 1
    return n, t1 - t0, time.perf_counter() - t1


def rate(root: Path, config: SceneConfig, scenes: int, seed: int) -> dict:
    records, geometry = _pool(root)
    plans = [plan_scene(config, seed, FIRST_SCENE_ID + k, records, geometry) for k in range(scenes)]
    renderer = SceneRenderer(config.render, config.camera_spec)
    raw_images, build_s, render_s, pipe_images, pipe_s, parts = 0, 0.0, 0.0, 0, 0.0, 0
    try:
        renderer.render(np.eye(4))  # the process's first frames (pipelines, shader cache): not counted
        renderer.link_ids(np.eye(4))  # (the segmentation camera of the solo renders has its own shader)
        for plan in plans:  # and each scene once: meshes and textures read and uploaded the first time
            raw_render(renderer, plan, root)
        with tempfile.TemporaryDirectory() as out:
            for plan in plans:
                n, b, r = raw_render(renderer, plan, root)
                raw_images, build_s, render_s = raw_images + n, build_s + b, render_s + r
                t0 = time.perf_counter()
                result = render_scene(renderer, plan, config, root, out)
                pipe_s += time.perf_counter() - t0
                pipe_images += result.images
                parts += result.annotations
    finally:
        renderer.close()
    raw_rate = raw_images / (build_s + render_s)
    pipe_rate = pipe_images / pipe_s
    return {
        "scenes": scenes,
        "images": pipe_images,
        "annotations": parts,
        "raw_images_per_s": raw_rate,
        "raw_build_s": build_s,
        "raw_render_s": render_s,
        "raw_renders_only_images_per_s": raw_images / render_s,
        "pipeline_images_per_s": pipe_rate,
        "pipeline_s": pipe_s,
        "ratio": pipe_rate / raw_rate,
        "target_ratio": 0.5,
        "ok": pipe_rate / raw_rate >= 0.5,
    }


def randomize(root: Path, config: SceneConfig, scenes: int, seed: int) -> dict:
    """`full` against `none` scene by scene in one renderer: wall and CPU seconds (this process's, its encoder
    threads included) of `render_scene`, summed per preset."""
    records, geometry = _pool(root)
    configs = {n: replace(config, render=replace(config.render, randomize=preset(n))) for n in ("none", "full")}
    plans = {
        n: [plan_scene(c, seed, FIRST_SCENE_ID + k, records, geometry) for k in range(scenes)]
        for n, c in configs.items()
    }
    renderer = SceneRenderer(config.render, config.camera_spec)
    sums = {n: {"images": 0, "seconds": 0.0, "cpu_s": 0.0} for n in configs}
    try:
        with tempfile.TemporaryDirectory() as out:
            for k in range(scenes):  # unmeasured: first loads of meshes, textures, the room's materials
                for n in configs:
                    render_scene(renderer, plans[n][k], configs[n], root, Path(out) / "warm" / n)
            for k in range(scenes):
                for n in ("none", "full") if k % 2 == 0 else ("full", "none"):
                    c0, t0 = time.process_time(), time.perf_counter()
                    result = render_scene(renderer, plans[n][k], configs[n], root, Path(out) / n)
                    sums[n]["seconds"] += time.perf_counter() - t0
                    sums[n]["cpu_s"] += time.process_time() - c0
                    sums[n]["images"] += result.images
    finally:
        renderer.close()
    for v in sums.values():
        v["images_per_s"] = v["images"] / v["seconds"]
        v["cpu_ms_per_image"] = 1000 * v["cpu_s"] / v["images"]
    ratio = sums["full"]["images_per_s"] / sums["none"]["images_per_s"]
    return {
        "scenes": scenes,
        "sums": sums,
        "full_vs_none_images_per_s": ratio,
        "full_vs_none_cpu_per_image": sums["full"]["cpu_ms_per_image"] / sums["none"]["cpu_ms_per_image"],
        "target_ratio": FULL_VS_NONE_TARGET,
        "ok": ratio >= FULL_VS_NONE_TARGET,
    }


def memory(root: Path, config: SceneConfig, scenes: int, seed: int) -> dict:
    records, geometry = _pool(root)
    renderer = SceneRenderer(config.render, config.camera_spec)
    rss = []
    t0 = time.perf_counter()
    try:
        with tempfile.TemporaryDirectory() as out:
            for k in range(scenes):
                plan = plan_scene(config, seed, FIRST_SCENE_ID + k, records, geometry)
                render_scene(renderer, plan, config, root, out)
                rss.append(current_rss_mb())
    finally:
        renderer.close()
    first = rss[min(19, len(rss) - 1)]
    growth = (rss[-1] - first) / first
    return {
        "scenes": scenes,
        "seconds": time.perf_counter() - t0,
        "rss_mb_after_1": rss[0],
        "rss_mb_after_20": first,
        "rss_mb_last": rss[-1],
        "rss_mb_max_after_20": max(rss[19:] or rss),
        "growth_after_20": growth,
        "target_growth": 0.10,
        "ok": growth < 0.10,
        "rss_mb_every_10": rss[9::10],
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data-root", type=Path, default=DEFAULT_SAMPLES)
    ap.add_argument("--scenes", type=int, default=6, help="scenes of the rate comparison")
    ap.add_argument("--size", type=int, default=256)
    ap.add_argument("--views", type=int, default=4)
    ap.add_argument("--camera", default=None, help="default | opdmulti")
    ap.add_argument("--randomize-scenes", type=int, default=6, help="scenes of --randomize full vs none (0: skip)")
    ap.add_argument("--rss-scenes", type=int, default=200, help="tiny scenes of the memory run (0: skip)")
    ap.add_argument("--rss-size", type=int, default=64)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", type=Path, default=None, help="also write the results here (JSON)")
    args = ap.parse_args(argv)
    config = SceneConfig(render=RenderConfig(size=args.size), views=args.views, camera=args.camera)
    results = {"rate": rate(args.data_root, config, args.scenes, args.seed)}
    print(json.dumps({"rate": results["rate"]}, indent=2), flush=True)
    if args.randomize_scenes:
        results["randomize"] = randomize(args.data_root, config, args.randomize_scenes, args.seed)
        print(json.dumps({"randomize": results["randomize"]}, indent=2), flush=True)
    if args.rss_scenes:
        tiny = SceneConfig(render=RenderConfig(size=args.rss_size), objects=(2, 3), views=1)
        results["memory"] = memory(args.data_root, tiny, args.rss_scenes, args.seed)
        print(json.dumps({"memory": results["memory"]}, indent=2), flush=True)
    if args.out is not None:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(json.dumps(results, indent=2) + "\n")
    for name, r in results.items():  # a benchmark reports its targets; it does not fail on them (a busy machine)
        print(f"{name}: target {'met' if r['ok'] else 'NOT met'}", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
