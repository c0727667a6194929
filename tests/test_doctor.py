"""opdsynth doctor: says what is wrong and how to fix it, exit code non-zero when rendering cannot work."""

from __future__ import annotations

from typer.testing import CliRunner

from opdsynth import doctor
from opdsynth_cli.main import app


def test_doctor_passes_here(require_renderer):
    r = CliRunner().invoke(app, ["doctor"], env={"COLUMNS": "200"})
    assert r.exit_code == 0, r.output
    for word in ("python", "sapien", "torch", "vulkan devices", "test render", "cuda"):
        assert word in r.output
    assert "depth 2.500 m" in r.output


def test_doctor_fails_with_the_fix_when_no_device(monkeypatch):
    monkeypatch.setattr(doctor, "tiny_render", lambda: (False, "RuntimeError: failed to find a rendering device"))
    monkeypatch.setattr(doctor, "vulkan_devices", lambda: [])
    monkeypatch.setattr(doctor, "mesa_version", lambda: "22.3.6-1+deb12u2")
    report = doctor.run_doctor()
    assert not report.can_render
    r = CliRunner().invoke(app, ["doctor"], env={"COLUMNS": "200"})
    assert r.exit_code == 1
    assert "make system" in r.output and "rendering cannot work here" in r.output
    mesa = next(c for c in report.checks if c.name == "mesa lavapipe")
    assert not mesa.ok and "24.3" in mesa.detail


def test_doctor_names_the_device_that_renders(require_renderer):
    report = doctor.run_doctor()
    check = next(c for c in report.checks if c.name == "render device")
    name = doctor.render_device()
    assert check.ok and name and check.detail.startswith(name)
    listed = dict(report.vulkan_devices)
    assert name in listed, (name, listed)  # the device SAPIEN picked is one that vulkaninfo lists


def test_render_device_check_flags_a_cpu_render_beside_a_gpu():
    cpu, gpu = ("llvmpipe (LLVM 15.0.6, 256 bits)", "CPU"), ("NVIDIA H100 80GB HBM3", "DISCRETE_GPU")
    only_cpu = doctor.render_device_check(cpu[0], [cpu])
    assert only_cpu.ok and "[CPU]" in only_cpu.detail and "CPU cores" in only_cpu.detail
    on_gpu = doctor.render_device_check(gpu[0], [cpu, gpu])
    assert on_gpu.ok and on_gpu.detail == f"{gpu[0]} [DISCRETE_GPU]"
    missed_gpu = doctor.render_device_check(cpu[0], [cpu, gpu])
    assert not missed_gpu.ok and not missed_gpu.fatal and gpu[0] in missed_gpu.detail and missed_gpu.fix
    none = doctor.render_device_check(None, [])
    assert not none.ok and "make system" in none.fix
