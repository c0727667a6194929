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
