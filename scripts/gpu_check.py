"""The GPU check: what opdsynth does on a GPU machine, in one command of at most 10 minutes, one JSON out.

    bash scripts/gpu_check.sh                                # on the GPU machine (make gpu-check), see docs/how-to/training.md, "On a GPU"
    python scripts/gpu_check.py --device cpu --tiny --out /tmp/gpu_check.json   # the dry run of the suite

Steps, each in its own process with its own time limit inside the overall budget (`--budget-s`), each recorded
whether it worked or not (a failed step never stops the next), the JSON rewritten after every step so that a
run cut short still leaves what it measured:
 1. environment: nvidia-smi (GPU, driver, memory), Python, torch and its CUDA, SAPIEN, the Vulkan ICD files;
    where the driver ships `libGLX_nvidia.so.0` but no `nvidia_icd.json`, one is written and used;
 2. doctor: `opdsynth doctor` (its table) and its checks as data, the render device line among them;
 3. first_frame: a fresh renderer process's first frame on sample 7179 (`python -m opdsynth.render.warmup`);
 4. render_none, render_full: `opdsynth render` of the seven samples (default settings: 256 px, 5 views x 3
    random states x 4 backgrounds) with `--randomize none` and `full`: images/s, CPU per image;
 5. render_rt: `--shader rt` (SAPIEN's path tracer) on one sample, a few views;
 6. train_fp32, train_amp: `benchmarks/bench_train.py` (OpdRcnn-O RGBD against plain Mask R-CNN, seconds per
    step) without and with `--amp`;
 7. transfer: a short `benchmarks/transfer.py` run (few objects, few steps): training and evaluation end to end.
`--tiny` shrinks every step to seconds, each limited by the budget alone (the suite runs it with `--device cpu`
on a shared CPU, tests/test_gpu_check.py).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import re
import shutil
import subprocess
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
SAMPLES = REPO.parent / "shared" / "partnet_mobility_samples"
FIRST_FRAME_SAMPLE = 7179
STEPS = ("environment", "doctor", "first_frame", "render_none", "render_full", "render_rt")
STEPS += ("train_fp32", "train_amp", "transfer")


def _run(cmd: list, timeout_s: float, env: dict | None = None, cwd: Path = REPO) -> dict:
    """A command's exit code, wall seconds, CPU seconds (its process tree) and output tails."""
    before = os.times()
    t0 = time.perf_counter()
    try:
        p = subprocess.run(
            [str(c) for c in cmd], cwd=cwd, capture_output=True, text=True, timeout=timeout_s, env=env
        )
        rc, out, err = p.returncode, p.stdout, p.stderr
    except subprocess.TimeoutExpired as e:
        rc, out, err = 124, _text(e.stdout), _text(e.stderr) + f"\n(stopped after {timeout_s:.0f} s)"
    after = os.times()
    return {
        "command": " ".join(str(c) for c in cmd),
        "rc": rc,
        "seconds": time.perf_counter() - t0,
        "cpu_s": (after.children_user + after.children_system) - (before.children_user + before.children_system),
        "stdout": out,
        "stderr_tail": err[-3000:],
    }


def _text(b) -> str:
    return b.decode(errors="replace") if isinstance(b, bytes) else (b or "")


def _checked(res: dict) -> dict:
    if res["rc"] != 0:
        raise RuntimeError(f"`{res['command']}` exited {res['rc']}: {res['stderr_tail'][-1500:]}")
    return res


def _python_json(code: str, timeout_s: float, env: dict) -> dict:
    res = _checked(_run([sys.executable, "-c", code], timeout_s, env))
    return json.loads(res["stdout"].strip().splitlines()[-1])


# ---- steps ----------------------------------------------------------------------------------------------------


NVIDIA_SHARE = Path("/usr/local/nvidia/share")  # where the GPU machine's driver mount keeps its ICD files


