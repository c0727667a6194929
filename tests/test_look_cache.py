"""The look cache (render/look_cache.py): the first scene or `--randomize full` run on an empty cache says in one
line that it builds it, with progress, and builds every texture, environment map and shader folder; later runs
find it and say nothing; the files are those the renderers make themselves."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
OPDSYNTH = Path(sys.executable).parent / "opdsynth"


def _render(cache: Path, samples_root: Path, out: Path) -> subprocess.CompletedProcess:
    cmd = [
        OPDSYNTH,
        "render",
        "--data-root",
        samples_root,
        "--objects",
        "7179,20279",
        "--scenes",
        "1",
        "--views",
        "1",
    ]
    cmd += ["--scene-states", "1", "--size", "64", "--workers", "0", "--out", out]
    env = {**os.environ, "OPDSYNTH_CACHE": str(cache), "COLUMNS": "200"}
    return subprocess.run([str(c) for c in cmd], capture_output=True, text=True, timeout=580, env=env)


@pytest.mark.slow
@pytest.mark.render
@pytest.mark.timeout(900)
def test_first_run_builds_the_look_cache_and_says_so(require_renderer, samples_root, tmp_path, monkeypatch):
    cache = tmp_path / "cache"
    p = _render(cache, samples_root, tmp_path / "first")
    assert p.returncode == 0, p.stdout + p.stderr
    lines = [line for line in p.stderr.splitlines() if "look cache" in line]
    assert lines[0].startswith("building the look cache once: 136 textures, 5 environment maps"), p.stderr
    assert any(line.startswith("look cache 143/143 items") for line in lines), lines  # progress, to the last

    monkeypatch.setenv("OPDSYNTH_CACHE", str(cache))
    from opdsynth.render import envmaps, look_cache, textures

    assert look_cache.ready()
    assert json.loads(look_cache.stamp_path().read_text())["textures"] == len(look_cache.all_textures()) == 136
    assert len(list((cache / "envmaps").glob("*.ktx"))) == 5
    # what the renderers would make themselves: the same bytes
    spec = look_cache.all_textures()[7]
    lazy = textures.texture_file(spec, tmp_path / "lazy_textures")
    assert lazy.read_bytes() == textures.texture_file(spec).read_bytes()
    made = envmaps.ktx_for(envmaps.latlong("studio"), "studio", tmp_path / "lazy_envmaps")
    assert made.ktx.read_bytes() == (cache / "envmaps" / made.ktx.name).read_bytes()

    again = _render(cache, samples_root, tmp_path / "second")
    assert again.returncode == 0, again.stdout + again.stderr
    assert "look cache" not in again.stderr, again.stderr

    (cache / "textures" / f"{spec.name}.png").unlink()
    assert not look_cache.ready()  # a texture gone: the next run builds what is missing
