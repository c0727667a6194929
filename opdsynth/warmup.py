"""What a renderer process pays before its first picture, measured in a fresh process.

`python -m opdsynth.warmup URDF [--computed-brdf-lut] [--warm-up] [--pictures OUT.npz]` starts SAPIEN, loads one object,
renders `--views` frames and prints, as JSON, the wall-clock and CPU seconds of each step: importing SAPIEN,
making the renderer, loading the object, the first frame and the later ones. `first_frame_cost` runs it in a new
interpreter (a process pays its one-off costs once, so they can only be measured in a fresh one).
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from .render_sapien import PICTURES


class _Clock:
    def __init__(self) -> None:
        self.steps: dict[str, dict[str, float]] = {}

    def step(self, name: str, fn):
        w0, c0 = time.perf_counter(), time.process_time()
        out = fn()
        self.steps[name] = {"s": time.perf_counter() - w0, "cpu_s": time.process_time() - c0}
        return out


def views_around(n: int, distance_m: float = 3.0) -> list[np.ndarray]:
    """`n` OpenGL camera-to-world poses on a ring in front of the object (it faces -x), looking at the origin."""
    from .plan import look_at_T_world_cam

    poses = []
    for k in range(n):
        az = np.radians(180.0 + (k - (n - 1) / 2) * 25.0)
        eye = distance_m * np.array([np.cos(az), np.sin(az), 0.35])
        poses.append(np.asarray(look_at_T_world_cam(eye, np.zeros(3)), float))
    return poses


def measure_here(
    urdf: Path,
    views: int = 3,
    computed_brdf_lut: bool = False,
    size: int = 256,
    pictures: Path | None = None,
    warm_up: bool = False,
) -> dict:
    """The steps of a renderer's start in this process (meaningful only as the first renderer of the process);
    with `warm_up`, `SapienRenderer.warm_up` runs between making the renderer and loading the object."""
    clock = _Clock()
    clock.step("import_sapien", lambda: __import__("sapien"))
    from .plan import LightSpec, RenderConfig
    from .render_sapien import SapienRenderer

    cfg = RenderConfig(size=size)
    # saved pictures keep float Color, so that comparisons see every bit the shader wrote
    r = clock.step(
        "make_renderer",
        lambda: SapienRenderer(cfg, computed_brdf_lut=computed_brdf_lut, float_color=pictures is not None),
    )
    if warm_up:
        clock.step("warm_up", r.warm_up)
    light = LightSpec(0.45, ((0.3, 0.6, -1.0), (-0.5, -0.2, -1.0)), (0.9, 0.5))
    clock.step("load_object", lambda: r.load(urdf, light))
    saved: dict[str, np.ndarray] = {}
    later = []
    for k, T in enumerate(views_around(views)):
        w0 = time.perf_counter()
        if k == 0:
            clock.step("first_frame", lambda T=T: r.render(T))
        else:
            r.render(T)
            later.append(time.perf_counter() - w0)
        if pictures is not None:
            for name in PICTURES:
                saved[f"{name}_{k}"] = r.camera.get_picture(name)
    r.close()
    if pictures is not None:
        np.savez_compressed(pictures, **saved)
    return {
        "steps": clock.steps,
        "later_frame_ms": 1000 * float(np.median(later)) if later else None,
        "flat_brdf_lut": r.flat_brdf_lut,
        "pid": os.getpid(),
    }


def first_frame_cost(
    urdf: Path,
    views: int = 3,
    computed_brdf_lut: bool = False,
    pictures: Path | None = None,
    warm_up: bool = False,
    env: dict[str, str] | None = None,
    timeout_s: float = 600.0,
) -> dict:
    """`measure_here` in a new interpreter, with `env` added to this process's environment."""
    cmd = [sys.executable, "-m", "opdsynth.warmup", str(urdf), "--views", str(views)]
    if computed_brdf_lut:
        cmd.append("--computed-brdf-lut")
    if pictures is not None:
        cmd += ["--pictures", str(pictures)]
    if warm_up:
        cmd.append("--warm-up")
    w0 = time.perf_counter()
    p = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout_s, env={**os.environ, **(env or {})})
    if p.returncode != 0:
        raise RuntimeError(f"{' '.join(cmd)} failed ({p.returncode}): {p.stderr[-2000:]}")
    res = json.loads(p.stdout.strip().splitlines()[-1])
    res["process_s"] = time.perf_counter() - w0  # interpreter start and exit included
    return res


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("urdf", type=Path)
    ap.add_argument("--views", type=int, default=3)
    ap.add_argument("--size", type=int, default=256)
    ap.add_argument("--computed-brdf-lut", action="store_true", help="let SAPIEN compute its BRDF table")
    ap.add_argument("--pictures", type=Path, help="save the raw Color/Position/Segmentation arrays here (.npz)")
    ap.add_argument("--warm-up", action="store_true", help="call SapienRenderer.warm_up before loading the object")
    a = ap.parse_args(argv)
    res = measure_here(a.urdf, a.views, a.computed_brdf_lut, a.size, a.pictures, a.warm_up)
    print(json.dumps(res))
    return 0


if __name__ == "__main__":
    sys.exit(main())
