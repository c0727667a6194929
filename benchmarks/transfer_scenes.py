"""Do scenes teach what single objects do not? Train OpdRcnn-O (RGBD) on rooms of opdsynth's own objects, on single
own objects (the same number of training images and steps) and on the same rooms with `--randomize full`;
evaluate each on rooms of the 30 real objects of ../shared (rendered plain), on the same rooms with a look no
training set used, and on the single real objects. Not a test.

    python benchmarks/transfer_scenes.py               # reduced CPU settings (transfer.py's cpu preset, fixed steps)

The training recipe is `benchmarks/transfer.py`'s `cpu` preset (ResNet-18 from scratch, AdamW 3e-4, two stages)
with a fixed number of steps for every arm and no time limit; its functions render, compose, train and evaluate.
Steps, each reused when its output is complete (rerun after a crash, or `--fresh` to redo all):
 1. objects: `--own-count` objects of opdsynth's own (`opdsynth make-objects`) and links to the real ones;
 2. `opdsynth relabel-parts` of each set; the own objects keep their object-level split (the scenes of a train
    object are train scenes), the real objects are all put in the test split: no arm trains on a real object,
    so every real room and every real object is a test image;
 3. renders: own scenes plain and with `--randomize full` (the same seed: the same rooms, cameras and labels),
    single own objects plain, real scenes plain, single real objects plain;
 4. the unseen look (`transfer.unseen_look`): every real-scene RGB image redrawn with `apply_camera_effects` at
    `transfer.unseen_camera()`'s ranges
    (each wider than `CameraEffects()`, the ranges of `--randomize full`) from another seed, after a global hue
    rotation of up to +-`transfer.HUE_DEG`; labels and depth are the plain images';
 5. the arms' training splits cut to the same number of images (a seeded subset of the larger ones; valid
    splits whole), then `opdsynth.learn.train.train` on each;
 6. each model on each evaluation set (`--eval-sets`: some of them; all are rendered), with MostFreq and RandMot
    on its detections, read at the training settings' test time (`transfer.test_time_motion`: the preset's flip,
    pose refinement and axis snap; `--train test_flip=False` reads a kept run without the flip);
    `transfer_scenes.md` (the tables), `results.json` and `learning_curve.png`.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import shutil
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parent))

import transfer  # noqa: E402  (the transfer benchmark's settings and steps)

from opdsynth.dataset.reader import annotation_path, read_annotations  # noqa: E402

ARMS = ("own_scenes", "own_objects", "own_scenes_full", "objects_then_scenes")
# OPDMulti's recipe: start from the single-object weights (own_objects of the same seed), fine-tune on the rooms
FINE_TUNED = {"objects_then_scenes": ("own_scenes", "own_objects")}  # arm: (its training data, its start)
EVAL_SETS = ("real_scenes", "real_scenes_unseen_look", "real_objects")


@dataclass(frozen=True)
class StudySettings:
    size: int = 128
    own_count: int = 300
    # scenes (rooms): own objects for training, the real ones for evaluation
    own_scenes: int = 150
    real_scenes: int = 120
    scene_views: int = 2
    scene_states: int = 3
    distractors: int = 4
    # the own (training) rooms' distractors; None: `distractors`, as the real rooms'
    own_distractors: int | None = None
    # single objects
    own_object_views: int = 2
    own_object_states: int = 1
    own_object_backgrounds: int = 1
    real_object_views: int = 2
    real_object_states: int = 1
    real_object_backgrounds: int = 1
    # training: transfer.py's cpu preset with these steps for every arm and no time limit
    steps: int = 1500
    eval_images: int | None = None  # a seeded subset of each evaluation set; None: all


def say(text: str) -> None:
    print(text, flush=True)


# ------------------------------------------------------------------------------------------------ data
def all_test(manifest: Path, out: Path) -> Path:
    """A copy of `manifest` with every object in the test split."""
    m = json.loads(manifest.read_text())
    for o in m["objects"]:
        if o.get("split") is not None:
            o["split"] = "test"
    out.write_text(json.dumps(m))
    return out


def scene_flags(s: StudySettings, scenes: int, randomize: str, seed: int, own: bool) -> list[Any]:
    """`opdsynth render`'s scene flags for the own (training) rooms or, `own` false, the real (evaluation) ones."""
    distractors = s.own_distractors if own and s.own_distractors is not None else s.distractors
    return [
        "--scenes", scenes, "--views", s.scene_views, "--scene-states", s.scene_states, "--distractors",
        distractors, "--randomize", randomize, "--size", s.size, "--seed", seed,
    ]  # fmt: skip