def vulkan_icd_env(work: Path) -> tuple[dict, dict]:
    """The environment for the children, and what was found: the ICD files on the usual paths; the NVIDIA
    driver mount's own (VK_DRIVER_FILES and VK_ICD_FILENAMES, its EGL vendor file too) when the usual paths
    have none; when the driver library is there without any `nvidia_icd.json` (a container without the
    graphics capability files), a written one."""
    env = dict(os.environ)
    dirs = ("/usr/share/vulkan/icd.d", "/etc/vulkan/icd.d", "/usr/local/share/vulkan/icd.d")
    icds = sorted(str(p) for d in dirs if Path(d).is_dir() for p in Path(d).glob("*.json"))
    found = {"icd_files": icds, "written_icd": None, "driver_icd": None}
    if env.get("VK_ICD_FILENAMES") or env.get("VK_DRIVER_FILES") or any("nvidia" in Path(p).name for p in icds):
        return env, found
    mounted = NVIDIA_SHARE / "vulkan" / "icd.d" / "nvidia_icd.json"
    if mounted.is_file():
        env["VK_DRIVER_FILES"] = env["VK_ICD_FILENAMES"] = found["driver_icd"] = str(mounted)
        egl = NVIDIA_SHARE / "glvnd" / "egl_vendor.d" / "10_nvidia.json"
        if egl.is_file() and not env.get("__EGL_VENDOR_LIBRARY_FILENAMES"):
            env["__EGL_VENDOR_LIBRARY_FILENAMES"] = str(egl)
        return env, found
    try:
        libs = subprocess.run(["ldconfig", "-p"], capture_output=True, text=True, timeout=20).stdout
    except (OSError, subprocess.TimeoutExpired):
        libs = ""
    if "libGLX_nvidia.so.0" in libs:
        icd = work / "nvidia_icd.json"
        icd.write_text(json.dumps({"file_format_version": "1.0.0", "ICD": {"library_path": "libGLX_nvidia.so.0"}}))
        env["VK_DRIVER_FILES"] = env["VK_ICD_FILENAMES"] = found["written_icd"] = str(icd)
    return env, found


def step_environment(a, env: dict, found: dict, limit: float) -> dict:
    out: dict = {"python": sys.version.split()[0], "platform": platform.platform(), "cpus": os.cpu_count()}
    out["vulkan"] = found | {"ld_library_path": env.get("LD_LIBRARY_PATH")}
    if shutil.which("nvidia-smi"):
        q = "--query-gpu=name,driver_version,memory.total,compute_cap"
        res = _run(["nvidia-smi", q, "--format=csv,noheader"], min(limit, 30), env)
        out["nvidia_smi"] = res["stdout"].strip() if res["rc"] == 0 else f"failed: {res['stderr_tail'][-300:]}"
    else:
        out["nvidia_smi"] = "not found"
    out["torch"] = _python_json(
        "import json, torch; c = torch.cuda.is_available(); print(json.dumps({'version': torch.__version__, "
        "'cuda': torch.version.cuda, 'cuda_available': c, 'device': torch.cuda.get_device_name(0) if c else None}))",
        min(limit, 120),
        env,
    )
    out["sapien"] = _python_json(
        "import json, sapien; s = sapien.Scene(); print(json.dumps({'version': sapien.__version__, "
        "'device': s.render_system.device.name, 'summary': sapien.render.get_device_summary()}))",
        min(limit, 120),
        env,
    )
    return out


def step_doctor(a, env: dict, limit: float) -> dict:
    table = _run([sys.executable, "-m", "opdsynth_cli.main", "doctor"], limit / 2, {**env, "COLUMNS": "220"})
    checks = _python_json(
        "import json; from opdsynth.doctor import run_doctor; r = run_doctor(); "
        "print(json.dumps({'can_render': r.can_render, 'checks': [dict(name=c.name, ok=c.ok, detail=c.detail) "
        "for c in r.checks]}))",
        limit / 2,
        env,
    )
    device = [c["detail"] for c in checks["checks"] if c["name"] == "render device"]
    lines = [line for line in table["stdout"].splitlines() if "render device" in line]
    return {
        "rc": table["rc"],
        "render_device": device[0] if device else None,
        "render_device_line": lines[0].strip() if lines else None,
        **checks,
        "table": table["stdout"],
    }


