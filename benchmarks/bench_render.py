"""Render throughput on the seven real PartNet-Mobility samples (make bench).

The headline, `seven_samples`: `opdsynth render --workers 2` over the seven samples as a user runs it (a fresh
CLI process, the manifest made beforehand and not timed), against 0.5 x 5 x the raw renders/s measured just
before each trial; `first_frame`: the start-up of a fresh renderer process with SAPIEN's computed BRDF table
(what every process paid before) and with the flat one opdsynth now gives it; `cpu_per_image_2_vs_1_workers`:
the CPU per image of 2 workers over that of 1 (target <= 1.15); `views_together`: one camera moved per view
against one camera per view drawn after a single scene update.

Also reports: the raw SAPIEN render + PNG encode rate (the floor) in one and in two concurrent
processes, the one-off cost of a renderer process (its first frame), the pipeline's images per second, ms per
render and per encode, CPU time per image and the cores each configuration keeps busy, peak memory per worker,
scaling at 1 and 2 worker processes (end to end and in steady state), and memory growth over 1,000 renders in
one process. Targets: pipeline images/s >= 0.5 x 5 x raw renders/s (each render yields five images); 2 workers
>= 1.7 x 1 worker; memory growth < 10% over 1,000 renders. A second worker can only add what the first leaves
idle: on a machine where one worker keeps most cores busy (`cores_busy`), 1.7x is out of reach by construction.

The samples are rendered `--repeat` times under distinct model ids. The 1- and 2-worker runs that the target
compares are repeated `--trials` times, alternately, and the median of each is reported. Steady-state rates are marginal: the extra
images over the extra seconds between a run of `--repeat` and one of 2 x `--repeat` copies, so that the
per-process start-up and the tail cancel out; being differences of two runs they vary more from run to run.
"""

from __future__ import annotations

import argparse
import json
import multiprocessing as mp
import os
import resource
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np

from opdsynth.assets.relabel import relabel_parts
from opdsynth.batch.runner import RunConfig, run_dataset
from opdsynth.render.pipeline import current_rss_mb
from opdsynth.render.plan import RenderConfig, plan_object
from opdsynth.render.sapien_renderer import SapienRenderer

DEFAULT_SAMPLES = Path(__file__).resolve().parents[2] / "shared" / "partnet_mobility_samples"
FIRST_FRAME_SAMPLE = 7179  # textured; its first frame also uploads its textures


def raw_floor(root: Path, manifest, renders_per_object: int) -> dict:
    """Render + one PNG encode per frame, nothing else: the floor to compare the pipeline with."""
    cfg = RenderConfig()
    r = SapienRenderer(cfg)
    first = manifest.objects[0]
    r.load(root / str(first.model_id) / "mobility.urdf", plan_object(cfg, 0, first, 1).light)
    w0, c0 = time.perf_counter(), time.process_time()
    r.render(np.eye(4))  # first frame of a process: SAPIEN's one-off GPU set-up, not counted in the rate
    first_s, first_cpu_s = time.perf_counter() - w0, time.process_time() - c0
    n, t_render, t_encode = 0, 0.0, 0.0
    for rec in manifest.objects:
        plan = plan_object(cfg, 0, rec, 1)
        r.load(root / str(rec.model_id) / "mobility.urdf", plan.light)
        for item in plan.items[:renders_per_object]:
            r.set_qpos(dict(item.state.qpos))
            t0 = time.perf_counter()
            frame = r.render(np.array(item.view.T_world_cam))
            t1 = time.perf_counter()
            cv2.imencode(".png", frame.rgb, [cv2.IMWRITE_PNG_COMPRESSION, cfg.png_compression])
            t_encode += time.perf_counter() - t1
            t_render += t1 - t0
            n += 1
    r.close()
    return {
        "renders": n,
        "renders_per_s": n / (t_render + t_encode),
        "ms_per_render": 1000 * t_render / n,
        "ms_per_encode": 1000 * t_encode / n,
        "first_frame_s": first_s,
        "first_frame_cpu_s": first_cpu_s,
    }


def _raw_in_subprocess(root: Path) -> dict:
    return raw_floor(root, relabel_parts(root), 25)


def raw_parallel(root: Path, processes: int) -> dict:
    """The raw floor in `processes` concurrent processes: how far rendering itself scales on this machine."""
    with mp.get_context("spawn").Pool(processes) as pool:
        parts = pool.map(_raw_in_subprocess, [root] * processes)
    return {
        "processes": processes,
        "renders_per_s": sum(p["renders_per_s"] for p in parts),
        "ms_per_render": [p["ms_per_render"] for p in parts],
    }


