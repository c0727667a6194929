"""Render throughput and cost (make bench). One function per mode, each returning a dict that is written as JSON;
one printer (`report`) for the lines a person reads. Modes:

`full` (the default): on the seven real PartNet-Mobility samples. The headline, `seven_samples`: `opdsynth render
--workers 2` over them as a user runs it (a fresh CLI process, the manifest made beforehand and not timed),
against 0.5 x 5 x the raw renders/s measured just before each trial; `first_frame`: the start-up of a fresh
renderer process with SAPIEN's computed BRDF table (what every process paid before) and with the flat one
opdsynth now gives it; `cpu_per_image_2_vs_1_workers`: the CPU per image of 2 workers over that of 1 (target <=
1.15); `views_together`: one camera moved per view against one camera per view drawn after a single scene
update. Also: the raw SAPIEN render + PNG encode rate (the floor) in one and in two concurrent processes, the
pipeline's images per second, ms per render and per encode, CPU time per image and the cores each configuration
keeps busy, peak memory per worker, scaling at 1 and 2 worker processes (end to end and in steady state), and
memory growth over 1,000 renders in one process. Targets: pipeline images/s >= 0.5 x 5 x raw renders/s (each
render yields five images); 2 workers >= 1.7 x 1 worker; memory growth < 10% over 1,000 renders. A second worker
can only add what the first leaves idle: on a machine where one worker keeps most cores busy (`cores_busy`),
1.7x is out of reach by construction. The samples are rendered `--repeat` times under distinct model ids; the
1- and 2-worker runs are repeated `--trials` times, alternately, and the median of each is kept. Steady-state
rates are marginal (a run of `--repeat` against one of 2 x `--repeat` copies): start-up and tail cancel out.

`--seven-samples-only`: only the headline. `--randomize-only`: `--randomize full` against `none`
(benchmarks/randomize_measures.py). `--randomize-breakdown`: each part of full alone. `--cpu-only`: CPU ms per
image at the paper's settings (the 23 objects of partnet_mobility_more, `opdsynth render --workers 2`, CPU of the
whole process tree) against its target of 8 ms, and where a worker's CPU goes (benchmarks/cpu_profile.py).

A flag that the chosen mode does not read is refused (exit 2). JSON: `--out` for `full`, and beside it
bench_seven_samples.json, bench_randomize.json, bench_randomize_breakdown.json, bench_cpu.json.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import sys
import tempfile
from pathlib import Path

from cpu_profile import DEFAULT_DATA, DEFAULT_MANIFEST, PAPER_SHAPE, cpu_per_image, table
from randomize_measures import (
    FULL_VS_NONE_TARGET,
    environment_first_frame,
    environment_switch,
    randomize_cost,
    randomize_interleaved,
)
from render_measures import (
    DEFAULT_SAMPLES,
    FIRST_FRAME_SAMPLE,
    first_frame,
    marginal,
    median_run,
    memory_flat,
    pipeline,
    ratio,
    raw_floor,
    raw_parallel,
    repeated_root,
    seven_samples,
    views_together,
)

from opdsynth.assets.relabel import relabel_parts


def full(args, tmp: Path) -> dict:
    manifest = relabel_parts(args.samples)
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
    return res


def seven_samples_only(args, tmp: Path) -> dict:
    return seven_samples(args.samples, relabel_parts(args.samples), tmp / "seven", args.trials)


def randomize_only(args, tmp: Path) -> dict:
    rz = randomize_cost(
        args.samples, tmp / "rz", args.trials, args.views, args.random_states, args.size, args.workers
    )
    il = randomize_interleaved(args.samples, tmp / "il", args.trials, args.views, args.random_states, args.size)
    ff = environment_first_frame(args.samples, max(args.first_frame_trials, 1))
    return {
        "runs": rz,
        "interleaved": il,
        "environment_first_frame": ff,
        "environment_switch": environment_switch(args.samples),
    }


def randomize_breakdown(args, tmp: Path) -> dict:
    return randomize_interleaved(
        args.samples, tmp / "il", args.trials, args.views, args.random_states, args.size, "breakdown"
    )


def cpu_only(args, tmp: Path) -> dict:
    shape = {"size": args.size, "views": args.views, "random_states": args.random_states}
    return cpu_per_image(
        args.data_root, args.manifest, tmp / "cpu", args.trials, shape, args.workers, args.objects
    )


COMMON = {"out", "trials"}
# mode: (function, JSON file name (None: --out itself), the flags it reads besides COMMON)
MODES = {
    "full": (full, None, {"samples", "memory_renders", "repeat", "first_frame_trials"}),
    "seven_samples": (seven_samples_only, "bench_seven_samples.json", {"samples"}),
    "randomize": (
        randomize_only,
        "bench_randomize.json",
        {"samples", "views", "random_states", "size", "workers", "first_frame_trials"},
    ),
    "randomize_breakdown": (
        randomize_breakdown,
        "bench_randomize_breakdown.json",
        {"samples", "views", "random_states", "size"},
    ),
    "cpu": (
        cpu_only,
        "bench_cpu.json",
        {"data_root", "manifest", "views", "random_states", "size", "workers", "objects"},
    ),
}
MODE_FLAGS = {
    "seven_samples_only": "seven_samples",
    "randomize_only": "randomize",
    "randomize_breakdown": "randomize_breakdown",
    "cpu_only": "cpu",
}


# ---- the printer --------------------------------------------------------------------------------------------
def report(mode: str, res: dict) -> str:
    """The lines of a mode's result that a person reads (the JSON holds everything)."""
    lines = {
        "full": _full_lines,
        "seven_samples": _seven_lines,
        "randomize": _randomize_lines,
        "randomize_breakdown": _breakdown_lines,
        "cpu": _cpu_lines,
    }[mode](res)
    return "\n".join(lines)


