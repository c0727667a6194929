"""The look cache, built once: every procedural texture (render/textures.py), opdsynth's environment maps as KTX
cubemaps (render/envmaps.py) and the two shader folders (render/lean_shader.py), under `$OPDSYNTH_CACHE` (default
~/.cache/opdsynth). Without it each is made the first time a renderer needs it, in whichever worker needs it
first, silently; `opdsynth render` calls `build` first when `ready()` is False and the run reads them (scenes,
`--randomize full`), and says so in one line.

The files are the ones the renderers would make themselves, by the same functions, so the output does not depend
on whether this ran. `ready()` reads a stamp written after a complete build (naming the opdsynth and SAPIEN
versions it was built for) and checks that every texture file is there; it imports neither SAPIEN nor torch.

`python -m opdsynth.render.look_cache [--workers N]` builds it and prints one line per item (`i/n what`): what the
CLI runs in a process of its own, so that the parent never loads SAPIEN.
"""

from __future__ import annotations

import argparse
import importlib.metadata
import json
import os
import sys
from collections.abc import Callable
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

from opdsynth import __version__
from opdsynth.render import envmaps, textures


def cache_root() -> Path:
    return envmaps.cache_dir().parent


def stamp_path() -> Path:
    return cache_root() / "look_cache.json"


def all_textures() -> list[textures.TextureSpec]:
    """Every texture a draw can give (kind x colour x pattern, at the size the renderers use)."""
    return [
        textures.TextureSpec(kind, color, pattern)
        for kind in textures.KINDS
        for color in sorted(textures.PALETTES[kind])
        for pattern in range(textures.PATTERNS)
    ]


def _built_for() -> dict:
    try:
        sapien = importlib.metadata.version("sapien")
    except importlib.metadata.PackageNotFoundError:
        sapien = None
    return {"opdsynth": __version__, "sapien": sapien, "textures": len(all_textures())}


def ready() -> bool:
    """Whether a complete build for this opdsynth and SAPIEN is there (its stamp, and every texture file)."""
    try:
        stamp = json.loads(stamp_path().read_text())
    except (OSError, ValueError):
        return False
    if stamp != _built_for():
        return False
    folder = textures.cache_dir()
    return all((folder / f"{spec.name}.png").is_file() for spec in all_textures())


def what() -> str:
    """The build in words, for the line that announces it."""
    return (
        f"{len(all_textures())} textures, {len(envmaps.KINDS) + 1} environment maps and 2 shader folders "
        f"into {cache_root()}"
    )


def _texture(spec: textures.TextureSpec) -> str:
    textures.texture_file(spec)
    return f"texture {spec.name}"


def build(on_item: Callable[[int, int, str], None] = lambda done, total, name: None, workers: int = 1) -> None:
    """Make every file of the cache that is not there yet (textures in `workers` processes, then the shader folders
    and the environment maps, which need SAPIEN, here), calling `on_item(done, total, name)` after each; then the
    stamp."""
    specs = all_textures()
    total, done = len(specs) + 2 + len(envmaps.KINDS) + 1, 0

    def step(name: str) -> None:
        nonlocal done
        done += 1
        on_item(done, total, name)

    if workers > 1:
        with ProcessPoolExecutor(workers) as pool:
            for name in pool.map(_texture, specs, chunksize=4):
                step(name)
    else:
        for spec in specs:
            step(_texture(spec))
    from opdsynth.render import lean_shader

    for name, make in (
        ("lean", lean_shader.lean_shader_dir),
        ("segmentation", lean_shader.segmentation_shader_dir),
    ):
        try:
            make()
        except lean_shader.LeanShaderUnavailable:
            pass  # the renderer falls back to SAPIEN's own shader and says so; nothing to cache
        step(f"shader {name}")
    for kind in envmaps.KINDS:
        envmaps.ktx_for(envmaps.latlong(kind), kind)
        step(f"environment map {kind}")
    envmaps.black_map()
    step("environment map black")
    stamp = stamp_path()
    tmp = stamp.with_name(f".{stamp.name}.{os.getpid()}")
    tmp.write_text(json.dumps(_built_for()))
    os.replace(tmp, stamp)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--workers", type=int, default=len(os.sched_getaffinity(0)))
    args = parser.parse_args(argv)

    def say(done: int, total: int, name: str) -> None:
        print(f"{done}/{total} {name}", flush=True)

    build(say, max(1, args.workers))
    return 0


if __name__ == "__main__":
    sys.exit(main())
