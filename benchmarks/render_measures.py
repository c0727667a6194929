"""What benchmarks/bench_render.py measures on the renderer and the pipeline: each a function returning a dict.

The raw floor (render + one PNG encode per frame), a fresh process's first frame, `opdsynth render` run as a user
runs it (a fresh CLI process; CPU seconds of it and of the workers it waited for), views of one state drawn
together, memory over many renders, and `run_dataset` at 1 and 2 workers. Temporary folders they make are removed
before they return, whatever happens.
"""

from __future__ import annotations

import json
import multiprocessing as mp
import os
import resource
import shutil
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from opdsynth.assets.relabel import relabel_parts
from opdsynth.batch.runner import ObjectsJob, RunConfig, run_dataset
from opdsynth.dataset.reader import load_report
from opdsynth.render.pipeline import current_rss_mb
from opdsynth.render.plan import RenderConfig, plan_object
from opdsynth.render.sapien_renderer import SapienRenderer

DEFAULT_SAMPLES = Path(__file__).resolve().parents[2] / "shared" / "partnet_mobility_samples"
FIRST_FRAME_SAMPLE = 7179  # textured; its first frame also uploads its textures


def raw_floor(root: Path, manifest, renders_per_object: int) -> dict:
    """Render + one PNG encode per frame (the pipeline's colour encoding), nothing else: the floor to compare the
    pipeline with."""
    from opdsynth.dataset.writer import encode_png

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
            encode_png(frame.rgb, cfg.png_compression, "none")  # as the pipeline encodes colour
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


def render_cli(
    data_root: Path,
    manifest_path: Path,
    out: Path,
    workers: int = 2,
    extra: tuple[str, ...] = (),
    objects: str = "all",
) -> dict:
    """`opdsynth render --workers N [extra]` in a fresh process, as a user runs it: interpreter, imports, pool,
    merge. CPU seconds: of that process and of every process it waited for (its workers), from the kernel's
    account of children, so that other jobs on a shared machine count less than in wall time. `out` is removed
    before and after."""
    shutil.rmtree(out, ignore_errors=True)
    cmd = [sys.executable, "-m", "opdsynth_cli.main", "render", "--data-root", str(data_root), "--manifest"]
    cmd += [str(manifest_path), "--objects", objects, "--out", str(out), "--workers", str(workers), *extra]
    load_before = os.getloadavg()[0]
    kids = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    try:
        proc = subprocess.run(cmd, capture_output=True, text=True)
        wall = time.perf_counter() - t0
        after = resource.getrusage(resource.RUSAGE_CHILDREN)  # the CLI and the workers it waited for
        if proc.returncode != 0:
            raise RuntimeError(f"{' '.join(cmd)} failed ({proc.returncode}): {proc.stderr[-2000:]}")
        report = load_report(out)
    finally:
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
        "load_average": [load_before, os.getloadavg()[0]],  # 1-minute, before and after
    }


def seven_samples(samples: Path, manifest, out: Path, trials: int) -> dict:
    """Each trial: the raw floor, then the seven samples end to end; the target is 0.5 x 5 x that raw rate."""
    manifest_path = out.parent / "seven_samples_manifest.json"
    manifest.save(manifest_path)
    trials_out = []
    for _ in range(trials):
        raw = raw_floor(samples, manifest, 25)
        run = render_cli(samples, manifest_path, out)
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


def cpu_s() -> float:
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
        cpu0, t0 = cpu_s(), time.perf_counter()
        rep = run_dataset(
            RunConfig(out=out, job=ObjectsJob(cfg), data_root=root, objects="all", workers=workers, seed=0)
        )
        wall, cpu = time.perf_counter() - t0, cpu_s() - cpu0
    finally:
        os.sched_setaffinity(0, cores)
    report = json.loads(rep.report_path.read_text())
    t = report["timings"]
    done = [r for r in report["per_task"] if r["ok"]]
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


def ratio(a: dict, b: dict) -> float:
    return a["images_per_s"] / b["images_per_s"]