def _full_lines(res: dict) -> list[str]:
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
    return rows


def _seven_lines(seven: dict) -> list[str]:
    rows = [
        f"{t['images_per_s']:.1f} images/s, target {t['target_images_per_s']:.1f} "
        f"(raw {t['raw_renders_per_s']:.1f} renders/s): {t['vs_target']:.2f}x; "
        f"{t['seconds']:.2f} s, {t['cpu_s']:.1f} CPU s; load {t['load_average'][1]:.1f}"
        for t in seven["trials"]
    ]
    return [*rows, f"median {seven['median']['vs_target']:.2f}x of the target"]


def _breakdown_lines(il: dict) -> list[str]:
    return [
        f"interleaved, {name}: {v['images']} images, {v['images_per_s']:.1f} images/s "
        f"({v['vs_none_images_per_s']:.3f} of none), {v['cpu_ms_per_image']:.2f} CPU ms/image "
        f"({v['vs_none_cpu_per_image']:.3f} x none)"
        for name, v in il["sums"].items()
    ]


def _randomize_lines(record: dict) -> list[str]:
    rz, il = record["runs"], record["interleaved"]
    ff, sw = record["environment_first_frame"], record["environment_switch"]
    rows = []
    for name in ("none", "full"):
        for t in rz["runs"][name]:
            rows.append(
                f"opdsynth render --randomize {name} (fresh process, {rz['workers']} workers): {t['images']} "
                f"images in {t['seconds']:.2f} s = {t['images_per_s']:.1f} images/s, "
                f"{t['cpu_s']:.1f} CPU s = {t['cpu_ms_per_image']:.1f} CPU ms/image"
            )
    for what, key in (("images/s", "full_vs_none_images_per_s"), ("CPU per image", "full_vs_none_cpu_per_image")):
        r = rz[key]
        rows.append(
            f"full / none, {what}: {r['median_of_pair_ratios']:.2f} (median of pair ratios), "
            f"{r['ratio_of_medians']:.2f} (ratio of medians), {r['ratio_of_best']:.2f} (ratio of best runs)"
        )
    for name, v in il["sums"].items():
        rows.append(
            f"interleaved, {name}: {v['images']} images in {v['seconds']:.2f} s = {v['images_per_s']:.1f} "
            f"images/s, {v['cpu_s']:.1f} CPU s = {v['cpu_ms_per_image']:.1f} CPU ms/image"
        )
    rows.append(
        f"interleaved object by object, full / none: {il['full_vs_none_images_per_s']:.2f} of the images/s, "
        f"{il['full_vs_none_cpu_per_image']:.2f} x the CPU per image"
    )
    e2e = rz["full_vs_none_images_per_s"]["median_of_pair_ratios"]
    met = "met" if min(e2e, il["full_vs_none_images_per_s"]) >= FULL_VS_NONE_TARGET else "NOT met"
    rows.append(
        f"target images/s >= {FULL_VS_NONE_TARGET} x none: {met} ({e2e:.2f} as opdsynth render runs, median of "
        "pair ratios; "
        f"{il['full_vs_none_images_per_s']:.2f} interleaved)"
    )
    cv = ff["ktx_conversion_once"]
    rows.append(
        f"first frame of sample {ff['model_id']} in a fresh process: {ff['none']['first_frame_s']:.2f} s "
        f"({ff['none']['first_frame_cpu_s']:.2f} CPU s) without an environment map, "
        f"{ff['map']['first_frame_s']:.2f} s ({ff['map']['first_frame_cpu_s']:.2f} CPU s) with one (KTX cached); "
        f"the KTX conversion, once per machine and map: {cv['seconds']:.1f} s ({cv['cpu_s']:.1f} CPU s, "
        f"{cv['width']} px wide lat-long); medians of {ff['trials']}"
    )
    steady = ", ".join(f"{n} {v:.2f}" for n, v in sw["steady_vs_black"].items() if n != "black")
    rows.append(
        f"a change of environment map (sample {sw['model_id']}): {sw['change_cpu_ms']:.1f} CPU ms on the render "
        f"after it, against {sw['steady_cpu_ms_per_render']['black']:.1f} CPU ms a render with the black map; "
        f"a fixed map's render against the black one's: {steady}"
    )
    return rows