def step_first_frame(a, env: dict, limit: float) -> dict:
    urdf = a.samples / str(FIRST_FRAME_SAMPLE) / "mobility.urdf"
    cmd = [sys.executable, "-m", "opdsynth.render.warmup", urdf, "--views", "2"]
    res = json.loads(_checked(_run(cmd, limit, env))["stdout"].strip().splitlines()[-1])
    ff = res["steps"]["first_frame"]
    return {"model_id": FIRST_FRAME_SAMPLE, "first_frame_s": ff["s"], "first_frame_cpu_s": ff["cpu_s"], **res}


def _render(a, env: dict, limit: float, name: str, extra: list) -> dict:
    out = a.work / name
    shutil.rmtree(out, ignore_errors=True)
    size = (
        ["--size", "64", "--views", "1", "--random-states", "0", "--backgrounds-per-image", "1"] if a.tiny else []
    )
    objects = "7179,40147" if a.tiny else "all"
    cmd = [sys.executable, "-m", "opdsynth_cli.main", "render", "--data-root", a.samples, "--objects", objects]
    cmd += ["--out", out, "--workers", a.workers, *size, *extra]
    res = _checked(_run(cmd, limit, env))
    report = json.loads((out / "report.json").read_text())
    images = report["images"]
    return {
        "command": res["command"],
        "workers": a.workers,
        "images": images,
        "renders": report["timings"].get("renders"),
        "seconds": res["seconds"],
        "images_per_s": images / res["seconds"],
        "cpu_ms_per_image": 1000 * res["cpu_s"] / max(images, 1),
        "failed_objects": len(report.get("failures", [])),
        "versions": report.get("versions"),
    }


def step_render_none(a, env: dict, limit: float) -> dict:
    return _render(a, env, limit, "render_none", ["--randomize", "none"])


def step_render_full(a, env: dict, limit: float) -> dict:
    return _render(a, env, limit, "render_full", ["--randomize", "full"])


def step_render_rt(a, env: dict, limit: float) -> dict:
    out = a.work / "render_rt"
    shutil.rmtree(out, ignore_errors=True)
    mid, size, spp, views = ("11700", 32, 1, 1) if a.tiny else ("7179", 256, 16, 3)
    cmd = [sys.executable, "-m", "opdsynth_cli.main", "render", "--data-root", a.samples, "--objects", mid]
    cmd += ["--out", out, "--workers", "0", "--size", size, "--views", views, "--random-states", "0"]
    cmd += ["--backgrounds-per-image", "0", "--shader", "rt", "--spp", spp]
    res = _checked(_run(cmd, limit, env))
    report = json.loads((out / "report.json").read_text())
    t = report["timings"]
    return {
        "command": res["command"],
        "spp": spp,
        "size": size,
        "renders": t.get("renders"),
        "seconds": res["seconds"],
        "ms_per_render": 1000 * t["render_s"] / max(t["renders"], 1) if "render_s" in t else None,
    }


def _train(a, env: dict, limit: float, amp: bool) -> dict:
    # tiny: one image a step, no untimed step and small heads, since mixed precision on a CPU is bfloat16, about
    # 10 x the time of float32 there (the amp step took 301 s with batch 2, an untimed step and the paper's heads;
    # 93 s in the suite with one image; the command alone with these heads 6 s): it checks the path, not the speed
    args = ["--backbone", "resnet18", "--size", "64", "--batch-size", "1", "--steps", "1", "--warmup", "0"]
    args += ["--predict-repeats", "1", "--representation-size", "64", "--box-batch-size-per-image", "16"]
    args += ["--fpn-channels", "32", "--mask-head-channels", "32"]
    if not a.tiny:
        args = ["--backbone", "resnet50", "--size", "256", "--batch-size", "4", "--steps", "10", "--warmup", "3"]
    cmd = [sys.executable, REPO / "benchmarks" / "bench_train.py", "--device", a.device, *args]
    res = _checked(_run(cmd + (["--amp"] if amp else []), limit, env))
    text = res["stdout"]

    def number(pattern: str) -> float | None:
        m = re.search(pattern, text)
        return float(m.group(1)) if m else None

    return {
        "command": res["command"],
        "maskrcnn_rgb_s_per_step": number(r"plain Mask R-CNN \(RGB\): ([\d.]+) s/step"),
        "opdrcnn_o_rgbd_s_per_step": number(r"OpdRcnn-O \(RGBD\):\s+([\d.]+) s/step"),
        "overhead_percent": number(r"overhead: ([+-][\d.]+)%"),
        "predict_images_per_s": number(r"predict: ([\d.]+) images/s"),
        "seconds": res["seconds"],
        "output": text,
    }


