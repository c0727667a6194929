"""Where a worker's CPU goes, per image: one renderer process, the objects of a manifest rendered in turn.

`profile_worker` renders as a worker of `opdsynth render --workers 2` on 2 cores does (LP_NUM_THREADS=1, the
default RenderConfig unless told), but with the PNG encoding inline so that each step's CPU seconds are its
own: the process's CPU time (lavapipe's threads included) is read around each step by wrapping the functions
that the pipeline calls, and a step inside another is counted once, in the inner one. Nothing that is written
changes (the wrappers only time). The steps, in the order of a render:

render: the camera posed, the scene updated and the frame converted (SapienRenderer.render less the two below);
rasterise (take_picture); readback (get_picture of Color, Position, Segmentation); masks and motion
(_annotate_frame less the polygons); masks to polygons (or RLE); compositing; RGB to BGR; depth to mm; PNG
encode, colour and depth apart; file writes; image and annotation records; the shard JSON; plan, load and
unload of an object; the merge of the shards into the split files; "other": the rest of render_object.
Run alone (`python benchmarks/cpu_profile.py`), it prints the table; bench_render.py --cpu-only runs it in a
fresh process.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import shutil
import subprocess
import sys
import tempfile
import time
from contextlib import contextmanager
from pathlib import Path

DEFAULT_DATA = Path(__file__).resolve().parents[2] / "shared" / "partnet_mobility_more"
DEFAULT_MANIFEST = Path(__file__).resolve().parents[1] / "assets_manifest" / "partnet_more.json"

STEPS = (
    ("render", "render: pose, scene update, frame conversion"),
    ("rasterise", "render: rasterise (take_picture)"),
    ("readback", "readback (get_picture x 3)"),
    ("masks", "masks per part (isin), bbox, motion"),
    ("polygons", "masks to polygons (or RLE)"),
    ("composite", "compositing on backgrounds"),
    ("bgr", "RGB to BGR (cv2.imencode wants BGR)"),
    ("depth_mm", "depth to uint16 mm"),
    ("png_rgb", "PNG encode, colour"),
    ("png_depth", "PNG encode, depth (16 bit)"),
    ("file_write", "file writes (PNG bytes to disk)"),
    ("records", "image and annotation records (dicts)"),
    ("shard_json", "shard JSON (encode, write, fsync)"),
    ("object", "per object: plan, URDF check, load, unload"),
    ("merge", "merge shards into split files"),
    ("other", "other (loop, variants, moves into place)"),
)


class StepClock:
    """CPU seconds of this process per step; a step's time excludes that of steps timed inside it."""

    def __init__(self) -> None:
        self.cpu_s = dict.fromkeys((k for k, _ in STEPS), 0.0)
        self.calls = dict.fromkeys(self.cpu_s, 0)
        self._stack: list[list] = []

    @contextmanager
    def step(self, key: str):
        frame = [key, time.process_time(), 0.0]  # key, start, time of inner steps
        self._stack.append(frame)
        try:
            yield
        finally:
            self._stack.pop()
            spent = time.process_time() - frame[1]
            self.cpu_s[key] += spent - frame[2]
            self.calls[key] += 1
            if self._stack:
                self._stack[-1][2] += spent

    def wrap(self, key: str, fn, pick=None):
        def timed(*args, **kwargs):
            with self.step(pick(args) if pick else key):
                return fn(*args, **kwargs)

        return timed


class _TimedCamera:
    """The renderer's camera with take_picture and get_picture timed; everything else passed through."""

    def __init__(self, camera, clock: StepClock):
        self._camera = camera
        self.take_picture = clock.wrap("rasterise", camera.take_picture)
        self.get_picture = clock.wrap("readback", camera.get_picture)

    def __getattr__(self, name):
        return getattr(self._camera, name)


def _png_step(args) -> str:
    """encode_png(image, ...) or cv2.imencode(".png", image, ...): colour or depth, by the image's dtype."""
    image = args[0] if hasattr(args[0], "dtype") else args[1]
    return "png_depth" if image.dtype.itemsize == 2 else "png_rgb"


class _TimedCv2:
    """writer.py's cv2 (before its own PNG writer) with imencode (by dtype) and cvtColor timed."""

    def __init__(self, cv2, clock: StepClock):
        self._cv2 = cv2
        self.imencode = clock.wrap("", cv2.imencode, _png_step)
        self.cvtColor = clock.wrap("bgr", cv2.cvtColor)

    def __getattr__(self, name):
        return getattr(self._cv2, name)