def _cpu_lines(res: dict) -> list[str]:
    shape = res["shape"]
    rows = [
        f"opdsynth render --workers {t['workers']} (fresh process{', each object twice' if twice else ''}): "
        f"{t['images']} images in {t['seconds']:.1f} s, {t['cpu_s']:.1f} CPU s = {t['cpu_ms_per_image']:.2f} CPU "
        f"ms/image; load {t['load_average'][0]:.1f} before, {t['load_average'][1]:.1f} after"
        for twice, key in ((False, "runs"), (True, "twice_runs"))
        for t in res[key]
    ]
    rows += [table(res["profile"]), ""]
    where = f"{res['objects']} objects, {shape['size']} px, {shape['views']} views, {shape['random_states']} random states"
    split = (
        f"{res['cpu_ms_per_image']:.2f} ms over this run's {res['median']['images']} images; "
        f"{res['per_further_image_cpu_ms']:.2f} ms per further image and {res['per_run_cpu_s']:.1f} CPU s once per "
        "run (from the run of each object twice)"
    )
    if res["paper_settings"]:
        verdict = "met" if res["target_met"] else "NOT met"
        rows.append(
            f"CPU per image at the paper's settings ({where}): {split}; so the paper's 151,375 images: "
            f"{res['paper_cpu_ms_per_image']:.2f} ms per image, {res['paper_images_minutes_on_2_cores']:.1f} minutes "
            f"of 2 cores; target <= {res['target_cpu_ms_per_image']:.0f} ms (10 minutes): {verdict}"
        )
    else:
        rows.append(
            f"CPU per image ({where}; not the paper's settings, {PAPER_SHAPE} over all objects: no verdict): "
            f"{split}; target <= {res['target_cpu_ms_per_image']:.0f} ms at the paper's"
        )
    return rows


def parse(argv: list[str]) -> tuple[str, argparse.Namespace]:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--samples", type=Path, default=DEFAULT_SAMPLES)
    ap.add_argument("--memory-renders", type=int, default=1000)
    ap.add_argument("--repeat", type=int, default=2, help="render the samples this many times")
    ap.add_argument("--trials", type=int, default=3, help="repeated runs of each measure (median kept)")
    ap.add_argument("--first-frame-trials", type=int, default=2, help="fresh processes per first-frame measure")
    ap.add_argument(
        "--out", type=Path, default=Path("out/bench_render.json"), help="JSON of full; others beside it"
    )
    ap.add_argument("--seven-samples-only", action="store_true", help="only the seven samples end to end")
    ap.add_argument("--randomize-only", action="store_true", help="only --randomize full against none")
    ap.add_argument("--randomize-breakdown", action="store_true", help="only each part of full alone, interleaved")
    ap.add_argument("--cpu-only", action="store_true", help="only CPU ms per image at the paper's settings")
    ap.add_argument("--views", type=int, default=PAPER_SHAPE["views"], help="randomize, cpu")
    ap.add_argument("--random-states", type=int, default=PAPER_SHAPE["random_states"], help="randomize, cpu")
    ap.add_argument("--size", type=int, default=PAPER_SHAPE["size"], help="randomize, cpu")
    ap.add_argument("--workers", type=int, default=2, help="randomize, cpu: of each opdsynth render")
    ap.add_argument("--data-root", type=Path, default=DEFAULT_DATA, help="cpu: the objects")
    ap.add_argument("--manifest", type=Path, default=DEFAULT_MANIFEST, help="cpu: their manifest")
    ap.add_argument("--objects", type=int, default=None, help="cpu: only the first N objects of the manifest")
    args = ap.parse_args(argv)
    chosen = [MODE_FLAGS[f] for f in MODE_FLAGS if getattr(args, f)]
    if len(chosen) > 1:
        _refuse(f"choose one mode, not {' and '.join(chosen)}")
    mode = chosen[0] if chosen else "full"
    reads = COMMON | MODES[mode][2] | {f for f in MODE_FLAGS if MODES[MODE_FLAGS[f]] is MODES[mode]}
    given = {
        a.dest for a in ap._actions if any(o == x or x.startswith(o + "=") for o in a.option_strings for x in argv)
    }
    unread = sorted(given - reads - {"help"})
    if unread:
        flags = ", ".join("--" + d.replace("_", "-") for d in unread)
        reads_flags = ", ".join(sorted("--" + d.replace("_", "-") for d in reads))
        _refuse(f"{flags}: not read by the {mode} mode (it reads {reads_flags})")
    return mode, args


def _refuse(message: str) -> None:
    """One `error:` line and exit status 2, as the CLI refuses a flag."""
    print(f"error: {message}", file=sys.stderr)
    raise SystemExit(2)


def run(mode: str, args) -> tuple[dict, Path]:
    """One mode in a temporary folder removed whatever happens; its result and where its JSON goes."""
    fn, name, _ = MODES[mode]
    tmp = Path(tempfile.mkdtemp(prefix="opdsynth-bench-"))
    try:
        res = {"mode": mode, "load_average_before": os.getloadavg(), **fn(args, tmp)}
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return res, args.out if name is None else args.out.with_name(name)


def main(argv: list[str] | None = None) -> int:
    mode, args = parse(sys.argv[1:] if argv is None else argv)
    res, path = run(mode, args)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(res, indent=1))
    print(report(mode, res))
    print(f"all numbers: {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
