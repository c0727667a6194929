"""SAPIEN's rasteriser without the work opdsynth never reads back: the same pictures, about a third less CPU.

SAPIEN's "default" camera shader (`sapien/vulkan_shader/default`) draws, besides the Color, Position and
Segmentation opdsynth reads, a line pass and a point pass (for debug drawing, empty here), a false-colour picture
of each segmentation channel (a 60-colour table per pixel), a linear-depth picture and an object-coordinate
target, and it lights every background pixel before throwing the result away. On lavapipe a pass costs per pixel
whether it draws anything or not: an empty scene takes as long as an object. `lean_shader_dir()` writes a copy of
the installed default shader with exactly those parts taken out, and nothing else changed:

- `line.*` and `point.*` left out (SAPIEN builds the passes it finds files for), and the composite pass no longer
  samples them;
- the composite writes Color and Position only (no SegmentationView0/1, no linear depth);
- the G-buffer writes no object-coordinate target (and the lighting pass no longer declares it);
- the lighting pass returns the background colour for a background pixel before it lights it (the same value).

Colour, Position and Segmentation come out byte-identical to the default shader's (tests/test_lean_shader.py on
real objects, with and without an environment map and shadowed lights), and a render of the paper's settings
takes about 14 instead of 21 CPU ms on lavapipe (docs/scaling.md). Each edit must find the text it replaces in
SAPIEN's file: if an installed SAPIEN's shader differs, `lean_shader_dir` raises `LeanShaderUnavailable`
naming the file and edit, and the renderer uses SAPIEN's own shader (same pictures, slower) after one warning.
`OPDSYNTH_LEAN_SHADER=0` uses SAPIEN's own shader always.

`segmentation_shader_dir()` does the same for SAPIEN's "minimal" shader, which a scene's solo renders use
(scenes/sapien_scene.py: link ids of an object drawn alone, for `visible_fraction`): only its PositionSegmentation
target is read, so its G-buffer keeps what decides which pixels a triangle covers (the vertex stage, the alpha
test) and drops the lighting, the shadow maps draw no triangle, and its composite writes zero. The same ids come
out (tests/test_lean_shader.py on scenes of real objects), at about a quarter of the CPU per render (13.6
against 51.9 ms for a whole scene's ids on lavapipe).

The folder goes to the cache (`$OPDSYNTH_CACHE` or ~/.cache/opdsynth, then `shaders/<hash>`), named by the
hash of SAPIEN's files and of these edits; it is written whole (a temporary folder renamed into place) so that
processes that write it at once never see half of it, and no lock is shared between them.
"""

from __future__ import annotations

import hashlib
import os
import re
import shutil
import tempfile
from dataclasses import dataclass
from pathlib import Path

ENV_SWITCH = "OPDSYNTH_LEAN_SHADER"  # "0": SAPIEN's default shader


class LeanShaderUnavailable(RuntimeError):
    """SAPIEN's shader is not the one these edits were made for."""


@dataclass(frozen=True)
class Edit:
    file: str  # in the default shader folder
    what: str  # why, for the error
    old: str  # a regular expression that must match exactly once
    new: str


_LINE_POINT_SAMPLERS = r"layout\(set = 0, binding = [3-6]\) uniform sampler2D sampler(Line|Point)(Depth)?;\n"

EDITS: tuple[Edit, ...] = (
    # composite: only Color and Position, no line or point pass to draw over them
    Edit("composite0.frag", "line and point samplers", f"({_LINE_POINT_SAMPLERS}){{4}}", ""),
    Edit(
        "composite0.frag",
        "the depth sampler's binding",
        r"binding = 7\) uniform sampler2D samplerGbufferDepth;",
        "binding = 2) uniform sampler2D samplerGbufferDepth;",
    ),
    Edit(
        "composite0.frag",
        "the segmentation sampler",
        r"layout\(set = 0, binding = 1\) uniform usampler2D samplerSegmentation;\n",
        "",
    ),
    Edit(
        "composite0.frag",
        "the position sampler's binding",
        r"binding = 2\) uniform sampler2D samplerPositionRaw;",
        "binding = 1) uniform sampler2D samplerPositionRaw;",
    ),
    Edit(
        "composite0.frag",
        "the outputs",
        r"layout\(location = 1\) out vec4 outDepthLinear;\n"
        r"layout\(location = 2\) out vec4 outSegmentationView0;\n"
        r"layout\(location = 3\) out vec4 outSegmentationView1;\n"
        r"layout\(location = 4\) out vec4 outPosition;",
        "layout(location = 1) out vec4 outPosition;",
    ),
    Edit("composite0.frag", "the false-colour table", r"vec4 colors\[60\] = \{[^}]*\};\n", ""),
    Edit(
        "composite0.frag",
        "linear depth and segmentation views",
        r"  outDepthLinear\.x = position\.z;\n\n"
        r"  uvec2 seg = texture\(samplerSegmentation, inUV\)\.xy;\n"
        r"  outSegmentationView0 = [^\n]*\n  outSegmentationView1 = [^\n]*\n",
        "",
    ),
    Edit(
        "composite0.frag",
        "the line and point overlays",
        r"  vec4 lineColor = texture\(samplerLine, inUV\);\n.*?(?=  outPosition = )",
        "",
    ),
    # G-buffer: no object-coordinate target
    Edit(
        "gbuffer.frag",
        "the custom target",
        r"layout\(location = 5\) out vec4 outCustom;\nlayout\(location = 6\) out vec4 outEmission;",
        "layout(location = 5) out vec4 outEmission;",
    ),
    Edit("gbuffer.frag", "the custom value", r"  outCustom = vec4\(objectCoord, 1\);\n", ""),
    Edit(
        "deferred.frag",
        "the custom sampler",
        r"layout\(set = 2, binding = 6\) uniform sampler2D samplerCustom;\n",
        "",
    ),
    # lighting: a background pixel gets the background colour without being lit first
    Edit(
        "deferred.frag",
        "the background's early return",
        r"(  csPosition /= csPosition\.w;\n)",
        r"\1  if (depth == 1) {\n"
        r"    outLighting = vec4(getBackgroundColor((cameraBuffer.viewMatrixInverse * csPosition).xyz), 0.f);\n"
        r"    return;\n  }\n",
    ),
)
LEFT_OUT = ("line.frag", "line.vert", "point.frag", "point.vert")