@contextmanager
def _patched(clock: StepClock, renderer):
    from opdsynth.batch import staging
    from opdsynth.dataset import writer
    from opdsynth.render import annotate, pipeline

    patches = [
        (pipeline, "_annotate_frame", "masks"),
        (annotate, "mask_to_polygons", "polygons"),
        (annotate, "mask_to_rle", "polygons"),
        (pipeline, "composite", "composite"),
        (writer, "depth_to_mm", "depth_mm"),
        (writer, "_write_png", "file_write"),
        (pipeline, "_add_records", "records"),
        (staging, "atomic_write_json", "shard_json"),  # the shard and the commit's journal
        (pipeline, "plan_object", "object"),
        (pipeline, "_checked_urdf", "object"),
        (pipeline, "_write_variants", "other"),
        (staging, "commit", "other"),
    ]
    saved = [(mod, name, getattr(mod, name)) for mod, name, _ in patches]
    for mod, name, key in patches:
        setattr(mod, name, clock.wrap(key, getattr(mod, name)))
    if hasattr(writer, "encode_png"):  # opdsynth's own PNG writer
        saved.append((writer, "encode_png", writer.encode_png))
        writer.encode_png = clock.wrap("", writer.encode_png, _png_step)
    else:  # the code before it (cv2.imencode), for a profile of that
        saved.append((writer, "cv2", writer.cv2))
        writer.cv2 = _TimedCv2(writer.cv2, clock)
    camera = renderer.camera
    renderer.camera = _TimedCamera(camera, clock)
    inst = {name: getattr(renderer, name) for name in ("render", "load", "unload")}
    renderer.render = clock.wrap("render", inst["render"])
    renderer.load = clock.wrap("object", inst["load"])
    renderer.unload = clock.wrap("object", inst["unload"])
    try:
        yield
    finally:
        for mod, name, fn in saved:
            setattr(mod, name, fn)
        renderer.camera = camera
        for name in inst:
            delattr(renderer, name)  # back to the class's methods


def profile_worker(data_root: Path, manifest_path: Path, out: Path, limit: int | None = None, config=None) -> dict:
    """Render the manifest's objects (the first `limit`) in this process with every step timed; returns CPU ms
    per image of each step, the start-up of this process and of its renderer, and the written PNGs' sizes."""
    cpu_at_entry = _cpu_s(resource.RUSAGE_SELF)  # interpreter and imports (the module's own)
    from opdsynth.assets.manifest import load_manifest
    from opdsynth.batch.tasks import render_committed
    from opdsynth.dataset.writer import merge_shards
    from opdsynth.render.backgrounds import load_backgrounds
    from opdsynth.render.hashing import run_hash
    from opdsynth.render.pipeline import ObjectRenderer, ObjectTask
    from opdsynth.render.plan import RenderConfig
    from opdsynth.render.sapien_renderer import SapienRenderer

    cfg = config or RenderConfig(encode_threads=0)
    manifest = load_manifest(manifest_path)
    records = manifest.objects[:limit] if limit else manifest.objects
    imports_s = _cpu_s(resource.RUSAGE_SELF)
    backgrounds = load_backgrounds(None, cfg.size)
    renderer = SapienRenderer(cfg)
    renderer.warm_up()
    startup_s = _cpu_s(resource.RUSAGE_SELF)
    chash = run_hash(cfg, 0, backgrounds)
    clock = StepClock()
    shutil.rmtree(out, ignore_errors=True)
    images = renders = 0
    c0, t0 = time.process_time(), time.perf_counter()
    try:
        with _patched(clock, renderer):
            for rec in records:
                composites = min(cfg.backgrounds_per_image, len(backgrounds))
                task = ObjectTask(rec, str(data_root / rec.path), cfg, 0, str(out), None, chash, composites)
                res = render_committed(task, ObjectRenderer(renderer, backgrounds))
                images, renders = images + res.images, renders + res.renders
            with clock.step("merge"):
                merge_shards(out, workers=1)
        loop_cpu_s, loop_s = time.process_time() - c0, time.perf_counter() - t0
        sizes = png_sizes(out)
    finally:
        renderer.close()
        shutil.rmtree(out, ignore_errors=True)
    clock.cpu_s["other"] += loop_cpu_s - sum(clock.cpu_s.values())  # render_object's own lines
    return {
        "objects": len(records),
        "images": images,
        "renders": renders,
        "config": {"size": cfg.size, "views": cfg.views, "png_compression": cfg.png_compression},
        "lavapipe_threads": os.environ.get("LP_NUM_THREADS", ""),
        "loop_cpu_s": loop_cpu_s,
        "loop_s": loop_s,
        "cpu_ms_per_image": 1000 * loop_cpu_s / images,
        "steps_cpu_ms_per_image": {k: 1000 * v / images for k, v in clock.cpu_s.items()},
        "steps_calls": clock.calls,
        "startup_cpu_s": {
            "interpreter": cpu_at_entry,
            "imports_and_manifest": imports_s - cpu_at_entry,
            "renderer_and_first_frame": startup_s - imports_s,
        },
        "png_bytes": sizes,
    }