def step_train_fp32(a, env: dict, limit: float) -> dict:
    return _train(a, env, limit, amp=False)


def step_train_amp(a, env: dict, limit: float) -> dict:
    return _train(a, env, limit, amp=True)


def step_transfer(a, env: dict, limit: float) -> dict:
    out = a.work / "transfer"
    common = ["--out", out, "--fresh", "--device", a.device, "--real-root", a.samples, "--randomize", a.randomize]
    common += ["--pretrained", "none"]  # the bundle carries no ImageNet file (its size limit)
    more = a.samples.parent / "partnet_mobility_more"
    if not a.tiny and more.is_dir():
        common += ["--real-root", more]
    if a.tiny:  # seven objects a set: the fewest whose object-level split leaves one for the test split
        settings = {"own-count": 7, "size": 64, "real-views": 1}
        settings |= {"real-random-states": 1, "real-backgrounds": 0, "own-views": 1, "own-backgrounds": 0}
        settings |= {"steps": 2, "stages": 1, "warmup-steps": 1, "select-images": 2, "select-every": 2}
        settings |= {"select-max": 1, "representation-size": 64, "box-batch-size-per-image": 16}
        settings |= {"fpn-channels": 16, "render-workers": 0}  # small heads, no pool: the path is what is checked
    else:
        settings = {"own-count": 24, "steps": 300, "train-minutes": 0.7, "select-every": 150, "select-images": 30}
        settings |= {"select-max": 2, "batch-size": 4}
    cmd = [sys.executable, REPO / "benchmarks" / "transfer.py", *common]
    for k, v in settings.items():
        cmd += [f"--{k}", v]
    res = _checked(_run(cmd, limit, env))
    results = json.loads((out / "results.json").read_text())
    pdet = {  # OpdRcnn-O's PDet per training set and test split
        train: {test: ev.get("rows", {}).get("OpdRcnn-O", {}).get("PDet") for test, ev in by_test.items()}
        for train, by_test in results.get("evaluations", {}).items()
    }
    return {
        "command": res["command"],
        "seconds": res["seconds"],
        "timings": results.get("timings"),
        "counts": results.get("counts"),
        "pdet": pdet,
        "table": (out / "transfer.md").read_text() if (out / "transfer.md").is_file() else None,
    }


# ---- driver ---------------------------------------------------------------------------------------------------

LIMITS_S = {  # each step's own limit on a GPU machine; the tiny dry run on a shared CPU has only --budget-s
    "environment": 120,
    "doctor": 90,
    "first_frame": 90,
    "render_none": 150,
    "render_full": 150,
    "render_rt": 90,
    "train_fp32": 120,
    "train_amp": 120,
    "transfer": 240,
}