def first_frame(samples: Path, model_id: int, trials: int) -> dict:
    """A fresh renderer process's first frame, with SAPIEN's own BRDF table (before) and the flat one (now)."""
    from opdsynth.render.warmup import first_frame_cost

    urdf = samples / str(model_id) / "mobility.urdf"
    runs: dict[str, list[dict]] = {"computed_brdf_lut": [], "flat_brdf_lut": []}
    for _ in range(trials):
        for key in runs:
            runs[key].append(first_frame_cost(urdf, views=2, computed_brdf_lut=key == "computed_brdf_lut"))
    out = {"model_id": model_id, "trials": trials, "later_objects": later_objects(samples, trials)}
    for key, rs in runs.items():
        out[key] = {
            "first_frame_s": float(np.median([r["steps"]["first_frame"]["s"] for r in rs])),
            "first_frame_cpu_s": float(np.median([r["steps"]["first_frame"]["cpu_s"] for r in rs])),
            "process_s": float(np.median([r["process_s"] for r in rs])),  # interpreter start to exit
            "steps_of_median_run": sorted(rs, key=lambda r: r["steps"]["first_frame"]["s"])[len(rs) // 2]["steps"],
        }
    return out


LATER_ORDER = (7179, 45780, 40147, 47645, 7236, 20279, 11700)  # the most texture memory first


def later_objects(samples: Path, trials: int) -> dict:
    """The first frames of objects 2..7 loaded in turn into one fresh renderer process, with glibc's default
    allocator settings and with `reuse_freed_memory`: CPU seconds and minor page faults, medians of `trials`."""
    from opdsynth.render.warmup import first_frame_cost

    first, *more = (samples / str(i) / "mobility.urdf" for i in LATER_ORDER)
    out = {"order": list(LATER_ORDER)}
    for reuse in (False, True):
        cpu, faults = [], []
        for _ in range(trials):
            steps = first_frame_cost(first, views=1, more=tuple(more), reuse_memory=reuse)["steps"]
            later = [v for k, v in steps.items() if k.startswith("first_frame_")]
            cpu.append(sum(v["cpu_s"] for v in later))
            faults.append(sum(v["minor_faults"] for v in later))
        out["reuse_freed_memory" if reuse else "glibc_defaults"] = {
            "cpu_s": float(np.median(cpu)),
            "minor_faults": float(np.median(faults)),
        }
    return out


def seven_samples_cli(
    samples: Path, manifest_path: Path, out: Path, workers: int = 2, extra: tuple[str, ...] = ()
) -> dict:
    """`opdsynth render --workers N [extra]` over the samples in a fresh process: interpreter, imports, pool,
    merge."""
    shutil.rmtree(out, ignore_errors=True)
    cmd = [sys.executable, "-m", "opdsynth_cli.main", "render", "--data-root", str(samples), "--manifest"]
    cmd += [str(manifest_path), "--objects", "all", "--out", str(out), "--workers", str(workers), *extra]
    kids = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    proc = subprocess.run(cmd, capture_output=True, text=True)
    wall = time.perf_counter() - t0
    after = resource.getrusage(resource.RUSAGE_CHILDREN)  # the CLI and the workers it waited for
    if proc.returncode != 0:
        raise RuntimeError(f"{' '.join(cmd)} failed ({proc.returncode}): {proc.stderr[-2000:]}")
    report = json.loads((out / "report.json").read_text())
    shutil.rmtree(out, ignore_errors=True)
    cpu = (after.ru_utime + after.ru_stime) - (kids.ru_utime + kids.ru_stime)
    return {
        "command": " ".join(["opdsynth", *cmd[3:]]),
        "workers": workers,
        "images": report["images"],
        "renders": report["timings"]["renders"],
        "seconds": wall,
        "images_per_s": report["images"] / wall,
        "cpu_s": cpu,
        "cpu_ms_per_image": 1000 * cpu / report["images"],
    }


def seven_samples(samples: Path, manifest, out: Path, trials: int) -> dict:
    """Each trial: the raw floor, then the seven samples end to end; the target is 0.5 x 5 x that raw rate."""
    manifest_path = out.parent / "seven_samples_manifest.json"
    manifest.save(manifest_path)
    trials_out = []
    for _ in range(trials):
        raw = raw_floor(samples, manifest, 25)
        run = seven_samples_cli(samples, manifest_path, out)
        target = 0.5 * 5 * raw["renders_per_s"]
        trials_out.append({**run, "raw_renders_per_s": raw["renders_per_s"], "target_images_per_s": target})
    for t in trials_out:
        t["vs_target"] = t["images_per_s"] / t["target_images_per_s"]
    median = sorted(trials_out, key=lambda t: t["vs_target"])[(len(trials_out) - 1) // 2]
    return {"median": median, "trials": trials_out}


def views_together(samples: Path, manifest, views: int = 5, rounds: int = 5) -> dict:
    """CPU ms per render of one camera moved to each view in turn (what the renderer does) against `views`
    cameras, one per view, drawn after a single scene update; and whether both give the same pictures."""
    import sapien

    from opdsynth.render.sapien_renderer import entity_pose_from_T_world_cam

    cfg = RenderConfig(views=views)
    rec = manifest.objects[0]
    plan = plan_object(cfg, 0, rec, 1)
    r = SapienRenderer(cfg)
    r.load(samples / str(rec.model_id) / "mobility.urdf", plan.light)
    first_state = [item for item in plan.items if item.state == plan.items[0].state]
    r.set_qpos(dict(first_state[0].state.qpos))
    poses = [sapien.Pose(entity_pose_from_T_world_cam(np.array(it.view.T_world_cam))) for it in first_state]
    cams = [r.camera] + [r.add_camera(f"view{k}") for k in range(1, len(poses))]
    names = ("Color", "Position", "Segmentation")

    def one_camera() -> list:
        out = []
        for pose in poses:
            r.camera.set_entity_pose(pose)
            r.scene.update_render()
            r.camera.take_picture()
            out.append([r.camera.get_picture(n) for n in names])
        return out

    def together() -> list:
        for cam, pose in zip(cams, poses, strict=True):
            cam.set_entity_pose(pose)
        r.scene.update_render()
        for cam in cams:
            cam.take_picture()
        return [[cam.get_picture(n) for n in names] for cam in cams]

    same = all(
        np.array_equal(a, b)
        for va, vb in zip(one_camera(), together(), strict=True)
        for a, b in zip(va, vb, strict=True)
    )
    cpu = {"one_camera_moved": [], "one_camera_per_view": []}
    for _ in range(rounds):  # alternated, so that other load on the machine hits both alike
        for key, fn in (("one_camera_moved", one_camera), ("one_camera_per_view", together)):
            c0 = time.process_time()
            fn()
            cpu[key].append(1000 * (time.process_time() - c0) / len(poses))
    r.close()
    res = {k: float(np.median(v)) for k, v in cpu.items()}
    return {"model_id": rec.model_id, "views": len(poses), "cpu_ms_per_render": res, "same_pictures": same}


def memory_flat(root: Path, manifest, renders: int) -> dict:
    """RSS after 100 and after `renders` renders in one process, swapping objects in one scene."""
    cfg = RenderConfig()
    r = SapienRenderer(cfg)
    rss, n = {}, 0
    while n < renders:
        for rec in manifest.objects:
            plan = plan_object(cfg, 0, rec, 1)
            r.load(root / str(rec.model_id) / "mobility.urdf", plan.light)
            for item in plan.items[:25]:
                r.set_qpos(dict(item.state.qpos))
                r.render(np.array(item.view.T_world_cam))
                n += 1
                if n in (100, renders):
                    rss[n] = current_rss_mb()
                if n >= renders:
                    break
            if n >= renders:
                break
    r.close()
    return {
        "rss_mb_at_100": rss[100],
        f"rss_mb_at_{renders}": rss[renders],
        "growth": rss[renders] / rss[100] - 1.0,
    }


def repeated_root(samples: Path, repeat: int, into: Path) -> Path:
    """The seven samples `repeat` times under distinct model ids (k * 1_000_000 + id), as symlinks."""
    into.mkdir(parents=True, exist_ok=True)
    for k in range(repeat):
        for folder in sorted(p for p in samples.iterdir() if p.is_dir() and p.name.isdigit()):
            link = into / str(k * 1_000_000 + int(folder.name))
            if not link.exists():
                link.symlink_to(folder.resolve(), target_is_directory=True)
    return into


def _cpu_s() -> float:
    """CPU seconds of this process and of its finished children (pool workers are joined when a run ends)."""
    me, kids = resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(resource.RUSAGE_CHILDREN)
    return me.ru_utime + me.ru_stime + kids.ru_utime + kids.ru_stime


def pipeline(root: Path, workers: int, out: Path, encode_threads: int = 2, one_core: bool = False) -> dict:
    """One `run_dataset` over `root`; with `one_core` the run (and the workers it spawns) may use one core only."""
    shutil.rmtree(out, ignore_errors=True)
    cfg = RenderConfig(encode_threads=encode_threads)
    cores = os.sched_getaffinity(0)
    if one_core:
        os.sched_setaffinity(0, {min(cores)})
    try:
        cpu0, t0 = _cpu_s(), time.perf_counter()
        rep = run_dataset(RunConfig(out=out, render=cfg, data_root=root, objects="all", workers=workers, seed=0))
        wall, cpu = time.perf_counter() - t0, _cpu_s() - cpu0
    finally:
        os.sched_setaffinity(0, cores)
    report = json.loads(rep.report_path.read_text())
    t = report["timings"]
    done = [r for r in report["per_object"] if r["ok"]]
    last_end = {}
    for r in done:
        last_end[r["pid"]] = max(last_end.get(r["pid"], 0.0), r["end_unix_s"])
    shutil.rmtree(out, ignore_errors=True)
    return {
        "workers": workers,
        "encode_threads": encode_threads,
        "cores_allowed": 1 if one_core else len(cores),
        "objects": len(done),
        "images": report["images"],
        "renders": t["renders"],
        "seconds": wall,
        "images_per_s": report["images"] / wall,
        "ms_per_render": 1000 * t["render_s"] / t["renders"],
        "ms_per_render_for_annotate_and_encode": 1000 * t["encode_s"] / t["renders"],
        "cpu_s": cpu,
        "cores_busy": cpu / wall,
        "cpu_ms_per_image": 1000 * cpu / report["images"],
        # how long the first worker to run out of objects waited for the last one
        "tail_s": max(last_end.values()) - min(last_end.values()),
        "peak_rss_mb_per_worker": max(r["peak_rss_mb"] for r in done),
    }


def median_run(runs: list[dict]) -> dict:
    """The run with the median images per second (the lower middle one for an even count)."""
    return sorted(runs, key=lambda r: r["images_per_s"])[(len(runs) - 1) // 2]


def marginal(small: dict, big: dict) -> dict:
    """Steady-state rate between two runs of the same configuration: start-up and tail cancel out."""
    d_images, d_s, d_cpu = (
        big["images"] - small["images"],
        big["seconds"] - small["seconds"],
        big["cpu_s"] - small["cpu_s"],
    )
    return {
        "images_per_s": d_images / d_s,
        "cores_busy": d_cpu / d_s,
        "cpu_ms_per_image": 1000 * d_cpu / d_images,
    }


def summary(res: dict) -> str:
    rows = [f"{'run':<34}{'images/s':>9}{'cores busy':>11}{'CPU ms/img':>11}{'tail s':>8}"]
    for key, v in res.items():
        if key.startswith("pipeline_"):
            rows.append(
                f"{key[9:]:<34}{v['images_per_s']:>9.1f}{v['cores_busy']:>11.2f}{v['cpu_ms_per_image']:>11.2f}"
                f"{v['tail_s']:>8.1f}"
            )
    for key, v in res["steady_state"].items():
        rows.append(
            f"{'steady ' + key:<34}{v['images_per_s']:>9.1f}{v['cores_busy']:>11.2f}{v['cpu_ms_per_image']:>11.2f}"
        )
    rows.append(
        f"raw {res['raw']['renders_per_s']:.1f} renders/s; first frame of a process "
        f"{res['raw']['first_frame_s']:.1f} s ({res['raw']['first_frame_cpu_s']:.1f} CPU s)"
    )
    ff = res["first_frame"]
    rows.append(
        "first frame of a fresh renderer process (median of {n}, sample {m}): {a:.2f} s ({b:.2f} CPU s) with "
        "SAPIEN's computed BRDF table, {c:.2f} s ({d:.2f} CPU s) with the flat one".format(
            n=ff["trials"],
            m=ff["model_id"],
            a=ff["computed_brdf_lut"]["first_frame_s"],
            b=ff["computed_brdf_lut"]["first_frame_cpu_s"],
            c=ff["flat_brdf_lut"]["first_frame_s"],
            d=ff["flat_brdf_lut"]["first_frame_cpu_s"],
        )
    )
    lo = ff["later_objects"]
    rows.append(
        "first frames of objects 2-7 in one process: {a:.2f} CPU s, {b:.0f} page faults with glibc's defaults; "
        "{c:.2f} CPU s, {d:.0f} page faults with reuse_freed_memory".format(
            a=lo["glibc_defaults"]["cpu_s"],
            b=lo["glibc_defaults"]["minor_faults"],
            c=lo["reuse_freed_memory"]["cpu_s"],
            d=lo["reuse_freed_memory"]["minor_faults"],
        )
    )
    for t in res["seven_samples"]["trials"]:
        rows.append(
            f"seven samples, {t['command'].split(' --out')[0]} ...: {t['images']} images in {t['seconds']:.2f} s = "
            f"{t['images_per_s']:.1f} images/s ({t['cpu_ms_per_image']:.1f} CPU ms/image); raw "
            f"{t['raw_renders_per_s']:.1f} renders/s -> target {t['target_images_per_s']:.1f}: {t['vs_target']:.2f}x"
        )
    vt = res["views_together"]
    rows.append(
        f"views of one state ({vt['views']}, sample {vt['model_id']}), CPU ms per render: one camera moved "
        f"{vt['cpu_ms_per_render']['one_camera_moved']:.2f}, one camera per view after one scene update "
        f"{vt['cpu_ms_per_render']['one_camera_per_view']:.2f}; same pictures: {vt['same_pictures']}"
    )
    for key, runs in res["trials_images_per_s"].items():
        rows.append(f"trials {key}: " + ", ".join(f"{x:.1f}" for x in runs) + " images/s (median kept)")
    rows += [f"{k}: {v:.3f}" if isinstance(v, float) else f"{k}: {v}" for k, v in res["targets"].items()]
    return "\n".join(rows)


def ratio(a: dict, b: dict) -> float:
    return a["images_per_s"] / b["images_per_s"]


def randomize_cost(
    samples: Path, out: Path, trials: int, views: int, random_states: int, size: int, workers: int = 2
) -> dict:
    """Images/s and CPU per image of `--randomize full` against `none` over the seven samples as a user runs
    them: `opdsynth render --workers N` in a fresh process each time (start-up, the workers' first frames and
    environment maps, the merge: all counted), the two alternating and each order equally often. On a shared,
    loaded machine single runs swing by 2x, so three summaries of `trials` pairs: the median of the ratios
    within each pair (the two runs of a pair are adjacent and see about the same load), the ratio of the
    medians, and the ratio of the best runs (the least disturbed: most images/s, least CPU per image). Target:
    full >= 0.9 x none in images/s."""
    manifest_path = out.parent / "randomize_manifest.json"
    relabel_parts(samples).save(manifest_path)
    shape = ("--views", str(views), "--random-states", str(random_states), "--size", str(size))
    runs: dict[str, list[dict]] = {"none": [], "full": []}
    for k in range(trials):
        for name in ("none", "full") if k % 2 == 0 else ("full", "none"):
            run = seven_samples_cli(samples, manifest_path, out, workers, (*shape, "--randomize", name))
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
        "views": views,
        "random_states": random_states,
        "size": size,
        "runs": runs,
        "full_vs_none_images_per_s": summaries("images_per_s", max),
        "full_vs_none_cpu_per_image": summaries("cpu_ms_per_image", min),
    }


def randomize_variants(which: str) -> dict:
    """`none` and `full`, or (which="breakdown") also each part of `full` alone: light, materials, environment
    maps, depth noise."""
    from dataclasses import replace

    from opdsynth.render.randomize import preset

    full = preset("full")
    out = {"none": preset("none"), "full": full}
    if which == "breakdown":
        off = {"light": None, "materials": None, "environment": None, "depth": None}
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
    from opdsynth.render.backgrounds import load_backgrounds
    from opdsynth.render.pipeline import ObjectTask, render_object

    manifest = relabel_parts(samples)
    cfgs = {
        n: RenderConfig(views=views, random_states=random_states, size=size, randomize=rz)
        for n, rz in randomize_variants(which).items()
    }
    backgrounds = load_backgrounds(None, size)
    renderer = SapienRenderer(cfgs["none"])
    sums = {n: {"cpu_s": 0.0, "seconds": 0.0, "images": 0} for n in cfgs}
    for rec in manifest.objects:  # untimed: this process's first scene, mesh reads and environment maps
        for cfg in cfgs.values():
            task = ObjectTask(rec, str(samples / rec.path), cfg, 0, str(out / "warm"), None, "warm")
            render_object(renderer, task, backgrounds)
    k = 0
    for _ in range(trials):
        for rec in manifest.objects:
            k += 1
            for name in list(cfgs) if k % 2 else list(cfgs)[::-1]:
                shutil.rmtree(out / name, ignore_errors=True)
                task = ObjectTask(rec, str(samples / rec.path), cfgs[name], 0, str(out / name), None, name)
                c0, t0 = time.process_time(), time.perf_counter()
                res = render_object(renderer, task, backgrounds)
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
        c0, t0 = _cpu_s(), time.perf_counter()
        subprocess.run([sys.executable, "-c", "from pathlib import Path; " + code, KINDS[0], fresh], check=True)
        convert = {
            "seconds": time.perf_counter() - t0,
            "cpu_s": _cpu_s() - c0,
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


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--samples", type=Path, default=DEFAULT_SAMPLES)
    ap.add_argument("--memory-renders", type=int, default=1000)
    ap.add_argument("--repeat", type=int, default=2, help="render the samples this many times")
    ap.add_argument("--trials", type=int, default=3, help="runs of the 1- and 2-worker pair (median kept)")
    ap.add_argument("--first-frame-trials", type=int, default=2, help="fresh processes per BRDF table choice")
    ap.add_argument("--out", type=Path, default=Path("out/bench_render.json"))
    ap.add_argument(
        "--seven-samples-only",
        action="store_true",
        help="only the seven samples end to end against 0.5 x 5 x raw renders/s (--trials runs); print them",
    )
    ap.add_argument(
        "--randomize-only",
        action="store_true",
        help="only --randomize full against none over the seven samples (--trials runs each, --views, "
        "--random-states, --size); print them",
    )
    ap.add_argument("--views", type=int, default=5, help="with --randomize-only")
    ap.add_argument("--random-states", type=int, default=3, help="with --randomize-only")
    ap.add_argument("--size", type=int, default=256, help="with --randomize-only")
    ap.add_argument("--workers", type=int, default=2, help="with --randomize-only: of each opdsynth render")
    ap.add_argument(
        "--randomize-breakdown",
        action="store_true",
        help="only the interleaved runs, with each part of full alone (light, materials, environment, depth)",
    )
    args = ap.parse_args()
    tmp = Path(tempfile.mkdtemp(prefix="opdsynth-bench-"))
    if args.randomize_breakdown:
        il = randomize_interleaved(
            args.samples, tmp / "il", args.trials, args.views, args.random_states, args.size, "breakdown"
        )
        for name, v in il["sums"].items():
            print(
                f"interleaved, {name}: {v['images']} images, {v['images_per_s']:.1f} images/s "
                f"({v['vs_none_images_per_s']:.3f} of none), {v['cpu_ms_per_image']:.2f} CPU ms/image "
                f"({v['vs_none_cpu_per_image']:.3f} x none)"
            )
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.with_name("bench_randomize_breakdown.json").write_text(json.dumps(il, indent=1))
        shutil.rmtree(tmp, ignore_errors=True)
        return 0
    if args.randomize_only:
        rz = randomize_cost(
            args.samples, tmp / "rz", args.trials, args.views, args.random_states, args.size, args.workers
        )
        for name in ("none", "full"):
            for t in rz["runs"][name]:
                print(
                    f"opdsynth render --randomize {name} (fresh process, {args.workers} workers): {t['images']} "
                    f"images in {t['seconds']:.2f} s = {t['images_per_s']:.1f} images/s, "
                    f"{t['cpu_s']:.1f} CPU s = {t['cpu_ms_per_image']:.1f} CPU ms/image"
                )
        for what, key in (
            ("images/s", "full_vs_none_images_per_s"),
            ("CPU per image", "full_vs_none_cpu_per_image"),
        ):
            r = rz[key]
            print(
                f"full / none, {what}: {r['median_of_pair_ratios']:.2f} (median of pair ratios), "
                f"{r['ratio_of_medians']:.2f} (ratio of medians), {r['ratio_of_best']:.2f} (ratio of best runs)"
            )
        il = randomize_interleaved(
            args.samples, tmp / "il", args.trials, args.views, args.random_states, args.size
        )
        for name, v in il["sums"].items():
            print(
                f"interleaved, {name}: {v['images']} images in {v['seconds']:.2f} s = {v['images_per_s']:.1f} "
                f"images/s, {v['cpu_s']:.1f} CPU s = {v['cpu_ms_per_image']:.1f} CPU ms/image"
            )
        print(
            f"interleaved object by object, full / none: {il['full_vs_none_images_per_s']:.2f} of the images/s, "
            f"{il['full_vs_none_cpu_per_image']:.2f} x the CPU per image"
        )
        e2e = rz["full_vs_none_images_per_s"]["median_of_pair_ratios"]
        met = "met" if min(e2e, il["full_vs_none_images_per_s"]) >= 0.9 else "NOT met"
        print(
            f"target images/s >= 0.9 x none: {met} ({e2e:.2f} as opdsynth render runs, median of pair ratios; "
            f"{il['full_vs_none_images_per_s']:.2f} interleaved)"
        )
        ff = environment_first_frame(args.samples, max(args.first_frame_trials, 1))
        cv = ff["ktx_conversion_once"]
        print(
            f"first frame of sample {ff['model_id']} in a fresh process: {ff['none']['first_frame_s']:.2f} s "
            f"({ff['none']['first_frame_cpu_s']:.2f} CPU s) without an environment map, "
            f"{ff['map']['first_frame_s']:.2f} s ({ff['map']['first_frame_cpu_s']:.2f} CPU s) with one (KTX cached); "
            f"the KTX conversion, once per machine and map: {cv['seconds']:.1f} s ({cv['cpu_s']:.1f} CPU s, "
            f"{cv['width']} px wide lat-long); medians of {ff['trials']}"
        )
        sw = environment_switch(args.samples)
        steady = ", ".join(f"{n} {v:.2f}" for n, v in sw["steady_vs_black"].items() if n != "black")
        print(
            f"a change of environment map (sample {sw['model_id']}): {sw['change_cpu_ms']:.1f} CPU ms on the render "
            f"after it, against {sw['steady_cpu_ms_per_render']['black']:.1f} CPU ms a render with the black map; "
            f"a fixed map's render against the black one's: {steady}"
        )
        args.out.parent.mkdir(parents=True, exist_ok=True)
        record = {"runs": rz, "interleaved": il, "environment_first_frame": ff, "environment_switch": sw}
        args.out.with_name("bench_randomize.json").write_text(json.dumps(record, indent=1))
        shutil.rmtree(tmp, ignore_errors=True)
        return 0
    manifest = relabel_parts(args.samples)
    if args.seven_samples_only:
        seven = seven_samples(args.samples, manifest, tmp / "seven", args.trials)
        for t in seven["trials"]:
            print(
                f"{t['images_per_s']:.1f} images/s, target {t['target_images_per_s']:.1f} "
                f"(raw {t['raw_renders_per_s']:.1f} renders/s): {t['vs_target']:.2f}x; "
                f"{t['seconds']:.2f} s, {t['cpu_s']:.1f} CPU s; load {os.getloadavg()[0]:.1f}"
            )
        print(f"median {seven['median']['vs_target']:.2f}x of the target")
        shutil.rmtree(tmp, ignore_errors=True)
        return 0
    root = repeated_root(args.samples, args.repeat, tmp / "objects")
    res = {
        "cpu_count": os.cpu_count(),
        "cores_allowed": len(os.sched_getaffinity(0)),
        "objects": len(manifest.objects) * args.repeat,
        "load_average_before": os.getloadavg(),
    }
    res["raw"] = raw_floor(args.samples, manifest, 25)
    res["first_frame"] = first_frame(args.samples, FIRST_FRAME_SAMPLE, args.first_frame_trials)
    res["seven_samples"] = seven_samples(args.samples, manifest, tmp / "seven", args.trials)
    res["views_together"] = views_together(args.samples, manifest)
    res["raw_2_processes"] = raw_parallel(args.samples, 2)
    res["pipeline_inprocess"] = pipeline(root, 0, tmp / "w0")
    # The pair the scaling target compares, run alternately `--trials` times; the median run of each is kept.
    trials = {1: [], 2: []}
    for _ in range(args.trials):
        for w in (1, 2):
            trials[w].append(pipeline(root, w, tmp / f"w{w}"))
    res["pipeline_1_worker"], res["pipeline_2_workers"] = median_run(trials[1]), median_run(trials[2])
    res["trials_images_per_s"] = {f"{w}_workers": [t["images_per_s"] for t in trials[w]] for w in (1, 2)}
    # Without encoder threads each worker uses about one core, which isolates the executor's own scaling.
    res["pipeline_1_worker_inline_encode"] = pipeline(root, 1, tmp / "w1i", encode_threads=0)
    res["pipeline_2_workers_inline_encode"] = pipeline(root, 2, tmp / "w2i", encode_threads=0)
    # The per-core baseline: one worker confined to one core (the spawned worker inherits the affinity).
    res["pipeline_1_worker_on_1_core"] = pipeline(root, 1, tmp / "w1c", one_core=True)
    # Twice the objects, for the steady-state (marginal) rates.
    big = repeated_root(args.samples, 2 * args.repeat, tmp / "objects_x2")
    res["pipeline_1_worker_x2"] = pipeline(big, 1, tmp / "w1x")
    res["pipeline_2_workers_x2"] = pipeline(big, 2, tmp / "w2x")
    res["pipeline_1_worker_on_1_core_x2"] = pipeline(big, 1, tmp / "w1cx", one_core=True)
    steady = {
        "1_worker": marginal(res["pipeline_1_worker"], res["pipeline_1_worker_x2"]),
        "2_workers": marginal(res["pipeline_2_workers"], res["pipeline_2_workers_x2"]),
        "1_worker_on_1_core": marginal(res["pipeline_1_worker_on_1_core"], res["pipeline_1_worker_on_1_core_x2"]),
    }
    res["steady_state"] = steady
    res["memory"] = memory_flat(args.samples, manifest, args.memory_renders)
    floor = 0.5 * 5 * res["raw"]["renders_per_s"]
    best1 = max(res["pipeline_inprocess"]["images_per_s"], res["pipeline_1_worker"]["images_per_s"])
    scaling = ratio(res["pipeline_2_workers"], res["pipeline_1_worker"])
    seven = res["seven_samples"]["median"]
    cpu_ratio = res["pipeline_2_workers"]["cpu_ms_per_image"] / res["pipeline_1_worker"]["cpu_ms_per_image"]
    ff = res["first_frame"]
    res["targets"] = {
        "seven_samples_images_per_s (render --workers 2, median trial)": seven["images_per_s"],
        "seven_samples_target (0.5 x 5 x raw renders/s of that trial)": seven["target_images_per_s"],
        "seven_samples_vs_target": seven["vs_target"],
        "seven_samples_target_met": seven["vs_target"] >= 1.0,
        "cpu_ms_per_image_1_worker": res["pipeline_1_worker"]["cpu_ms_per_image"],
        "cpu_ms_per_image_2_workers": res["pipeline_2_workers"]["cpu_ms_per_image"],
        "cpu_per_image_2_vs_1_workers": cpu_ratio,
        "cpu_per_image_2_vs_1_workers_at_most_1.15": cpu_ratio <= 1.15,
        "first_frame_s_computed_brdf_lut": ff["computed_brdf_lut"]["first_frame_s"],
        "first_frame_s_flat_brdf_lut": ff["flat_brdf_lut"]["first_frame_s"],
        "first_frame_cpu_s_computed_brdf_lut": ff["computed_brdf_lut"]["first_frame_cpu_s"],
        "first_frame_cpu_s_flat_brdf_lut": ff["flat_brdf_lut"]["first_frame_cpu_s"],
        "pipeline_images_per_s_1_process": best1,
        "target_images_per_s (0.5 x 5 x raw renders/s)": floor,
        "pipeline_vs_target": best1 / floor,
        "scaling_2_vs_1_workers": scaling,
        "scaling_2_vs_1_workers_target_1.7_met": scaling >= 1.7,
        "steady_scaling_2_vs_1_workers": ratio(steady["2_workers"], steady["1_worker"]),
        "cores_busy_1_worker_steady": steady["1_worker"]["cores_busy"],
        "scaling_2_vs_1_workers_inline_encode": ratio(
            res["pipeline_2_workers_inline_encode"], res["pipeline_1_worker_inline_encode"]
        ),
        "scaling_2_workers_on_2_cores_vs_1_worker_on_1_core": ratio(
            res["pipeline_2_workers"], res["pipeline_1_worker_on_1_core"]
        ),
        "steady_scaling_2_workers_on_2_cores_vs_1_worker_on_1_core": ratio(
            steady["2_workers"], steady["1_worker_on_1_core"]
        ),
        "raw_render_scaling_2_processes": res["raw_2_processes"]["renders_per_s"] / res["raw"]["renders_per_s"],
        "memory_growth_over_renders": res["memory"]["growth"],
    }
    shutil.rmtree(tmp, ignore_errors=True)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(res, indent=1))
    print(summary(res))
    print(f"all numbers: {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