PAPER_IMAGES = 151_375  # OPDSynth (the OPD paper): 683 objects
TARGET_CPU_MS_PER_IMAGE = 8.0  # so that PAPER_IMAGES take at most 10 minutes of this machine's 2 cores
PAPER_SHAPE = {"size": 256, "views": 5, "random_states": 3}  # RenderConfig's defaults, the paper's settings


TWICE_OFFSET = (
    90_000_000  # the second copy of an object in the twice run: its id plus this (no real id is as high)
)


def twice_root(data_root: Path, manifest_path: Path, ids: list[int], folder: Path) -> tuple[Path, Path]:
    """A data root and a manifest holding each of `ids` twice: under its id (a link to the object's folder) and
    under id + TWICE_OFFSET (a copy of its files). The copy is another object to the renderer: its own id, so its
    own cameras, states and backgrounds, and its own files, so no cache that knows a file by its resolved path
    (SAPIEN's meshes and textures) serves it: rendering both costs what twice as many objects of the same kind
    cost."""
    manifest = json.loads(Path(manifest_path).read_text())
    by_id = {o["model_id"]: o for o in manifest["objects"]}
    root = folder / "objects"
    root.mkdir(parents=True)
    objects = []
    for model_id in ids:
        record = by_id[model_id]
        source = (Path(data_root) / record["path"]).resolve()
        (root / str(model_id)).symlink_to(source, target_is_directory=True)
        shutil.copytree(source, root / str(model_id + TWICE_OFFSET), symlinks=False)
        for new_id in (model_id, model_id + TWICE_OFFSET):
            objects.append({**record, "model_id": new_id, "path": str(new_id)})
    twice = folder / "manifest.json"
    twice.write_text(json.dumps({**manifest, "data_root": str(root), "objects": objects, "failures": []}))
    return root, twice