# SAPIEN's "minimal" shader for cameras whose PositionSegmentation alone is read (link ids)
SEGMENTATION_EDITS: tuple[Edit, ...] = (
    Edit(
        "gbuffer.frag",
        "the lighting",  # from the material's values on; the alpha test (a discard) above it stays
        r"  frm\.r = materialBuffer\.fresnel \* 0\.08;\n.*?(?=  outPositionSegmentation = )",
        "  outColorRaw = vec4(0.0, 0.0, 0.0, albedo.a);\n",
    ),
    Edit(
        "shadow.vert",
        "the shadow maps' vertices",  # outside the view volume: the pass runs, nothing is drawn
        r"  gl_Position = lightBuffer\.projectionMatrix \* [^\n]*;",
        "  gl_Position = vec4(2.0, 2.0, 2.0, 1.0);",
    ),
    Edit(
        "composite0.frag",
        "the composite",
        r"void main\(\) \{\n.*\}\s*\Z",
        "void main() {\n  outColor = vec4(0.0);\n}\n",
    ),
)


def sapien_shader_root() -> Path:
    import sapien

    return Path(sapien.__file__).resolve().parent / "vulkan_shader"


def cache_root() -> Path:
    """`shaders/` beside the environment maps and textures in opdsynth's cache."""
    from opdsynth.render.envmaps import cache_dir

    return cache_dir().parent / "shaders"


def enabled() -> bool:
    return os.environ.get(ENV_SWITCH, "1") != "0"


def edited_sources(folder: Path, edits: tuple[Edit, ...], left_out: tuple[str, ...] = ()) -> dict[str, str]:
    """The files (name -> text) of SAPIEN's shader `folder` with `edits` applied and `left_out` left out; raises
    LeanShaderUnavailable when an edit does not find, exactly once, the text it replaces."""
    files = {p.name: p.read_text() for p in sorted(folder.iterdir()) if p.is_file()}
    missing = [n for n in (*left_out, *{e.file for e in edits}) if n not in files]
    if missing:
        raise LeanShaderUnavailable(f"{folder} has no {', '.join(missing)}")
    for name in left_out:
        del files[name]
    for e in edits:
        text, count = re.subn(e.old, e.new, files[e.file], flags=re.DOTALL)
        if count != 1:
            raise LeanShaderUnavailable(
                f"{folder / e.file}: the edit for {e.what} matched {count} times, not once "
                "(a SAPIEN whose shader differs from 3.0.3's)"
            )
        files[e.file] = text
    return files


def lean_sources(default_dir: Path) -> dict[str, str]:
    """The lean shader's files from SAPIEN's default ones."""
    return edited_sources(default_dir, EDITS, LEFT_OUT)


def segmentation_sources(minimal_dir: Path) -> dict[str, str]:
    """The segmentation shader's files from SAPIEN's minimal ones."""
    return edited_sources(minimal_dir, SEGMENTATION_EDITS)


def lean_shader_dir(root: Path | None = None, cache: Path | None = None) -> Path:
    """The lean shader folder in the cache (written the first time), beside a copy of SAPIEN's `common` folder
    that its files include."""
    root = root or sapien_shader_root()
    return _cached_shader("lean", lean_sources(root / "default"), root, cache or cache_root())


def segmentation_shader_dir(root: Path | None = None, cache: Path | None = None) -> Path:
    """The segmentation shader folder in the cache, as lean_shader_dir."""
    root = root or sapien_shader_root()
    return _cached_shader("segmentation", segmentation_sources(root / "minimal"), root, cache or cache_root())


def _cached_shader(name: str, files: dict[str, str], root: Path, cache: Path) -> Path:
    """`cache/<hash>/<name>` holding `files`, beside `common`: written whole the first time (a temporary folder
    renamed into place), found after."""
    common = {p.name: p.read_text() for p in sorted((root / "common").iterdir()) if p.is_file()}
    digest = hashlib.sha256(name.encode() + b"\0")
    for group in (files, common):
        for fname, text in group.items():
            digest.update(fname.encode() + b"\0" + text.encode() + b"\0")
    home = cache / digest.hexdigest()[:16]
    done = home / name / "composite0.frag"
    if not done.is_file():
        cache.mkdir(parents=True, exist_ok=True)
        tmp = Path(tempfile.mkdtemp(prefix=".tmp-", dir=cache))
        try:
            for folder, group in ((name, files), ("common", common)):
                (tmp / folder).mkdir()
                for fname, text in group.items():
                    (tmp / folder / fname).write_text(text)
            try:
                tmp.rename(home)
            except OSError:  # another process put the same folder there first
                if not done.is_file():
                    raise
        finally:
            shutil.rmtree(tmp, ignore_errors=True)
    return home / name
