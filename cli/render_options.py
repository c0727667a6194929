"""`opdsynth render`'s options, declared once: a row each (cli/options.py `Opt`) over the config it sets
(RunConfig, RenderConfig, or a job kind's own record: ObjectsJob, ScenesJob; its field gives its type and default),
grouped in --help by what a user looks for. Which rows a kind of run reads follows from the kind (`read_by`: the
render settings it reads, its own record's, the run's); a flag the chosen kind does not read is refused before any
work."""

from __future__ import annotations

import os
from pathlib import Path

from opdsynth.batch.config import JOB_KINDS, JobKind, ObjectsJob, RunConfig, ScenesJob
from opdsynth.render.plan import VIEWS, RenderConfig

from .options import Opt

WHAT, OBJECTS, LOOKS, SCENES, FORMAT, SCALE = (
    "What to render",
    "Objects (the paper's per-object images)",
    "How it looks",
    "Scenes (rooms of several objects)",
    "Output format",
    "Scale and resume",
)
RUN, RENDER, OBJECT_JOB, SCENE_JOB = RunConfig, RenderConfig, ObjectsJob, ScenesJob


RENDER_OPTIONS = (
    Opt("out", "Dataset folder to write.", WHAT, of=RUN),
    Opt("data_root", "Folder of PartNet-Mobility objects.", WHAT, of=RUN),
    Opt("manifest", "Manifest from relabel-parts (default: relabel now).", WHAT, of=RUN),
    Opt("objects", "'demo' (opdsynth's own objects), 'all', or ids.", WHAT, of=RUN),
    Opt("demo_count", "Objects made for --objects demo.", WHAT, of=RUN),
    Opt("seed", "Seed of every draw; the same seed gives the same bytes.", WHAT, of=RUN),
    Opt("scenes", "Render N rooms of 2-5 of the objects instead of single objects.", WHAT, field=None, type=int, default=0),
    Opt("views", "Cameras per object (or per scene state).", WHAT, field=None, type=int, default=VIEWS),
    Opt("random_states", "Random states per part besides fully open.", OBJECTS, of=RENDER),
    Opt("backgrounds_per_image", "Composites of each render.", OBJECTS, of=RENDER),
    Opt("backgrounds", "Colour (+ _d depth) images; default: bundled.", OBJECTS, of=OBJECT_JOB),
    Opt("resample_views", "New cameras for every state.", OBJECTS, field="resample_views_per_state", of=RENDER),
    Opt("min_part_pixels", "Pixels a part needs to be annotated.", OBJECTS, of=RENDER),
    Opt("randomize_fixed_links", "Turn knobs, dials and wheels (continuous joints) to a seeded angle per object instead of 0.", OBJECTS, of=RENDER),
    Opt("max_mesh_mb", "Skip objects whose meshes are larger.", OBJECTS, of=RENDER),
    Opt("size", "Image side in pixels (scenes: the default camera's).", LOOKS, of=RENDER),
    Opt("supersample", "Render RGB at N x size and downscale.", LOOKS, of=RENDER),
    Opt("randomize", "Looks drawn per image; labels never change.", LOOKS, field=None, type=str, default="none", choices=("none", "light", "full")),
    Opt("randomize_file", "JSON ranges over the --randomize preset.", LOOKS, field=None, type=Path | None, default=None),
    Opt("keep_exact_depth", "With depth noise, also write the exact depth to depth_exact/.", LOOKS, field=None, type=bool, default=False),
    Opt("envmaps", "Environment maps (.ktx, lat-long) for --randomize full.", LOOKS, field=None, type=Path | None, default=None),
    Opt("shader", "default is the rasteriser; rt ray traces (a GPU feature).", LOOKS, of=RENDER, choices=("default", "rt")),
    Opt("spp", "Ray-tracing samples per pixel (--shader rt).", LOOKS, of=RENDER),
    Opt("flavour", "Whose loader the files are written for.", SCENES, field="config.flavour", of=SCENE_JOB, choices=("opd", "opdmulti")),
    Opt("camera", "default: --size square; opdmulti: 256 x 192.", SCENES, field="config.camera", of=SCENE_JOB, choices=("default", "opdmulti")),
    Opt("min_part_frac", "Share of the image a part needs (default 0.005; opdmulti 0.05).", SCENES, field="config.min_part_frac", of=SCENE_JOB),
    Opt("scene_states", "Drawn joint states per scene besides the all-closed one.", SCENES, field="config.states", of=SCENE_JOB),
    Opt("distractors", "Objects without openable parts per scene (tables, chairs, shelves, boxes); 0: none.", SCENES, field="config.distractors", of=SCENE_JOB),
    Opt("rle", "RLE masks instead of polygons.", FORMAT, of=RENDER),
    Opt("h5", "Also write the OPD h5 layout.", FORMAT, field=None, type=bool, default=False),
    Opt("workers", "Renderer processes; 0 = this process.", SCALE, of=RUN, default=len(os.sched_getaffinity(0))),
    Opt("executor", "Where tasks run.", SCALE, of=RUN, choices=("local", "ray")),
    Opt("ray_address", "Existing Ray cluster (default: start one).", SCALE, of=RUN),
    Opt("shard", "I/N: render the I-th of N slices of the tasks (0-based).", SCALE, field=None, type=str | None, default=None),
    Opt("wait", "Seconds to wait for another run that holds --out to end (0: refuse at once).", SCALE, field="wait_s", of=RUN, type=float),
    Opt("force", "Re-render tasks that are already complete.", SCALE, of=RUN),
    Opt("timeout", "Seconds per task before its worker is stopped.", SCALE, field="timeout_s", of=RUN, type=float),
    Opt("retries", "More attempts of a task whose renderer process died.", SCALE, of=RUN),
    Opt("encode_threads", "PNG encoder threads per worker; 0 = inline.", SCALE, of=RENDER),
)  # fmt: skip

# the rows that make RenderConfig.randomize together (render/randomize.randomize_config), by the part each sets
LOOKS_SET = {"randomize": "randomize", "randomize_file": "randomize", "keep_exact_depth": "randomize",
             "envmaps": "randomize.environment"}  # fmt: skip


def read_by(kind: type[JobKind], opt: Opt) -> bool:
    """Whether a run of `kind` reads the row `opt`: a render setting when the kind reads it (JobKind.reads), a
    field of a kind's own record only in that kind's run, any other row (the run's) always."""
    if opt.of is RENDER:
        return kind.reads(opt.config_field)
    if opt.name in LOOKS_SET:
        return kind.reads(LOOKS_SET[opt.name])
    return opt.of not in JOB_KINDS or opt.of is kind


def read_names(kind: type[JobKind]) -> list[str]:
    """The options a run of `kind` reads."""
    return [o.name for o in RENDER_OPTIONS if read_by(kind, o)]


def rows_of(config_class: type) -> list[Opt]:
    return [o for o in RENDER_OPTIONS if o.of is config_class and o.config_field is not None]