def cpu_per_image(
    data_root: Path,
    manifest_path: Path,
    out: Path,
    trials: int,
    shape: dict,
    workers: int = 2,
    objects: int | None = None,
) -> dict:
    """CPU ms per image as a user pays it: `opdsynth render --workers N` over the manifest's objects (the first
    `objects`) in a fresh process, `trials` times (median kept), CPU of the whole process tree; then the same
    objects twice over (`twice_root`), `trials` times. A run's CPU is a part paid once (the CLI's and each
    worker's start-up, the first frames) and a part per image; the two runs' medians give both: per further
    image (the difference over the difference in images) and once per run (the rest of the first run). The
    paper's 151,375 images cost one run's once-part plus 151,375 further images: that, per image, is the
    verdict's number. Then the profile of one worker (`profile_worker`, in a fresh process of this script)."""
    from render_measures import render_cli

    from opdsynth.assets.manifest import load_manifest

    ids = [r.model_id for r in load_manifest(manifest_path).objects][:objects]
    flags = (
        "--size",
        str(shape["size"]),
        "--views",
        str(shape["views"]),
        "--random-states",
        str(shape["random_states"]),
    )

    def median(runs: list[dict]) -> dict:
        return sorted(runs, key=lambda r: r["cpu_ms_per_image"])[(len(runs) - 1) // 2]

    objects_str = ",".join(map(str, ids))
    runs = [render_cli(data_root, manifest_path, out, workers, flags, objects_str) for _ in range(trials)]
    with tempfile.TemporaryDirectory(prefix="twice-", dir=out.parent) as tmp:
        root2, manifest2 = twice_root(data_root, manifest_path, ids, Path(tmp))
        twice_runs = [render_cli(root2, manifest2, out, workers, flags) for _ in range(trials)]
    once, twice = median(runs), median(twice_runs)
    added_images = twice["images"] - once["images"]
    per_image_ms = 1000 * (twice["cpu_s"] - once["cpu_s"]) / added_images
    per_run_s = once["cpu_s"] - per_image_ms / 1000 * once["images"]
    paper_ms = per_image_ms + 1000 * per_run_s / PAPER_IMAGES
    profile_json = out.with_name("cpu_profile.json")
    cmd = [
        sys.executable,
        __file__,
        "--data-root",
        str(data_root),
        "--manifest",
        str(manifest_path),
        "--json",
        str(profile_json),
        "--limit",
        str(len(ids)),
        *flags,
    ]
    try:
        proc = subprocess.run(cmd, capture_output=True, text=True)
        if proc.returncode != 0:
            raise RuntimeError(f"{' '.join(cmd)} failed ({proc.returncode}): {proc.stderr[-2000:]}")
        profile = json.loads(profile_json.read_text())
    finally:
        profile_json.unlink(missing_ok=True)
    paper = shape == PAPER_SHAPE and objects is None
    return {
        "objects": len(ids),
        "shape": shape,
        "paper_settings": paper,
        "runs": runs,
        "median": once,
        "cpu_ms_per_image": once["cpu_ms_per_image"],  # this run's, start-up included
        "twice_runs": twice_runs,
        "twice_median": twice,
        "per_further_image_cpu_ms": per_image_ms,
        "per_run_cpu_s": per_run_s,
        "paper_cpu_ms_per_image": paper_ms,
        "target_cpu_ms_per_image": TARGET_CPU_MS_PER_IMAGE,
        "target_met": paper_ms <= TARGET_CPU_MS_PER_IMAGE,
        "paper_images_minutes_on_2_cores": PAPER_IMAGES * paper_ms / 1000 / 2 / 60,
        "profile": profile,
    }


def png_sizes(root: Path) -> dict:
    """Bytes of the written PNGs: colour (every split folder) and depth."""
    colour = [p for p in root.glob("*/*.png") if p.parent.name not in ("depth", "depth_exact")]
    depth = list((root / "depth").glob("*.png"))
    return {
        "colour_files": len(colour),
        "colour_bytes": sum(p.stat().st_size for p in colour),
        "depth_files": len(depth),
        "depth_bytes": sum(p.stat().st_size for p in depth),
    }


def _cpu_s(who) -> float:
    r = resource.getrusage(who)
    return r.ru_utime + r.ru_stime


def table(p: dict) -> str:
    rows = ["| step | CPU ms per image | share |", "|---|---:|---:|"]
    total = p["cpu_ms_per_image"]
    for key, label in STEPS:
        v = p["steps_cpu_ms_per_image"][key]
        rows.append(f"| {label} | {v:.2f} | {100 * v / total:.0f}% |")
    rows.append(f"| **all (one worker, steady)** | **{total:.2f}** | 100% |")
    return "\n".join(rows)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--data-root", type=Path, default=DEFAULT_DATA)
    ap.add_argument("--manifest", type=Path, default=DEFAULT_MANIFEST)
    ap.add_argument("--limit", type=int, default=None, help="only the first N objects of the manifest")
    ap.add_argument("--json", type=Path, default=None, help="write the result here too")
    ap.add_argument("--size", type=int, default=256)
    ap.add_argument("--views", type=int, default=5)
    ap.add_argument("--random-states", type=int, default=3)
    args = ap.parse_args()
    os.environ.setdefault("LP_NUM_THREADS", "1")  # as a worker of --workers 2 on 2 cores
    from opdsynth.render.plan import RenderConfig

    cfg = RenderConfig(size=args.size, views=args.views, random_states=args.random_states, encode_threads=0)
    with tempfile.TemporaryDirectory(prefix="opdsynth-cpu-profile-") as tmp:
        p = profile_worker(args.data_root, args.manifest, Path(tmp) / "out", args.limit, cfg)
    if args.json:
        args.json.write_text(json.dumps(p, indent=1))
    print(table(p))
    print(f"{p['images']} images, {p['renders']} renders, {p['loop_cpu_s']:.1f} CPU s in {p['loop_s']:.1f} s")
    print(json.dumps({k: p[k] for k in ("startup_cpu_s", "png_bytes")}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
