"""The GPU check (scripts/gpu_check.sh, scripts/gpu_check.py, scripts/gpu_wheels.sh) kept from rotting: its dry
run with `--device cpu --tiny` goes through every step here, on the CPU."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]


def _env(**extra) -> dict:
    env = {k: v for k, v in os.environ.items() if k not in ("MAKEFLAGS", "MAKELEVEL", "MFLAGS")}
    return {**env, **extra}


@pytest.mark.render
@pytest.mark.slow
@pytest.mark.timeout(900)
def test_gpu_check_dry_run_on_the_cpu(require_renderer, samples_root, tmp_path):
    out = tmp_path / "gpu_check.json"
    cmd = ["bash", "scripts/gpu_check.sh", "--device", "cpu", "--tiny", "--workers", "0", "--out", out]
    cmd += ["--samples", samples_root]
    p = subprocess.run(
        [str(c) for c in cmd],
        cwd=REPO,
        capture_output=True,
        text=True,
        timeout=880,
        env=_env(GPU_CHECK_LIMIT_S="870"),
    )
    assert out.is_file(), p.stderr[-3000:]
    result = json.loads(out.read_text())
    failed = {k: v.get("error") for k, v in result["steps"].items() if not v["ok"]}
    assert not failed and p.returncode == 0, (failed, p.stderr[-3000:])
    steps, summary = result["steps"], result["summary"]
    assert len(steps) == 9 and json.loads(p.stdout) == summary  # every step ran; stdout is the summary
    assert summary["render_device"] and summary["first_frame_s"] > 0
    assert summary["render_images_per_s_none"] > 0 and summary["render_images_per_s_full"] > 0
    assert summary["train_s_per_step_fp32"] > 0 and summary["train_s_per_step_amp"] > 0
    assert steps["train_amp"]["output"].count("mixed precision on") == 1
    pdet = summary["transfer_pdet"]  # trained on each set, evaluated on each test split
    assert set(pdet) == {"real", "own", "both"} and all(v is not None for d in pdet.values() for v in d.values())
    assert steps["render_rt"]["renders"] >= 1


def test_gpu_check_without_venv_or_wheels_says_what_to_do(tmp_path):
    p = subprocess.run(
        ["bash", "scripts/gpu_check.sh", "--tiny"],
        cwd=REPO,
        capture_output=True,
        text=True,
        timeout=60,
        env=_env(OPDSYNTH_VENV=str(tmp_path / "no-venv"), OPDSYNTH_WHEELS=str(tmp_path / "no-wheels")),
    )
    assert p.returncode == 2 and "scripts/gpu_wheels.sh" in p.stderr, p.stderr
    assert not (tmp_path / "no-venv").exists()


def test_gpu_wheels_downloads_the_lock_and_the_installers(tmp_path):
    """pip is faked (no registry here): the script asks it for every pin of requirements.lock plus pip,
    setuptools and wheel, into the folder given; with PYTHON_VERSION, binary wheels for that Python only."""
    fake = tmp_path / "python"
    fake.write_text('#!/bin/sh\necho "$@" > "$ARGS_FILE"\n')
    fake.chmod(0o755)
    args_file = tmp_path / "args"
    for extra, expect in (
        ({}, ()),
        ({"PYTHON_VERSION": "3.11"}, ("--only-binary=:all:", "--python-version 3.11")),
    ):
        p = subprocess.run(
            ["bash", "scripts/gpu_wheels.sh", str(tmp_path / "w")],
            cwd=REPO,
            capture_output=True,
            text=True,
            timeout=60,
            env=_env(PY=str(fake), ARGS_FILE=str(args_file), **extra),
        )
        assert p.returncode == 0, p.stderr
        args = args_file.read_text()
        assert args.startswith("-m pip download --dest " + str(tmp_path / "w"))
        assert f"-r {REPO / 'requirements.lock'}" in args and "setuptools>=77" in args and " wheel" in args
        assert all(e in args for e in expect)


def test_gpu_check_rejects_unknown_steps(samples_root):
    p = subprocess.run(
        [sys.executable, "scripts/gpu_check.py", "--only", "render_none,bogus", "--samples", str(samples_root)],
        cwd=REPO,
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert p.returncode == 2 and "bogus" in p.stderr and "render_none" in p.stderr