def object_flags(s: StudySettings, views: int, states: int, bgs: int, seed: int) -> list[Any]:
    return [
        "--views", views, "--random-states", states, "--backgrounds-per-image", bgs, "--randomize", "none",
        "--size", s.size, "--seed", seed,
    ]  # fmt: skip


def train_images(data: Path) -> list[str]:
    path = annotation_path(data, "train")
    return sorted(i["file_name"] for i in read_annotations(path)["images"]) if path.is_file() else []


def cut_train(src: Path, out: Path, n: int, seed: int) -> Path:
    """`src` with a seeded `n` of its train images (valid and test whole; files linked)."""
    import numpy as np

    names = train_images(src)
    if n > len(names):
        raise ValueError(f"cut_train: asked for {n} train images of {src}, which has {len(names)}")
    rng = np.random.default_rng(seed)
    keep = {names[int(i)] for i in rng.choice(len(names), size=n, replace=False)}
    return transfer.compose([src], out, keep={"train": keep})


def parts_per_image(data: Path, split: str) -> float:
    path = annotation_path(data, split)
    coco = read_annotations(path) if path.is_file() else {"images": []}
    return len(coco.get("annotations", [])) / max(1, len(coco["images"]))


# ------------------------------------------------------------------------------------------------ main
def chosen(parser: argparse.ArgumentParser, flag: str, value: str, names: tuple[str, ...]) -> tuple[str, ...]:
    """The names of comma-separated `value` in `names`' order; an unknown or no name is refused (exit 2)."""
    picked = tuple(n for n in names if n in value.split(","))
    if set(value.split(",")) - set(names) or not picked:
        parser.error(f"{flag} {value!r}: choose from {', '.join(names)}")
    return picked


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=transfer.REPO / "out" / "transfer_scenes")
    parser.add_argument(
        "--real-root",
        type=Path,
        action="append",
        help="folder of real PartNet-Mobility objects (repeatable; default: ../shared's two folders)",
    )
    parser.add_argument("--device", default="auto")
    transfer.add_render_workers_argument(parser)
    parser.add_argument("--seed", type=int, default=0, help="the objects' and renders' seed")
    parser.add_argument("--seeds", default="0", help="comma-separated training seeds, a run per arm each")
    parser.add_argument(
        "--arms",
        default=",".join(ARMS),
        help=f"which arms to train and evaluate (default: all of {', '.join(ARMS)})",
    )
    parser.add_argument(
        "--eval-sets",
        default=",".join(EVAL_SETS),
        help=f"which evaluation sets each run is evaluated on (default: all of {', '.join(EVAL_SETS)}); all are "
        "rendered",
    )
    parser.add_argument("--fresh", action="store_true", help="redo every step")
    parser.add_argument("--data-only", action="store_true", help="stop after rendering and cutting")
    parser.add_argument(
        "--train",
        action="append",
        default=[],
        metavar="FIELD=VALUE",
        help="a field of transfer.py's Settings over its cpu preset (repeatable), e.g. representation_size=64",
    )
    parser.add_argument(
        "--objects-weights",
        type=Path,
        default=None,
        metavar="RUNS",
        help="objects_then_scenes starts from transfer.py's own-arm runs in this folder (RUNS/own, RUNS/own_seed1, "
        "...: the same seed's) instead of this study's own_objects arm, which it then does not need",
    )
    parser.add_argument(
        "--fine-tune-steps",
        type=int,
        default=None,
        help="objects_then_scenes' steps on the rooms (default: --steps, as every arm)",
    )
    transfer.add_settings_arguments(parser, StudySettings)
    args = parser.parse_args()
    arms = chosen(parser, "--arms", args.arms, ARMS)
    eval_sets = chosen(parser, "--eval-sets", args.eval_sets, EVAL_SETS)
    seeds = [int(t) for t in args.seeds.split(",")]
    if (args.objects_weights is not None or args.fine_tune_steps is not None) and not any(
        a in FINE_TUNED for a in arms
    ):
        parser.error(
            f"--objects-weights and --fine-tune-steps are read by {', '.join(FINE_TUNED)} only, not in --arms"
        )
    given = {}  # seed: the checkpoint --objects-weights gives a fine-tuned arm to start from
    if args.objects_weights is not None:
        for k in seeds:
            given[k] = args.objects_weights.resolve() / transfer.run_name("own", k) / "checkpoint.pt"
            if not given[k].is_file():
                parser.error(
                    f"--objects-weights: seed {k}'s start {given[k]} is not there (transfer.py's own arm)"
                )
    for arm in arms:
        if arm in FINE_TUNED and args.objects_weights is None and FINE_TUNED[arm][1] not in arms:
            parser.error(
                f"--arms: {arm} starts from {FINE_TUNED[arm][1]}, which must be trained too (or give --objects-weights)"
            )
    s = dataclasses.replace(StudySettings(), **transfer.settings_overrides(args, StudySettings))
    train_overrides: dict[str, Any] = {}
    fields = {f.name: f for f in dataclasses.fields(transfer.Settings)}
    for item in args.train:
        key, sep, value = item.partition("=")
        if not sep or key not in fields:
            parser.error(f"--train {item!r}: expected FIELD=VALUE with FIELD one of {', '.join(fields)}")
        train_overrides[key] = transfer.SETTING_TYPES[fields[key].type](value)
    instead = {"size": "--size", "steps": "--steps", "own_test_images": "--eval-images"}  # the study's own options
    if error := transfer.refused_data_fields(train_overrides, "--train", instead):
        parser.error(error)
    ts = dataclasses.replace(
        transfer.PRESETS["cpu"], **{"size": s.size, "steps": s.steps, "train_minutes": None, **train_overrides}
    )
    if args.fine_tune_steps is not None and args.fine_tune_steps < ts.stages:
        parser.error(f"--fine-tune-steps {args.fine_tune_steps}: must be at least the stages ({ts.stages})")
    out = args.out.resolve()
    if args.fresh and out.exists():
        shutil.rmtree(out)
    out.mkdir(parents=True, exist_ok=True)
    say(f"study settings: {dataclasses.asdict(s)}")
    say(f"training settings (transfer.py cpu preset, fixed steps): {dataclasses.asdict(ts)}")
    say(f"device {args.device}, {os.cpu_count()} CPUs, seed {args.seed}")
    timings: dict[str, float] = {}

    # 1-3: objects, manifests, renders
    tic = time.perf_counter()
    real_root = transfer.link_real_objects(
        [Path(r) for r in (args.real_root or transfer.REAL_ROOTS)], None, out / "real_objects"
    )
    own_root = out / "own_objects"
    try:
        transfer.make_own_objects(own_root, s.own_count, args.seed)
    except ValueError as error:  # a kept --out of other objects
        parser.error(str(error))
    own_manifest = transfer.relabel("own", own_root, out)
    real_manifest = all_test(transfer.relabel("real", real_root, out), out / "manifest_real_all_test.json")
    seed = args.seed

    def render(name: str, root: Path, manifest: Path, *flags) -> Path:
        return transfer.render_data(name, root, manifest, out, *flags, workers=args.render_workers)

    rendered = {
        "own_scenes": render(
            "own_scenes", own_root, own_manifest, *scene_flags(s, s.own_scenes, "none", seed, own=True)
        ),
        "own_scenes_full": render(
            "own_scenes_full", own_root, own_manifest, *scene_flags(s, s.own_scenes, "full", seed, own=True)
        ),
        "own_objects": render(
            "own_objects_all",
            own_root,
            own_manifest,
            *object_flags(s, s.own_object_views, s.own_object_states, s.own_object_backgrounds, seed),
        ),
    }
    evals = {
        "real_scenes": render(
            "real_scenes", real_root, real_manifest, *scene_flags(s, s.real_scenes, "none", seed, own=False)
        ),
        "real_objects": render(
            "real_objects",
            real_root,
            real_manifest,
            *object_flags(s, s.real_object_views, s.real_object_states, s.real_object_backgrounds, seed),
        ),
    }
    timings["render_s"] = time.perf_counter() - tic
    tic = time.perf_counter()
    look_seed = seed + transfer.LOOK_SEED_OFFSET
    evals["real_scenes_unseen_look"] = transfer.unseen_look(
        evals["real_scenes"], out / "data_real_scenes_unseen_look", look_seed
    )
    evals = {k: evals[k] for k in EVAL_SETS}
    transfer.look_preview(evals["real_scenes"], evals["real_scenes_unseen_look"], out / "unseen_look_preview.png")
    timings["unseen_look_s"] = time.perf_counter() - tic

    # 5: the same number of training images for every arm
    n_train = min(len(train_images(d)) for d in rendered.values())
    if n_train == 0:
        raise RuntimeError(
            f"an arm has no train images: { ({k: len(train_images(d)) for k, d in rendered.items()}) }"
        )
    data = {}
    for arm, src in rendered.items():
        data[arm] = (
            src if len(train_images(src)) == n_train else cut_train(src, out / f"data_{arm}_cut", n_train, seed)
        )
    counts = {k: transfer.split_counts(v) for k, v in {**data, **evals}.items()}
    for k, c in counts.items():
        say(f"{k}: " + ", ".join(f"{sp} {v['images']} images / {v['parts']} parts" for sp, v in c.items()))
    if args.data_only:
        return 0

    # 5-6: train, evaluate (per seed; a fine-tuned arm after the arm it starts from)
    runs = {(arm, k): out / "runs" / transfer.run_name(arm, k) for k in seeds for arm in arms}
    starts = {  # (arm, seed): the checkpoint a fine-tuned arm starts from
        (arm, k): given.get(k) or runs[(FINE_TUNED[arm][1], k)] / "checkpoint.pt"
        for arm, k in runs
        if arm in FINE_TUNED
    }
    for (arm, k), run in runs.items():
        train_data = FINE_TUNED.get(arm, (arm, None))[0]
        config = transfer.train_config(data[train_data], run, ts, args.device, k)
        if (arm, k) in starts:
            steps = args.fine_tune_steps or ts.steps
            config = dataclasses.replace(config, pretrained=str(starts[(arm, k)]), steps=steps)
        timings[f"train_{run.name}_s"] = transfer.train_one(run.name, config)
    by_seed: dict[int, dict[str, dict[str, Any]]] = {k: {} for k in seeds}
    # the training settings' test-time reading (the flip, the pose refinement, the axis snap), not the checkpoint's:
    # `--train test_flip=False` on a kept run reads it without the flip
    test_time = transfer.test_time_motion(ts)
    tic = time.perf_counter()
    for (arm, k), run in runs.items():
        by_seed[k][arm] = {}
        train_data = FINE_TUNED.get(arm, (arm, None))[0]
        for name in eval_sets:
            eval_data = evals[name]
            say(f"[{run.name}] evaluating on {name}")
            by_seed[k][arm][name] = transfer.evaluate_model(
                run, data[train_data], eval_data, args.device, k, s.eval_images, test_time=test_time
            )
    timings["evaluate_s"] = time.perf_counter() - tic
    evaluations = by_seed[seeds[0]]

    results = {
        "study_settings": dataclasses.asdict(s),
        "settings": dataclasses.asdict(ts),
        "device": args.device,
        "seed": seed,
        "seeds": seeds,
        "test_time": test_time,
        "train_sets": list(arms),
        "train_images": n_train,
        "unseen_look": {
            "seed": look_seed,
            "hue_deg": transfer.HUE_DEG,
            "camera": dataclasses.asdict(transfer.unseen_camera()),
        },
        "counts": counts,
        # each evaluation set's test annotations: two studies of the same sets compare byte for byte
        "eval_sha256": {k: transfer.file_sha256(transfer.annotation_path(v, "test")) for k, v in evals.items()},
        "parts_per_train_image": {arm: parts_per_image(data[arm], "train") for arm in data},
        "evaluations": evaluations,  # the first seed's
        "by_seed": {str(k): v for k, v in by_seed.items()},
        "timings": timings,
        "resumed_from": transfer.resumed_steps(runs.values()),
        "fine_tuned_from": {transfer.run_name(arm, k): str(path) for (arm, k), path in starts.items()},
    }
    (out / "results.json").write_text(json.dumps(results, indent=2))
    models = transfer.table(results, methods=("OpdRcnn-O",), evaluated_on="all splits")
    full = transfer.table(results, evaluated_on="all splits")
    look = ", ".join(f"{k} {v}" for k, v in results["unseen_look"]["camera"].items())
    text = "\n".join([
        f"Each arm: {n_train} training images, {ts.steps} steps of batch {ts.batch_size} "
        f"(transfer.py's cpu preset otherwise); objects_then_scenes starts from "
        + (f"transfer.py's own-arm weights in {args.objects_weights}" if args.objects_weights else "own_objects' weights")
        + f" (OPDMulti's recipe){f', {args.fine_tune_steps} steps' if args.fine_tune_steps else ''}. Seeds {', '.join(map(str, seeds))}. Evaluated on every image of each set: no arm saw a real object. Read at test time with {', '.join(f'{k} {v}' for k, v in test_time.items())}.",
        f"Unseen look: hue rotated by U(-{transfer.HUE_DEG:g}, {transfer.HUE_DEG:g}) degrees, then camera effects from seed "
        f"{look_seed}: {look}.",
        "",
        "The models:",
        "",
        models,
        "",
        "With MostFreq and RandMot (OPD's baselines on each model's detections):",
        "",
        full,
    ])  # fmt: skip
    (out / "transfer_scenes.md").write_text(text + "\n")
    transfer.learning_curve({run.name: run for run in runs.values()}, out / "learning_curve.png")
    say(text)
    say(f"timings (s): {json.dumps({k: round(v) for k, v in timings.items()})}")
    say(f"wrote {out / 'transfer_scenes.md'}, {out / 'results.json'}, {out / 'learning_curve.png'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
