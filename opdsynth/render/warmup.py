"""A renderer process's start-up: what it pays before its first pictures, and two ways to pay less.

`python -m opdsynth.render.warmup URDF [URDF ...] [--computed-brdf-lut] [--warm-up] [--reuse-freed-memory]
[--pictures OUT.npz]` starts SAPIEN, loads the objects one after the other, renders `--views` frames of the first
and one of each other, and prints, as JSON, the wall-clock and CPU seconds and the minor page faults of each step.
`first_frame_cost` runs it in a new interpreter (a process pays its one-off costs once, so they can only be
measured in a fresh one). `reuse_freed_memory` is for a renderer process to call first thing.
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

from opdsynth.render.sapien_renderer import PICTURES

# glibc's mallopt(3) parameters
_M_TRIM_THRESHOLD, _M_MMAP_THRESHOLD, _M_ARENA_MAX = -1, -3, -8


def reuse_freed_memory() -> bool:
    """Make glibc keep and reuse the memory this process frees instead of returning it to the kernel; True if
    set (False where the C library is not glibc). Call it before the renderer starts threads.

    SAPIEN's renderer reads each mesh file with Assimp in a short-lived thread, and the OBJ reader zero-fills a
    large read buffer per file (about 4,000 page faults, 16 MB, per mesh measured here). By default each such
    thread allocates from its own arena, whose pages go back to the kernel when freed, so every mesh of every
    object faults them in afresh: 0.1-0.3 s of CPU per sample object. One arena, a fixed 32 MB mmap threshold
    and no trimming let later objects reuse the first one's pages. Pictures cannot change: only where freed
    bytes go does.
    """
    import ctypes
    import ctypes.util

    name = ctypes.util.find_library("c")
    try:
        libc = ctypes.CDLL(name or "libc.so.6")
        mallopt = libc.mallopt
    except (OSError, AttributeError):
        return False
    return all(
        mallopt(param, value) == 1
        for param, value in ((_M_ARENA_MAX, 1), (_M_MMAP_THRESHOLD, 32 * 2**20), (_M_TRIM_THRESHOLD, 2**31 - 1))
    )


def _minor_faults() -> int:
    import resource

    return resource.getrusage(resource.RUSAGE_SELF).ru_minflt


class _Clock:
    def __init__(self) -> None:
        self.steps: dict[str, dict[str, float]] = {}

    def step(self, name: str, fn):
        w0, c0, f0 = time.perf_counter(), time.process_time(), _minor_faults()
        out = fn()
        self.steps[name] = {
            "s": time.perf_counter() - w0,
            "cpu_s": time.process_time() - c0,
            "minor_faults": _minor_faults() - f0,
        }
        return out


def views_around(n: int, distance_m: float = 3.0) -> list[np.ndarray]:
    """`n` OpenGL camera-to-world poses on a ring in front of the object (it faces -x), looking at the origin."""
    from opdsynth.render.plan import look_at_T_world_cam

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
    more: tuple[Path, ...] = (),
    reuse_memory: bool = False,
) -> dict:
    """The steps of a renderer's start in this process (meaningful only as the first renderer of the process);
    with `warm_up`, `SapienRenderer.warm_up` runs between making the renderer and loading the object; `more`
    objects are then loaded in turn and drawn once each (steps `load_object_2`, `first_frame_2`, ...)."""
    reused = reuse_freed_memory() if reuse_memory else False
    clock = _Clock()
    clock.step("import_sapien", lambda: __import__("sapien"))
    from opdsynth.render.plan import LightSpec, RenderConfig
    from opdsynth.render.sapien_renderer import SapienRenderer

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
    for i, other in enumerate(more, start=2):
        clock.step(f"load_object_{i}", lambda other=other: r.load(other, light))
        clock.step(f"first_frame_{i}", lambda: r.render(views_around(1)[0]))
    r.close()
    if pictures is not None:
        np.savez_compressed(pictures, **saved)
    return {
        "steps": clock.steps,
        "later_frame_ms": 1000 * float(np.median(later)) if later else None,
        "flat_brdf_lut": r.flat_brdf_lut,
        "reuse_freed_memory": reused,
        "pid": os.getpid(),
    }


def first_frame_cost(
    urdf: Path,
    views: int = 3,
    computed_brdf_lut: bool = False,
    pictures: Path | None = None,
    warm_up: bool = False,
    more: tuple[Path, ...] = (),
    reuse_memory: bool = False,
    env: dict[str, str] | None = None,
    timeout_s: float = 600.0,
) -> dict:
    """`measure_here` in a new interpreter, with `env` added to this process's environment."""
    cmd = [sys.executable, "-m", "opdsynth.render.warmup", str(urdf), *map(str, more), "--views", str(views)]
    if computed_brdf_lut:
        cmd.append("--computed-brdf-lut")
    if pictures is not None:
        cmd += ["--pictures", str(pictures)]
    if warm_up:
        cmd.append("--warm-up")
    if reuse_memory:
        cmd.append("--reuse-freed-memory")
    w0 = time.perf_counter()
    p = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout_s, env={**os.environ, **(env or {})})
    if p.returncode != 0:
        raise RuntimeError(f"{' '.join(cmd)} failed ({p.returncode}): {p.stderr[-2000:]}")
    res = json.loads(p.stdout.strip().splitlines()[-1])
    res["process_s"] = time.perf_counter() - w0  # interpreter start and exit included
    return res


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("urdf", type=Path, nargs="+", help="objects to load in turn")
    ap.add_argument("--views", type=int, default=3)
    ap.add_argument("--size", type=int, default=256)
    ap.add_argument("--computed-brdf-lut", action="store_true", help="let SAPIEN compute its BRDF table")
    ap.add_argument("--pictures", type=Path, help="save the raw Color/Position/Segmentation arrays here (.npz)")
    ap.add_argument("--warm-up", action="store_true", help="call SapienRenderer.warm_up before loading the object")
    ap.add_argument("--reuse-freed-memory", action="store_true", help="call reuse_freed_memory first")
    a = ap.parse_args(argv)
    res = measure_here(
        a.urdf[0],
        a.views,
        a.computed_brdf_lut,
        a.size,
        a.pictures,
        a.warm_up,
        tuple(a.urdf[1:]),
        a.reuse_freed_memory,
    )
    print(json.dumps(res))
    return 0


if __name__ == "__main__":
    sys.exit(main())
