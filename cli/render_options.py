"""`opdsynth render`'s options, declared once: each is a row (its flag, default, help, help panel, and which kind
of run reads it), turned into the command's parameters by `cli/options.py`'s `command_with`. A flag that the
chosen kind of run does not read is refused before any work (`unread_flags`)."""

from __future__ import annotations

import os
from pathlib import Path

from .options import Opt

WHAT, OBJECTS, LOOKS, SCENES, FORMAT, SCALE = (
    "What to render",
    "Objects (the paper's per-object images)",
    "How it looks",
    "Scenes (rooms of several objects)",
    "Output format",
    "Scale and resume",
)

RENDER_OPTIONS = (
    Opt("out", Path, ..., "--out", "Dataset folder to write.", WHAT),
    Opt("data_root", Path | None, None, "--data-root", "Folder of PartNet-Mobility objects.", WHAT),
    Opt("manifest", Path | None, None, "--manifest", "Manifest from relabel-parts (default: relabel now).", WHAT),
    Opt("objects", str, "demo", "--objects", "'demo' (opdsynth's own objects), 'all', or ids.", WHAT),
    Opt("demo_count", int, 11, "--demo-count", "Objects made for --objects demo.", WHAT),
    Opt("seed", int, 0, "--seed", "Seed of every draw; the same seed gives the same bytes.", WHAT),
    Opt("scenes", int, 0, "--scenes", "Render N rooms of 2-5 of the objects instead of single objects.", WHAT),
    Opt("views", int, 5, "--views", "Cameras per object (or per scene state).", WHAT),
    Opt("random_states", int, 3, "--random-states", "Random states per part besides fully open.", OBJECTS, "objects"),
    Opt("backgrounds_per_image", int, 4, "--backgrounds-per-image", "Composites of each render.", OBJECTS, "objects"),
    Opt("backgrounds", Path | None, None, "--backgrounds", "Colour (+ _d depth) images; default: bundled.", OBJECTS, "objects"),
    Opt("resample_views", bool, False, "--resample-views", "New cameras for every state.", OBJECTS, "objects"),
    Opt("min_part_pixels", int, 20, "--min-part-pixels", "Pixels a part needs to be annotated.", OBJECTS, "objects"),
    Opt(
        "randomize_fixed_links", bool, False, "--randomize-fixed-links",
        "Turn knobs, dials and wheels (continuous joints) to a seeded angle per object instead of 0.", OBJECTS, "objects",
    ),
    Opt("max_mesh_mb", float, 1024.0, "--max-mesh-mb", "Skip objects whose meshes are larger.", OBJECTS, "objects"),
    Opt("size", int, 256, "--size", "Image side in pixels (scenes: the default camera's).", LOOKS),
    Opt("supersample", int, 1, "--supersample", "Render RGB at N x size and downscale.", LOOKS, "objects"),
    Opt(
        "randomize", str, "none", "--randomize",
        "none | light | full (light, materials, sensor depth); labels never change.", LOOKS, "objects",
    ),
    Opt("randomize_file", Path | None, None, "--randomize-file", "JSON ranges over the --randomize preset.", LOOKS, "objects"),
    Opt(
        "keep_exact_depth", bool, False, "--keep-exact-depth",
        "With depth noise, also write the exact depth to depth_exact/.", LOOKS, "objects",
    ),
    Opt("envmaps", Path | None, None, "--envmaps", "Environment maps (.ktx, lat-long) for --randomize full.", LOOKS, "objects"),
    Opt("shader", str, "default", "--shader", "default (raster) | rt (ray tracing: a GPU feature).", LOOKS, "objects"),
    Opt("spp", int, 2, "--spp", "Ray-tracing samples per pixel (--shader rt).", LOOKS, "objects"),
    Opt("flavour", str, "opd", "--flavour", "opd (OPD's loader) | opdmulti (OPDMulti's).", SCENES, "scenes"),
    Opt("camera", str | None, None, "--camera", "default (--size square) | opdmulti (256 x 192).", SCENES, "scenes"),
    Opt(
        "min_part_frac", float | None, None, "--min-part-frac",
        "Share of the image a part needs (default 0.005; opdmulti 0.05).", SCENES, "scenes",
    ),
    Opt("rle", bool, False, "--rle", "RLE masks instead of polygons.", FORMAT),
    Opt("h5", bool, False, "--h5", "Also write the OPD h5 layout.", FORMAT),
    Opt("workers", int, len(os.sched_getaffinity(0)), "--workers", "Renderer processes; 0 = this process.", SCALE),
    Opt("executor", str, "local", "--executor", "local | ray", SCALE),
    Opt("ray_address", str | None, None, "--ray-address", "Existing Ray cluster (default: start one).", SCALE),
    Opt("shard", str | None, None, "--shard", "I/N: render the I-th of N slices of the tasks (0-based).", SCALE),
    Opt("force", bool, False, "--force", "Re-render tasks that are already complete.", SCALE),
    Opt("timeout", float, 900.0, "--timeout", "Seconds per task before its worker is stopped.", SCALE),
    Opt("retries", int, 1, "--retries", "More attempts of a task whose renderer process died.", SCALE),
    Opt("encode_threads", int, 2, "--encode-threads", "PNG encoder threads per worker; 0 = inline.", SCALE, "objects"),
)  # fmt: skip
