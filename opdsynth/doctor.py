"""`opdsynth doctor`: what a user needs to know when rendering fails, and the command that fixes each problem."""

from __future__ import annotations

import platform
import re
import shutil
import subprocess
import sys
from dataclasses import dataclass, field

FIX_MESA = "make system   (or: sudo bash scripts/setup_system.sh)"
FIX_VENV = "make setup"


@dataclass(frozen=True)
class Check:
    name: str
    ok: bool
    detail: str
    fix: str | None = None
    fatal: bool = False  # rendering cannot work while this fails


@dataclass(frozen=True)
class DoctorReport:
    checks: tuple[Check, ...]
    vulkan_devices: tuple[tuple[str, str], ...] = field(default=())  # (name, type)

    @property
    def can_render(self) -> bool:
        return not any(c.fatal and not c.ok for c in self.checks)


def _version(module: str) -> str | None:
    try:
        mod = __import__(module)
    except (ImportError, OSError):
        return None
    return getattr(mod, "__version__", "unknown")


def vulkan_devices() -> list[tuple[str, str]]:
    """(deviceName, deviceType) from `vulkaninfo --summary`; empty when the tool is missing or finds none."""
    exe = shutil.which("vulkaninfo")
    if not exe:
        return []
    try:
        out = subprocess.run([exe, "--summary"], capture_output=True, text=True, timeout=60).stdout
    except (OSError, subprocess.TimeoutExpired):
        return []
    names = re.findall(r"deviceName\s*=\s*(.+)", out)
    types = re.findall(r"deviceType\s*=\s*(\S+)", out)
    return [(n.strip(), t.replace("PHYSICAL_DEVICE_TYPE_", "")) for n, t in zip(names, types, strict=False)]


def mesa_version() -> str | None:
    try:
        out = subprocess.run(
            ["dpkg-query", "-W", "-f=${Version}", "mesa-vulkan-drivers"],
            capture_output=True,
            text=True,
            timeout=30,
        )
    except (OSError, subprocess.TimeoutExpired):
        return None
    return out.stdout.strip() or None if out.returncode == 0 else None


def tiny_render() -> tuple[bool, str]:
    """Render one frame of a unit box in SAPIEN; (ok, what happened)."""
    import time

    try:
        import numpy as np
        import sapien

        from opdsynth.render.sapien_renderer import use_flat_brdf_lut
    except ImportError as e:
        return False, f"cannot import sapien: {e}"
    t0 = time.perf_counter()
    try:
        scene = sapien.Scene()
        scene.set_ambient_light([0.5, 0.5, 0.5])
        builder = scene.create_actor_builder()
        builder.add_box_visual(half_size=[0.5, 0.5, 0.5])
        builder.build_static(name="box")
        cam = scene.add_camera("doctor", 32, 32, np.deg2rad(50), 0.01, 100)
        use_flat_brdf_lut(scene, cam)  # as the renderer does: not seconds of CPU for a table it does not need
        cam.set_local_pose(sapien.Pose([-3, 0, 0]))
        scene.update_render()
        cam.take_picture()
        pos = cam.get_picture("Position")
        depth_m = float(-pos[16, 16, 2])
    except RuntimeError as e:
        return False, f"{e}"
    ok = abs(depth_m - 2.5) < 0.01
    return ok, f"a box face at 2.5 m rendered at depth {depth_m:.3f} m in {time.perf_counter() - t0:.1f} s"


def render_device() -> str | None:
    """The name of the Vulkan device SAPIEN renders on in this process (None when it finds none)."""
    try:
        import sapien

        return sapien.Scene().render_system.device.name
    except (ImportError, RuntimeError):
        return None


def render_device_check(name: str | None, devices: list[tuple[str, str]]) -> Check:
    """Which device renders, and whether that is the CPU although a GPU is listed."""
    if name is None:
        return Check("render device", False, "SAPIEN found no device to render on", FIX_MESA)
    kind = dict(devices).get(name, "type unknown")
    detail = f"{name} [{kind}]"
    gpus = [n for n, t in devices if t in ("DISCRETE_GPU", "INTEGRATED_GPU") and n != name]
    if kind == "CPU":
        detail += " (lavapipe: rendering runs on the CPU cores)"
    if gpus and kind == "CPU":
        return Check(
            "render device",
            False,
            f"{detail}, although Vulkan lists {', '.join(gpus)}: SAPIEN ranks every GPU it can use above the "
            "CPU, so it could not use that one (`python -c 'import sapien; print(sapien.render.get_device_summary())'`)",
            "check the GPU's Vulkan driver: `vulkaninfo --summary` should show it with the NVIDIA (or Mesa) driver",
        )
    return Check("render device", True, detail)


def run_doctor(render: bool = True) -> DoctorReport:
    checks = [
        Check(
            "python",
            sys.version_info >= (3, 10),
            f"{platform.python_version()} ({sys.executable})",
            "use Python 3.10 or newer",
            fatal=True,
        )
    ]
    sapien_v = _version("sapien")
    checks.append(Check("sapien", sapien_v is not None, sapien_v or "not importable", FIX_VENV, fatal=True))
    torch_v = _version("torch")
    checks.append(Check("torch", torch_v is not None, torch_v or "not importable (needed by train)", FIX_VENV))
    mesa = mesa_version()
    if mesa is not None:
        m = re.match(r"(?:\d+:)?(\d+)\.(\d+)", mesa)
        new_enough = bool(m) and (int(m.group(1)), int(m.group(2))) >= (24, 3)
        checks.append(
            Check(
                "mesa lavapipe", new_enough, f"mesa-vulkan-drivers {mesa} (CPU rendering needs >= 24.3)", FIX_MESA
            )
        )
    devices = vulkan_devices()
    detail = (
        ", ".join(f"{n} [{t}]" for n, t in devices) if devices else "none found (vulkaninfo missing or no device)"
    )
    checks.append(
        Check("vulkan devices", bool(devices), detail, FIX_MESA + "; on a GPU host install the NVIDIA driver")
    )
    if render and sapien_v is not None:
        ok, what = tiny_render()
        fix = FIX_MESA if "rendering device" in what else None
        checks.append(Check("test render", ok, what, fix, fatal=True))
        if ok:
            checks.append(render_device_check(render_device(), devices))
    cuda = "not checked"
    if torch_v is not None:
        import torch

        cuda = (
            f"available ({torch.cuda.get_device_name(0)})" if torch.cuda.is_available() else "not available (CPU)"
        )
    checks.append(Check("cuda", True, cuda))
    from opdsynth.learn.model.weights import INSTALL_COMMAND, status

    ok, detail = status()
    checks.append(Check("imagenet weights (mobilenet_v2, --preset cpu)", ok, detail, INSTALL_COMMAND))
    return DoctorReport(tuple(checks), tuple(devices))
