"""`opdsynth render`'s options, declared once: each is a row (its flag, help, help panel, which kind of run reads
it, and the config field it sets, whose default it takes), turned into the command's parameters by
`cli/options.py`. A flag that the chosen kind of run does not read is refused before any work (`unread_flags`)."""

from __future__ import annotations

import os
from pathlib import Path

from opdsynth.batch.config import RunConfig
from opdsynth.render.plan import RenderConfig
from opdsynth.scenes.records import SceneConfig

from .options import Opt

WHAT, OBJECTS, LOOKS, SCENES, FORMAT, SCALE = (
    "What to render",
    "Objects (the paper's per-object images)",
    "How it looks",
    "Scenes (rooms of several objects)",
    "Output format",
    "Scale and resume",
)
DEFAULTS = {"run": RunConfig(out=Path(".")), "render": RenderConfig(), "scene": SceneConfig()}


def _opt(name, type_, flag, help_, panel, reads=None, into=None, default=...):
    """A row; `into` "render.size" sets RenderConfig.size and takes its default."""
    if into is not None and default is ...:
        config, field = into.split(".")
        default = getattr(DEFAULTS[config], field)
    return Opt(name, type_, default, flag, help_, panel, reads, into)


RENDER_OPTIONS = (
    _opt("out", Path, "--out", "Dataset folder to write.", WHAT),
    _opt("data_root", Path | None, "--data-root", "Folder of PartNet-Mobility objects.", WHAT, into="run.data_root"),
    _opt("manifest", Path | None, "--manifest", "Manifest from relabel-parts (default: relabel now).", WHAT, into="run.manifest"),
    _opt("objects", str, "--objects", "'demo' (opdsynth's own objects), 'all', or ids.", WHAT, into="run.objects"),
    _opt("demo_count", int, "--demo-count", "Objects made for --objects demo.", WHAT, into="run.demo_count"),
    _opt("seed", int, "--seed", "Seed of every draw; the same seed gives the same bytes.", WHAT, into="run.seed"),
    _opt("scenes", int, "--scenes", "Render N rooms of 2-5 of the objects instead of single objects.", WHAT, default=0),
    _opt("views", int, "--views", "Cameras per object (or per scene state).", WHAT, into="render.views"),
    _opt("random_states", int, "--random-states", "Random states per part besides fully open.", OBJECTS, "objects", "render.random_states"),
    _opt("backgrounds_per_image", int, "--backgrounds-per-image", "Composites of each render.", OBJECTS, "objects", "render.backgrounds_per_image"),
    _opt("backgrounds", Path | None, "--backgrounds", "Colour (+ _d depth) images; default: bundled.", OBJECTS, "objects", "run.backgrounds"),
    _opt("resample_views", bool, "--resample-views", "New cameras for every state.", OBJECTS, "objects", "render.resample_views_per_state"),
    _opt("min_part_pixels", int, "--min-part-pixels", "Pixels a part needs to be annotated.", OBJECTS, "objects", "render.min_part_pixels"),
    _opt(
        "randomize_fixed_links", bool, "--randomize-fixed-links",
        "Turn knobs, dials and wheels (continuous joints) to a seeded angle per object instead of 0.",
        OBJECTS, "objects", "render.randomize_fixed_links",
    ),
    _opt("max_mesh_mb", float, "--max-mesh-mb", "Skip objects whose meshes are larger.", OBJECTS, "objects", "render.max_mesh_mb"),
    _opt("size", int, "--size", "Image side in pixels (scenes: the default camera's).", LOOKS, into="render.size"),
    _opt("supersample", int, "--supersample", "Render RGB at N x size and downscale.", LOOKS, "objects", "render.supersample"),
    _opt("randomize", str, "--randomize", "none | light | full (light, materials, sensor depth); labels never change.", LOOKS, "objects", default="none"),
    _opt("randomize_file", Path | None, "--randomize-file", "JSON ranges over the --randomize preset.", LOOKS, "objects", default=None),
    _opt("keep_exact_depth", bool, "--keep-exact-depth", "With depth noise, also write the exact depth to depth_exact/.", LOOKS, "objects", default=False),
    _opt("envmaps", Path | None, "--envmaps", "Environment maps (.ktx, lat-long) for --randomize full.", LOOKS, "objects", default=None),
    _opt("shader", str, "--shader", "default (raster) | rt (ray tracing: a GPU feature).", LOOKS, "objects", "render.shader"),
    _opt("spp", int, "--spp", "Ray-tracing samples per pixel (--shader rt).", LOOKS, "objects", "render.spp"),
    _opt("flavour", str, "--flavour", "opd (OPD's loader) | opdmulti (OPDMulti's).", SCENES, "scenes", "scene.flavour"),
    _opt("camera", str | None, "--camera", "default (--size square) | opdmulti (256 x 192).", SCENES, "scenes", "scene.camera"),
    _opt("min_part_frac", float | None, "--min-part-frac", "Share of the image a part needs (default 0.005; opdmulti 0.05).", SCENES, "scenes", "scene.min_part_frac"),
    _opt("scene_states", int, "--scene-states", "Drawn joint states per scene besides the all-closed one.", SCENES, "scenes", "scene.states"),
    _opt("distractors", int, "--distractors", "Objects without openable parts per scene (tables, chairs, shelves, boxes); 0: none.", SCENES, "scenes", "scene.distractors"),
    _opt("rle", bool, "--rle", "RLE masks instead of polygons.", FORMAT, into="render.rle"),
    _opt("h5", bool, "--h5", "Also write the OPD h5 layout.", FORMAT, default=False),
    _opt("workers", int, "--workers", "Renderer processes; 0 = this process.", SCALE, default=len(os.sched_getaffinity(0))),
    _opt("executor", str, "--executor", "local | ray", SCALE, into="run.executor"),
    _opt("ray_address", str | None, "--ray-address", "Existing Ray cluster (default: start one).", SCALE, into="run.ray_address"),
    _opt("shard", str | None, "--shard", "I/N: render the I-th of N slices of the tasks (0-based).", SCALE, default=None),
    _opt("force", bool, "--force", "Re-render tasks that are already complete.", SCALE, into="run.force"),
    _opt("timeout", float, "--timeout", "Seconds per task before its worker is stopped.", SCALE, into="run.timeout_s"),
    _opt("retries", int, "--retries", "More attempts of a task whose renderer process died.", SCALE, into="run.retries"),
    _opt("encode_threads", int, "--encode-threads", "PNG encoder threads per worker; 0 = inline.", SCALE, "objects", "render.encode_threads"),
)  # fmt: skip