def summary(steps: dict) -> dict:
    def get(step: str, *keys):
        v = steps.get(step, {})
        for k in keys:
            v = v.get(k) if isinstance(v, dict) else None
        return v

    return {
        "gpu": get("environment", "nvidia_smi"),
        "torch_cuda_available": get("environment", "torch", "cuda_available"),
        "render_device": get("doctor", "render_device"),
        "first_frame_s": get("first_frame", "first_frame_s"),
        "render_images_per_s_none": get("render_none", "images_per_s"),
        "render_images_per_s_full": get("render_full", "images_per_s"),
        "rt_ms_per_render": get("render_rt", "ms_per_render"),
        "train_s_per_step_fp32": get("train_fp32", "opdrcnn_o_rgbd_s_per_step"),
        "train_s_per_step_amp": get("train_amp", "opdrcnn_o_rgbd_s_per_step"),
        "train_overhead_percent_fp32": get("train_fp32", "overhead_percent"),
        "train_overhead_percent_amp": get("train_amp", "overhead_percent"),
        "transfer_pdet": get("transfer", "pdet"),
        "failed_steps": [k for k, v in steps.items() if not v.get("ok")],
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--device", default="cuda", choices=("cuda", "cpu"), help="torch device of the train steps")
    ap.add_argument("--out", type=Path, default=REPO / "out" / "gpu_check.json")
    ap.add_argument("--work", type=Path, default=None, help="scratch folder (default: beside --out)")
    ap.add_argument("--samples", type=Path, default=SAMPLES, help="the seven PartNet-Mobility samples")
    ap.add_argument("--budget-s", type=float, default=570.0, help="all steps together stop by then")
    ap.add_argument("--workers", type=int, default=min(len(os.sched_getaffinity(0)), 8), help="render workers")
    ap.add_argument("--randomize", default="none", help="--randomize of the transfer renders")
    ap.add_argument("--only", default=None, help=f"comma-separated steps of {', '.join(STEPS)}")
    ap.add_argument("--tiny", action="store_true", help="every step in seconds (the suite's dry run)")
    a = ap.parse_args(argv)
    t_end = time.perf_counter() + a.budget_s
    chosen = STEPS if a.only is None else tuple(s.strip() for s in a.only.split(","))
    unknown = set(chosen) - set(STEPS)
    if unknown:
        ap.error(f"--only: unknown steps {sorted(unknown)}; valid: {', '.join(STEPS)}")
    if not (a.samples / str(FIRST_FRAME_SAMPLE) / "mobility.urdf").is_file():
        ap.error(f"--samples {a.samples}: no PartNet-Mobility sample {FIRST_FRAME_SAMPLE} there")
    a.work = (a.work or a.out.with_name(a.out.stem + "_work")).resolve()
    a.work.mkdir(parents=True, exist_ok=True)
    a.samples = a.samples.resolve()
    env, found = vulkan_icd_env(a.work)
    result = {"args": {k: str(v) for k, v in vars(a).items()}, "started_unix_s": time.time(), "steps": {}}
    for name in chosen:
        left = t_end - time.perf_counter()
        limit = left - 5 if a.tiny else min(LIMITS_S[name], left - 5)
        if limit < 10:
            result["steps"][name] = {"ok": False, "error": f"skipped: {left:.0f} s of the budget left"}
            continue
        print(f"gpu_check: {name} (at most {limit:.0f} s)", file=sys.stderr, flush=True)
        t0 = time.perf_counter()
        try:
            extra = (found,) if name == "environment" else ()
            step = globals()[f"step_{name}"](a, env, *extra, limit)
            result["steps"][name] = {"ok": True, **step}
        except Exception as e:  # a step that fails is recorded; the next one still runs
            result["steps"][name] = {"ok": False, "error": f"{type(e).__name__}: {e}"[-3000:]}
        result["steps"][name]["step_s"] = time.perf_counter() - t0
        result["summary"] = summary(result["steps"])
        a.out.parent.mkdir(parents=True, exist_ok=True)
        a.out.write_text(json.dumps(result, indent=1, default=str))
    result["summary"] = summary(result["steps"])
    a.out.write_text(json.dumps(result, indent=1, default=str))
    print(json.dumps(result["summary"], indent=1, default=str))
    print(f"gpu_check: wrote {a.out}", file=sys.stderr)
    return 0 if not result["summary"]["failed_steps"] else 1


if __name__ == "__main__":
    sys.exit(main())
