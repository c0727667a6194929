"""Does opdsynth's data generalize? Train OpdRcnn-O (RGBD) on real objects, on opdsynth's own objects and on
both; evaluate each on the test split of the real objects (objects none of them saw) and of the own objects.
Not a test.

    python benchmarks/transfer.py                      # reduced CPU settings (make bench-transfer)
    python benchmarks/transfer.py --preset paper --device cuda

Steps, each reused when its output is complete (rerun after a crash, or `--fresh` to redo all; a training run
stopped part way goes on from its last checkpoint, `results.json`'s `resumed_from` says which and from where):
 1. objects: symlinks to the real PartNet-Mobility folders (`--real-root`, repeatable) and `--own-count`
    objects of opdsynth's own (`opdsynth make-objects`);
 2. `opdsynth relabel-parts` per set (each its own object-level split) and `opdsynth render`: whatever
    renders is used, failures are reported;
 3. training sets real, own and both (both: the two datasets' train and valid splits side by side, files
    linked); `opdsynth.learn.train.train` on each, with a learning curve on its own valid split;
 4. each model on the real test split, on the same images in a look no training set has (`unseen_look`: a hue
    rotation and camera effects wider than `--randomize full`'s; labels and depth unchanged) and on the own test
    split, with MostFreq (statistics of that model's training split) and RandMot on the model's own detections;
 5. `transfer.md` (the table), `results.json`, `learning_curve.png` (matplotlib; `--curve-format svg|pdf`,
    `--curve-only` redraws it from the runs), and `opdsynth predict` of one real test image with each
    checkpoint.
"""

from __future__ import annotations

import argparse
import csv
import dataclasses
import json
import os
import shutil
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

REPO = Path(__file__).resolve().parents[1]
METRICS = ("PDet", "PDet+M", "PDet+MA", "PDet+MAO", "MDet", "MDet+MA", "MDet+MAO")
HEADERS = ("PDet", "+M", "+MA", "+MAO", "MDet", "+MA", "+MAO")
TRAIN_SETS = ("real", "own", "both")
sys.path.insert(0, str(REPO))
from opdsynth.dataset.reader import annotation_path, load_model_attributes, load_report, read_annotations  # noqa: E402
from opdsynth.learn.presets import TRAIN_PRESETS  # noqa: E402  (torch-free)

_CPU = TRAIN_PRESETS["cpu"]


@dataclass(frozen=True)
class Settings:
    # rendering
    size: int = 128
    real_views: int = 4
    real_random_states: int = 2
    real_backgrounds: int = 2
    own_count: int = 300
    own_views: int = 2
    own_random_states: int = 1
    own_backgrounds: int = 1
    randomize: str = (
        "none"  # opdsynth render --randomize of the own set (the real set stays plain): none|light|full
    )
    # training: `opdsynth train --preset cpu`'s values (opdsynth/learn/presets.py), the one source of both
    model: str = "opdrcnn-o"
    backbone: str = _CPU["backbone"]
    pretrained: str = _CPU["pretrained"]
    trainable_layers: int | None = _CPU.get("trainable_layers")  # None: 3 with pretrained weights, else 5
    axis_loss: str = _CPU.get("axis_loss", "signed")
    mirror_extrinsic: bool = _CPU.get("mirror_extrinsic", False)
    extrinsic_weight: float = _CPU.get("extrinsic_weight", 15.0)
    extrinsic_beta: float = _CPU.get("extrinsic_beta", 1.0)
    extrinsic_in_stage1: bool = _CPU.get("extrinsic_in_stage1", False)
    extrinsic_rotation: str = _CPU.get("extrinsic_rotation", "free")
    extrinsic_norm: str = _CPU.get("extrinsic_norm", "batch")
    extrinsic_level: str = _CPU.get("extrinsic_level", "p2")
    optimizer: str = _CPU["optimizer"]
    stages: int = _CPU["stages"]
    steps: int = _CPU["steps"]
    batch_size: int = _CPU["batch_size"]
    lr: float = _CPU["lr"]
    warmup_steps: int = _CPU["warmup_steps"]
    grad_clip: float | None = _CPU["grad_clip"]
    representation_size: int = _CPU["representation_size"]
    box_batch_size_per_image: int = _CPU["box_batch_size_per_image"]
    mask_head_channels: tuple[int, ...] = _CPU["mask_head_channels"]
    fpn_channels: int = _CPU["fpn_channels"]
    input_scale: float = _CPU.get("input_scale", 1.0)  # images enlarged inside the model (TrainConfig's)
    near_miss_fraction: float = _CPU.get("near_miss_fraction", 0.0)  # negatives from near misses (TrainConfig's)
    nms_iou: float = _CPU.get("nms_iou", 0.5)  # the test-time NMS IoU (TrainConfig's)
    # OpdRcnn-O's test-time motion: the pose refined by the depth, axes snapped (TrainConfig's; not read in
    # training: runs that differ only in them are the same runs, predicted with these)
    pose_refine: str = _CPU.get("pose_refine", "none")
    axis_snap: bool = _CPU.get("axis_snap", False)
    test_flip: bool = _CPU.get("test_flip", False)  # the mirror reading fused at test time (TrainConfig's)
    select_images: int = _CPU["select_images"]
    select_max: int = _CPU["select_max"]
    select_every: int = _CPU["select_every"]
    train_minutes: float | None = 30.0  # per training set: stop there (the table says how many steps ran)
    own_test_images: int | None = None  # a seeded subset of the own objects' test split; None: all


PRESETS = {
    # a 2-core CPU: `opdsynth train --preset cpu`'s training (ImageNet MobileNetV2, narrow FPN and heads, AdamW
    # 3e-4, 4,000 steps in two stages), 128 px renders, at most 30 minutes of training per set. Its trials:
    # docs/benchmarks/learning_cpu.md; the ResNet-18 recipe before it: docs/benchmarks/index.md.
    "cpu": Settings(),
    # the paper's model and renders (ResNet-50, 256 px, two stages, 5 views x 3 random states x 4
    # backgrounds); meant for a GPU (--device cuda)
    "paper": Settings(
        size=256,
        real_views=5,
        real_random_states=3,
        real_backgrounds=4,
        own_views=5,
        own_random_states=3,
        own_backgrounds=4,
        backbone="resnet50",
        pretrained="none",
        trainable_layers=None,
        optimizer="sgd",
        stages=2,
        steps=20000,
        batch_size=8,
        lr=0.01,
        warmup_steps=500,
        representation_size=1024,
        box_batch_size_per_image=256,
        mask_head_channels=(256, 256, 256, 256),
        fpn_channels=256,
        select_images=200,
        select_max=10,
        select_every=500,
        train_minutes=None,
        own_test_images=None,
    ),
}


def say(text: str) -> None:
    print(text, flush=True)


def opdsynth(*args: Any) -> int:
    """Run the opdsynth CLI; its output streams through."""
    cmd = [sys.executable, "-m", "opdsynth_cli.main", *[str(a) for a in args]]
    say("$ opdsynth " + " ".join(str(a) for a in args))
    return subprocess.run(cmd, cwd=REPO, check=False).returncode


# ------------------------------------------------------------------------------------------------ data
def link_real_objects(roots: list[Path], ids: set[int] | None, out: Path) -> Path:
    out.mkdir(parents=True, exist_ok=True)
    for root in roots:
        if not root.is_dir():
            raise FileNotFoundError(f"real object folder not found: {root}")
        for folder in sorted(p for p in root.iterdir() if (p / "mobility.urdf").is_file()):
            if ids is not None and int(folder.name) not in ids:
                continue
            link = out / folder.name
            if not link.exists():
                link.symlink_to(folder.resolve(), target_is_directory=True)
    return out


def make_own_objects(own_root: Path, count: int, seed: int) -> Path:
    """`own_root` holding `count` of opdsynth's own objects made from `seed` (`opdsynth make-objects`); a kept
    folder is reused when it was made with both, and refused (ValueError) when not: the study would otherwise read
    other objects than its flags say."""
    truth = own_root / "generated_truth.json"
    if truth.is_file():
        made = json.loads(truth.read_text())
        found = (len(made.get("objects", [])), made.get("seed"))
        if found != (count, seed):
            raise ValueError(
                f"{own_root} holds {found[0]} own objects of seed {found[1]}, asked for {count} of seed {seed} "
                "(--own-count, --seed): give --fresh or another --out"
            )
        return own_root
    if opdsynth("make-objects", "--count", count, "--seed", seed, "--out", own_root) != 0:
        raise RuntimeError("make-objects failed")
    return own_root


def relabel(name: str, root: Path, out: Path) -> Path:
    """`out/manifest_<name>.json` of the objects under `root` (their object-level split); reused when there."""
    manifest = out / f"manifest_{name}.json"
    if not manifest.is_file() and opdsynth("relabel-parts", "--data-root", root, "--out", manifest) != 0:
        raise RuntimeError(f"relabel-parts failed for {root}")
    return manifest


def render_set(
    name: str,
    root: Path,
    out: Path,
    s: Settings,
    views: int,
    states: int,
    bgs: int,
    workers: int | None = None,
    seed: int = 0,
) -> Path:
    return render_data(
        name, root, relabel(name, root, out), out,
        "--size", s.size, "--views", views, "--random-states", states, "--backgrounds-per-image", bgs,
        "--randomize", s.randomize if name == "own" else "none", "--seed", seed, workers=workers,
    )  # fmt: skip


RENDER_WAIT_S = 6 * 3600  # a study started beside another on the same data waits for its render, then checks it


def render_data(name: str, root: Path, manifest: Path, out: Path, *flags: Any, workers: int | None = None) -> Path:
    """`opdsynth render` of every object of `manifest` into `out/data_<name>` with `flags` (objects or scenes) and
    `workers` renderer processes (None: the CLI's default, one per core; the bytes do not depend on it); prints
    what rendered and what failed."""
    data = out / f"data_{name}"
    more = () if workers is None else ("--workers", workers)
    rc = opdsynth(
        "render", "--data-root", root, "--manifest", manifest, "--objects", "all", "--out", data, *flags, *more,
        "--wait", RENDER_WAIT_S,
    )  # fmt: skip
    try:
        r = load_report(data)
    except FileNotFoundError:
        raise RuntimeError(f"render of {name} wrote no report (exit code {rc})") from None
    failed = r.get("failures", [])
    say(
        f"{name}: {r.get('images_per_split')} images; {len(failed)} objects failed"
        + (f" (exit {rc})" if rc else "")
    )
    for f in failed:
        say(f"  failed {f.get('model_id')}: {str(f.get('error'))[:160]}")
    return data


def _link(src: Path, dst: Path) -> None:
    if not dst.exists():
        dst.symlink_to(src.resolve())


def compose(
    sources: list[Path], out: Path, splits=("train", "valid", "test"), keep: dict[str, set[str]] | None = None
) -> Path:
    """One dataset of several: their splits side by side (image files linked, ids renumbered); `keep` maps a
    split to the file names it keeps (a split it does not name keeps all)."""
    (out / "annotations").mkdir(parents=True, exist_ok=True)
    (out / "depth").mkdir(exist_ok=True)
    attrs: dict[str, Any] = {}
    for src in sources:
        attrs.update(load_model_attributes(src))
    (out / "urdf-attr.json").write_text(json.dumps(attrs))
    for split in splits:
        (out / split).mkdir(exist_ok=True)
        images, top = [], None
        for src in sources:
            path = annotation_path(src, split)
            if not path.is_file():
                continue
            coco = read_annotations(path)
            top = top or {k: v for k, v in coco.items() if k not in ("images", "annotations")}
            by_image: dict[int, list] = {}
            for a in coco["annotations"]:
                by_image.setdefault(a["image_id"], []).append(a)
            for image in coco["images"]:
                if keep is not None and split in keep and image["file_name"] not in keep[split]:
                    continue
                _link(src / split / image["file_name"], out / split / image["file_name"])
                if "depth_file_name" in image:
                    _link(src / "depth" / image["depth_file_name"], out / "depth" / image["depth_file_name"])
                images.append((image, by_image.get(image["id"], [])))
        images.sort(key=lambda t: t[0]["file_name"])
        coco_images, coco_anns = [], []
        for new_id, (image, anns) in enumerate(images, start=1):
            coco_images.append(dict(image, id=new_id))
            coco_anns += [dict(a, image_id=new_id, id=len(coco_anns) + k + 1) for k, a in enumerate(anns)]
        if top is not None:
            (out / "annotations" / f"MotionNet_{split}.json").write_text(
                json.dumps({**top, "images": coco_images, "annotations": coco_anns})
            )
    return out


def split_counts(data: Path) -> dict[str, dict[str, int]]:
    out = {}
    for split in ("train", "valid", "test"):
        path = annotation_path(data, split)
        coco = read_annotations(path) if path.is_file() else {"images": [], "annotations": []}
        models = {int(i["file_name"].split("-")[0]) for i in coco["images"]}
        out[split] = {"objects": len(models), "images": len(coco["images"]), "parts": len(coco["annotations"])}
    return out


def image_size(data: Path, split: str = "train") -> int:
    """The side (px) of the square images of `data`'s `split`, as rendered; a ValueError names a set with none,
    or with images of other sizes or not square."""
    path = annotation_path(data, split)
    images = read_annotations(path)["images"] if path.is_file() else []
    sizes = {(int(i["width"]), int(i["height"])) for i in images}
    if len(sizes) != 1 or len({*next(iter(sizes))}) != 1:
        raise ValueError(f"{data}: its {split} split has images of sizes {sorted(sizes)}; need one square size")
    return next(iter(sizes))[0]


# raw motion: the predictions as the model writes them, of the image alone (the readouts' input)
RAW_MOTION = {"pose_refine": "none", "axis_snap": False, "test_flip": False}


def test_time_motion(s: Settings) -> dict[str, Any]:
    """The settings' test-time reading as TrainConfig and `split_predictions` take it: the flip, and OpdRcnn-O's
    pose refinement and axis snapping (none for OpdRcnn-C, which predicts no pose)."""
    if s.model != "opdrcnn-o":
        return dict(RAW_MOTION, test_flip=s.test_flip)
    return {"pose_refine": s.pose_refine, "axis_snap": s.axis_snap, "test_flip": s.test_flip}


# -------------------------------------------------------------------------------------------- training
def train_config(data: Path, run: Path, s: Settings, device: str, seed: int):
    from opdsynth.learn.train import TrainConfig

    return TrainConfig(
        data_dir=data,
        out_dir=run,
        model=s.model,
        input="rgbd",
        backbone=s.backbone,
        pretrained=s.pretrained,
        trainable_layers=s.trainable_layers,
        axis_loss=s.axis_loss,
        mirror_extrinsic=s.mirror_extrinsic,
        extrinsic_weight=s.extrinsic_weight,
        extrinsic_beta=s.extrinsic_beta,
        extrinsic_in_stage1=s.extrinsic_in_stage1,
        extrinsic_rotation=s.extrinsic_rotation,
        extrinsic_norm=s.extrinsic_norm,
        extrinsic_level=s.extrinsic_level,
        steps=s.steps,
        stages=s.stages,
        batch_size=s.batch_size,
        lr=s.lr,
        optimizer=s.optimizer,
        warmup_steps=s.warmup_steps,
        grad_clip=s.grad_clip,
        representation_size=s.representation_size,
        box_batch_size_per_image=s.box_batch_size_per_image,
        mask_head_channels=s.mask_head_channels,
        fpn_channels=s.fpn_channels,
        input_scale=s.input_scale,
        near_miss_fraction=s.near_miss_fraction,
        nms_iou=s.nms_iou,
        **test_time_motion(s),
        select_images=s.select_images,
        select_max=s.select_max,
        select_every=s.select_every,
        valid_curve=True,
        device=device,
        seed=seed,
        checkpoint_every=max(100, s.steps // 4),
        max_seconds=None if s.train_minutes is None else 60.0 * s.train_minutes,
        stats_max_images=200,
    )


TRAINED = "trained.json"  # written in a run directory once train() returned: the run is final
TRAIN_DATA = "train_data.json"  # written in a run directory before it trains: the data it trains on


def file_sha256(path: Path) -> str | None:
    """The sha256 of a file (the weights check's reader), None when there is no such file."""
    from opdsynth.learn.model.weights import sha256_of

    return sha256_of(path) if Path(path).is_file() else None


def data_fingerprint(data: Path) -> dict[str, str | None]:
    """The sha256 of `data`'s train and valid annotation files, what a run trains and selects on (each image's
    look is recorded in them: another `--randomize`, other objects or views are another fingerprint)."""
    return {split: file_sha256(annotation_path(data, split)) for split in ("train", "valid")}


# TrainConfig fields that do not change what a run trains: `resume` (a resumed run is the same run) and the
# test-time motion settings (the checkpoint records them; `evaluate_model` predicts with the benchmark's)
NOT_TRAINING = ("resume", "pose_refine", "axis_snap", "test_flip")
# Settings fields that this script's renders and own-set evaluation read, and training does not: a script that
# trains on data it is given (recipe_trial.py, transfer_scenes.py) refuses them (`refused_data_fields`)
DATA_FIELDS = (
    "size", "real_views", "real_random_states", "real_backgrounds", "own_count", "own_views", "own_random_states",
    "own_backgrounds", "randomize", "own_test_images",
)  # fmt: skip


def refused_data_fields(keys, flag: str, instead: dict[str, str]) -> str | None:
    """The error of `flag` FIELD=VALUE items whose FIELD is in `DATA_FIELDS` (a script that does not render or
    evaluate the own set does not read them) or in `instead` (the script's own option for it); None: all read."""
    bad = [k for k in keys if k in DATA_FIELDS or k in instead]
    if not bad:
        return None
    return "; ".join(
        f"{flag} {k}=...: not read (" + (f"give {instead[k]}" if k in instead else "a field of transfer.py's renders")
        + ")"
        for k in bad
    )  # fmt: skip


def _same_run(ckpt: dict[str, Any], config) -> bool:
    """Whether a checkpoint was written by a run of `config` (`NOT_TRAINING` aside). A
    field the checkpoint's config lacks (added to TrainConfig after that run) matches when `config` has its
    default: the run then trained as that default does."""
    from opdsynth.learn.train import TrainConfig, _config_dict

    defaults = _config_dict(TrainConfig(data_dir=Path("."), out_dir=Path(".")))
    kept = {k: v for k, v in ckpt["config"].items() if k not in NOT_TRAINING}
    now = {k: v for k, v in _config_dict(config).items() if k not in NOT_TRAINING}
    added = {k for k in now if k not in kept}
    if any(now[k] != defaults[k] for k in added):
        return False
    return kept == {k: v for k, v in now.items() if k not in added}


def _run_state(run: Path, config) -> tuple[str, int]:
    """('complete' | 'partial' | 'none', the checkpoint's step): complete once train() returned for this config
    and data (`trained.json`; a run of an older version, without it, when its checkpoint has every step); partial
    when a checkpoint of this config and data is there but the run was stopped (killed, crashed, the machine gone):
    it resumes from that checkpoint; none when there is no checkpoint, or one of other settings or other data
    (`train_data.json`)."""
    from opdsynth.learn.model.opdrcnn import read_checkpoint

    path = run / "checkpoint.pt"
    if not path.is_file():
        return "none", 0
    ckpt = read_checkpoint(path, mmap=True)  # its config and step only
    if not _same_run(ckpt, config):
        return "none", 0
    mark = run / TRAIN_DATA  # a run of a version before it: its data is taken to be the same
    if mark.is_file() and json.loads(mark.read_text()) != data_fingerprint(Path(config.data_dir)):
        return "none", 0
    step = int(ckpt["step"])
    return ("complete" if (run / TRAINED).is_file() or step >= config.steps else "partial"), step


def resumed_steps(runs) -> dict[str, int]:
    """The runs that were stopped part way and resumed, each with the step it resumed from (trained.json)."""
    out = {}
    for run in runs:
        marker = Path(run) / TRAINED
        if marker.is_file() and (step := json.loads(marker.read_text()).get("resumed_from")) is not None:
            out[Path(run).name] = step
    return out


def train_one(name: str, config) -> float:
    """Train `config` into its run directory: nothing when that run is complete, from its last checkpoint when it
    was stopped part way (`resumed_from` in trained.json; the steps after it draw their batches from the resumed
    step's seed, as `opdsynth train --resume` does, so the run is not bit-identical to one never stopped). The
    time limit (`train_minutes`) counts from the start of this process. Returns this process's seconds."""
    from opdsynth.learn.train import TrainProgress, TrainStatus, ValidationDone, train

    run_dir = Path(config.out_dir)
    state, step = _run_state(run_dir, config)
    if state == "complete":
        say(f"[{name}] trained already: {config.out_dir}")
        return 0.0
    if state == "none":  # a run of other settings or data may be there (or a copy of one, to branch from): its
        # marker is not this run's; without a resume of the caller's this run replaces it from step 0
        stale = (TRAINED,) if config.resume is not None else (TRAINED, "checkpoint.pt", "stage1_best.pt")
        for stale_file in stale:
            (run_dir / stale_file).unlink(missing_ok=True)
    run_dir.mkdir(parents=True, exist_ok=True)
    (run_dir / TRAIN_DATA).write_text(json.dumps(data_fingerprint(Path(config.data_dir))) + "\n")
    resumed_from = None
    if state == "partial":
        resumed_from = step
        config = dataclasses.replace(config, resume=run_dir / "checkpoint.pt")
        say(f"[{name}] resuming from its checkpoint at step {step} of {config.steps}")
    tic = time.perf_counter()
    last = [0.0]
    start = [None]  # the step this process started from (a resume, a branch's copy): the ETA counts from it

    def report(e) -> None:
        if isinstance(e, TrainStatus):
            say(f"[{name}] {e.message}")
        elif isinstance(e, ValidationDone):
            say(
                f"[{name}] valid after step {e.step}: PDet {e.metrics['PDet'] or 0:.1f} ({e.images} images, {e.seconds:.0f} s)"
            )
        elif isinstance(e, TrainProgress):
            now = time.perf_counter()
            if start[0] is None:
                start[0] = e.step - 1
            if e.step == start[0] + 1 or e.step == e.total_steps or e.step % 50 == 0 or now - last[0] > 30:
                last[0] = now
                eta = (now - tic) / max(1, e.step - start[0]) * (e.total_steps - e.step)
                say(
                    f"[{name}] step {e.step}/{e.total_steps} loss {e.losses['loss']:.3f} "
                    f"{e.seconds_per_step:.2f} s/step elapsed {now - tic:.0f} s ETA {eta:.0f} s"
                )

    result = train(config, progress=report)
    seconds = time.perf_counter() - tic
    marker = {"steps": result.steps, "seconds_this_process": seconds, "resumed_from": resumed_from}
    (run_dir / TRAINED).write_text(json.dumps(marker) + "\n")
    return seconds


# ------------------------------------------------------------------------------------------ evaluation
def evaluate_model(
    run: Path,
    train_data: Path,
    eval_data: Path,
    device: str,
    seed: int,
    max_images: int | None = None,
    test_time: dict[str, Any] | None = None,
) -> dict[str, Any]:
    """The model, MostFreq and RandMot (both on the model's detections) on the test split of eval_data (all of
    it, or a seeded subset of `max_images`); `test_time` as `split_predictions` takes it."""
    from opdsynth.learn.evaluation.baselines import run_baseline
    from opdsynth.learn.evaluation.evaluator import EvalConfig, evaluate_predictions
    from opdsynth.learn.evaluation.ground_truth import GroundTruth

    tested = split_predictions(run, eval_data, device, seed, max_images, test_time)
    if tested is None:
        return {"images": 0}
    preds, gt, seconds, of_images, model_config, step = tested
    train_gt = GroundTruth.from_dir(train_data, "train")
    config = EvalConfig(coco_metrics=False)
    extrinsic = extrinsic_errors(preds, gt)
    rows = {
        model_row_name(model_config.model): evaluate_predictions(gt, preds, config),
        "MostFreq": evaluate_predictions(gt, run_baseline("mostfreq", preds, gt, train_gt), config),
        "RandMot": evaluate_predictions(gt, run_baseline("randmot", preds, gt, None, seed), config),
    }
    return {
        "images": len(gt.image_ids),
        "of_images": of_images,
        "steps_trained": step,
        "predict_seconds": seconds,
        "rows": {k: {m: v[m] for m in METRICS} | {"errors": v["errors"]} for k, v in rows.items()},
        "extrinsic": extrinsic,
    }


def seeded_subset(count: int, max_images: int | None, seed: int) -> list[int] | None:
    """`max_images` of `count` image indices drawn by `seed`, sorted; None (all of them) when there are no more."""
    import numpy as np

    if max_images is None or max_images >= count:
        return None
    rng = np.random.default_rng(seed)
    return sorted(int(i) for i in rng.choice(count, size=max_images, replace=False))


def split_predictions(
    run: Path,
    eval_data: Path,
    device: str,
    seed: int,
    max_images: int | None = None,
    test_time: dict[str, Any] | None = None,
    mirror: bool = False,
):
    """A run's predictions on the test split of eval_data (all of it, or a seeded subset of `max_images`), kept
    beside its checkpoint (`predictions_<eval folder>.json`) and reused while the checkpoint, the images and the
    test-time motion settings are the same: (predictions, the GT of those images, predict seconds, the split's
    image count, the model's config, the checkpoint's step); None when the split has no image. `test_time`:
    `pose_refine`, `axis_snap` and `test_flip` in place of the checkpoint's (`model_from_checkpoint`; None: the
    checkpoint's). With `mirror`, the raw predictions on each image's mirror in the image's frame
    (`predict_dataset(mirror=True)`, the reading the test-time flip fuses), kept as `predictions_<eval
    folder>_mirror.json`; `test_time` must then be raw (`RAW_MOTION`)."""

    from opdsynth.dataset.writer import atomic_write_json
    from opdsynth.learn.data import OpdDataset
    from opdsynth.learn.evaluation.ground_truth import GroundTruth
    from opdsynth.learn.model.opdrcnn import OpdRcnnConfig, model_from_checkpoint, read_checkpoint, resolve_device
    from opdsynth.learn.predict import predict_dataset

    gt = GroundTruth.from_dir(eval_data, "test")
    if not gt.image_ids:
        return None
    dev = resolve_device(device)
    ckpt = read_checkpoint(run, mmap=True)  # the weights are read only when the model predicts
    model_config = OpdRcnnConfig.from_dict(ckpt["model_config"])
    if test_time:
        model_config = dataclasses.replace(model_config, **test_time)
    dataset = OpdDataset(eval_data, "test", model_config.input)
    indices = seeded_subset(len(dataset), max_images, seed)
    if indices is not None:
        gt = gt.subset(dataset.image_ids[i] for i in indices)
    key = predictions_key(run, eval_data, indices)
    raw = model_config.pose_refine == "none" and not model_config.axis_snap and not model_config.test_flip
    if mirror:
        if not raw:
            raise ValueError(f"the mirror reading is read raw; got test-time settings {test_time}")
        key["mirror"] = True
    elif not raw:  # (raw predictions keep their older keys)
        from opdsynth.learn.pose_refine import PoseRefineConfig
        from opdsynth.learn.tta import FlipFuseConfig

        key["test_time"] = {"pose_refine": model_config.pose_refine, "axis_snap": model_config.axis_snap}
        if model_config.pose_refine != "none":  # how it refines: another default is another prediction
            key["test_time"]["refine"] = dataclasses.asdict(PoseRefineConfig())
        if model_config.test_flip:  # and how it fuses
            key["test_time"]["flip"] = dataclasses.asdict(FlipFuseConfig())
    cache = run / f"predictions_{Path(eval_data).name}{'_mirror' if mirror else ''}.json"
    kept = json.loads(cache.read_text()) if cache.is_file() else {}
    if kept.get("key") == key and "predict_seconds" in kept:
        preds, seconds = kept["predictions"], kept["predict_seconds"]
    else:  # the model is built only to predict
        model = model_from_checkpoint(
            ckpt, dev, None, model_config.pose_refine, model_config.axis_snap, model_config.test_flip
        )
        tic = time.perf_counter()
        preds = predict_dataset(model, dataset, dev, indices=indices, mirror=mirror)
        seconds = time.perf_counter() - tic
        atomic_write_json(cache, {"key": key, "predict_seconds": seconds, "predictions": preds})
    return preds, gt, seconds, len(dataset), model_config, int(ckpt["step"])


def predictions_key(run: Path, eval_data: Path, indices: list[int] | None) -> dict[str, Any]:
    """What a run's kept predictions were made from: its checkpoint (size and time), the evaluation set (its path,
    its test annotations' sha256 and, for a redrawn look, its record: `unseen_look.json`) and the images; a kept
    file with another key is predicted again."""
    stat = (Path(run) / "checkpoint.pt").stat()
    look = Path(eval_data) / "unseen_look.json"
    return {
        "checkpoint_size": stat.st_size,
        "checkpoint_mtime_ns": stat.st_mtime_ns,
        "eval_data": str(Path(eval_data).resolve()),
        "test_annotations_sha256": file_sha256(annotation_path(eval_data, "test")),
        "look": json.loads(look.read_text()) if look.is_file() else None,
        "indices": indices,
    }


def camera_angles_deg(rotation) -> tuple[float, float, float]:
    """(azimuth, elevation, roll) in degrees of a camera-to-object rotation, in the renderer's convention
    (`render.plan.sample_view`: azimuth 0 in front, the front facing -x, world z up): the camera's z column is
    the direction from the object to the camera; roll is the turn about the view axis that takes a level camera
    (x axis in the level plane) to this one (0 for every opdsynth render)."""
    import numpy as np

    r = np.asarray(rotation, dtype=np.float64)
    x, y, z = r[:, 0], r[:, 1], r[:, 2]
    elevation = np.degrees(np.arcsin(np.clip(z[2], -1.0, 1.0)))
    azimuth = np.degrees(np.arctan2(-z[1], -z[0]))
    roll = np.degrees(np.arctan2(x[2], y[2]))
    return float(azimuth), float(elevation), float(roll)


def extrinsic_errors(predictions: list[dict[str, Any]], gt) -> dict[str, Any] | None:
    """OpdRcnn-O's predicted camera pose against the GT, over the images with a detection (each detection carries
    its image's `extrinsic`): the rotation angle (of the nearest rotation to the predicted 3x3 block) in degrees,
    how it splits into azimuth, elevation and roll errors (`camera_angles_deg` of that nearest rotation against the
    GT's) and the camera-centre distance in metres, as medians; None for a model without the extrinsic head."""
    import numpy as np

    from opdsynth.dataset.reader import extrinsic_matrix
    from opdsynth.dataset.records import matrix4_from_col_major
    from opdsynth.learn.evaluation.metrics import nearest_rotation, rotation_error_deg

    per_image = {p["image_id"]: p["extrinsic"] for p in predictions if p.get("extrinsic") is not None}
    if not per_image:
        return None
    rotation, angles, centre = [], [], []
    for image_id, e in per_image.items():
        pred = matrix4_from_col_major(e, f"the extrinsic predicted for image {image_id}")
        true = extrinsic_matrix(gt.coco.imgs[image_id])
        rotation.append(rotation_error_deg(pred[:3, :3], true[:3, :3]))
        pairs = zip(
            camera_angles_deg(nearest_rotation(pred[:3, :3])), camera_angles_deg(true[:3, :3]), strict=True
        )
        angles.append([abs((a - b + 180.0) % 360.0 - 180.0) for a, b in pairs])
        centre.append(float(np.linalg.norm(pred[:3, 3] - true[:3, 3])))
    r = np.asarray(rotation)
    azimuth, elevation, roll = np.median(np.asarray(angles), axis=0)
    return {
        "images": len(r),
        "rotation_deg_median": float(np.median(r)),
        "rotation_within_10deg": float(np.mean(r < 10.0)),
        "azimuth_deg_median": float(azimuth),
        "elevation_deg_median": float(elevation),
        "roll_deg_median": float(roll),
        "centre_m_median": float(np.median(centre)),
    }


def model_row_name(model: str) -> str:
    """The results row of the trained model: OpdRcnn-C or OpdRcnn-O (beside the MostFreq and RandMot rows)."""
    return {"opdrcnn-c": "OpdRcnn-C", "opdrcnn-o": "OpdRcnn-O"}[model]


def _fmt(x: float | None) -> str:
    return "-" if x is None else f"{x:.1f}"


def run_name(name: str, seed: int) -> str:
    """A training set's run folder under runs/: the set's name for seed 0 (as before seeds), `NAME_seedK` else."""
    return name if seed == 0 else f"{name}_seed{seed}"


def _spread(values: list[float | None]) -> str:
    """'mean' of one value; 'mean ± sd (min-max)' of several (sample sd); '-' when none is a number."""
    xs = [v for v in values if v is not None]
    if not xs:
        return "-"
    mean = sum(xs) / len(xs)
    if len(xs) == 1:
        return f"{mean:.1f}"
    sd = (sum((x - mean) ** 2 for x in xs) / (len(xs) - 1)) ** 0.5
    return f"{mean:.1f} ± {sd:.1f} ({min(xs):.1f}-{max(xs):.1f})"


def per_seed(results: dict[str, Any]) -> dict[int, dict[str, Any]]:
    """{seed: {train set: {eval set: evaluation}}}: results of `--seeds` (`by_seed`) or of one seed."""
    if "by_seed" in results:
        return {int(k): v for k, v in results["by_seed"].items()}
    return {int(results.get("seed", 0)): results["evaluations"]}


def table(
    results: dict[str, Any], methods: tuple[str, ...] | None = None, evaluated_on: str = "test split"
) -> str:
    """Markdown: a row per training set, evaluation and method (`methods`: only those; None: all); over several
    seeds each cell is the mean ± sample sd (min-max) and steps the seeds' steps."""
    seeds = per_seed(results)
    n = len(seeds)
    lines = [
        f"| trained on (steps{', ' + str(n) + ' seeds' if n > 1 else ''}) | evaluated on ({evaluated_on}) | "
        "method | " + " | ".join(HEADERS) + " | axis err (deg) |",
        "|---|---|---|" + "---:|" * (len(HEADERS) + 1),
    ]
    first = next(iter(seeds.values()))
    for name in results.get("train_sets", TRAIN_SETS):
        for eval_name, ev in first.get(name, {}).items():
            for method in ev.get("rows", {}):
                if methods is not None and method not in methods:
                    continue
                evs = [seeds[k][name][eval_name] for k in seeds if eval_name in seeds[k].get(name, {})]
                rows = [e["rows"][method] for e in evs]
                steps = "/".join(sorted({str(e["steps_trained"]) for e in evs}))
                of = f" of {ev['of_images']}" if ev["of_images"] != ev["images"] else ""
                lines.append(
                    f"| {name} ({steps}) | {eval_name} ({ev['images']}{of} images) | {method} | "
                    + " | ".join(_spread([r[m] for r in rows]) for m in METRICS)
                    + f" | {_spread([r['errors']['axis_deg_mean'] for r in rows])} |"
                )
    return "\n".join(lines)


# ------------------------------------------------------------------------------------- the unseen look
HUE_DEG = 20.0  # the unseen look's hue rotation: uniform in +-HUE_DEG per image
LOOK_SEED_OFFSET = 7919  # the unseen look's seed is --seed + this (renders draw from --seed)


def unseen_camera():
    """Camera-effect ranges no training set used: each range contains and extends `CameraEffects()`'s."""
    from opdsynth.render.camera_effects import CameraEffects

    return CameraEffects(
        exposure_ev_range=(-2.2, 1.8),
        white_balance_range=(-0.3, 0.3),
        tint_range=(-0.12, 0.12),
        gamma_range=(0.65, 1.55),
        contrast_range=(0.7, 1.35),
        vignette_probability=0.8,
        vignette_range=(0.05, 0.5),
        noise_probability=0.7,
        noise_sigma_range=(0.6, 5.0),
        blur_probability=0.7,
        blur_px_range=(0.4, 1.8),
        jpeg_probability=0.8,
        jpeg_quality_range=(25.0, 92.0),
    )


def unseen_look(src: Path, out: Path, seed: int) -> Path:
    """`src` (its test split) with every RGB image redrawn: a hue rotation, then `unseen_camera()`'s effects, each
    drawn per image from `seed`, the scene id (a single object's: its model id) and the image
    name. Annotations and depth are `src`'s (linked)."""
    import cv2
    import numpy as np

    from opdsynth.render.camera_effects import apply_camera_effects, draw_camera_effects
    from opdsynth.render.seeds import object_rng

    done = out / "unseen_look.json"
    cfg = unseen_camera()
    record = {"seed": seed, "hue_deg": HUE_DEG, "camera": dataclasses.asdict(cfg)}
    record["source_test_sha256"] = file_sha256(annotation_path(src, "test"))  # a re-rendered source is redrawn
    record = json.loads(json.dumps(record))
    if done.is_file() and json.loads(done.read_text()) == record:
        return out
    if out.exists():
        shutil.rmtree(out)
    compose([src], out, splits=("test",))
    coco = read_annotations(annotation_path(out, "test"))
    for image in coco["images"]:
        name = image["file_name"]
        scene_id = int(image.get("opdsynth", {}).get("scene_id") or name.split("-")[0])
        dst = out / "test" / name
        rgb = cv2.cvtColor(cv2.imread(str(dst.resolve()), cv2.IMREAD_COLOR), cv2.COLOR_BGR2RGB)
        hue = float(object_rng(seed, scene_id, f"unseen.hue:{name}").uniform(-HUE_DEG, HUE_DEG))
        hsv = cv2.cvtColor(rgb, cv2.COLOR_RGB2HSV_FULL)  # hue over 0-255
        hsv[..., 0] = ((hsv[..., 0].astype(np.int32) + int(round(hue / 360.0 * 256))) % 256).astype(np.uint8)
        rgb = cv2.cvtColor(hsv, cv2.COLOR_HSV2RGB_FULL)
        rgb = apply_camera_effects(rgb, draw_camera_effects(cfg, seed, scene_id, name))
        dst.unlink()  # a link to the plain image: never write through it
        if not cv2.imwrite(str(dst), cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR)):
            raise RuntimeError(f"could not write {dst}")
    done.write_text(json.dumps(record))
    say(f"unseen look: {len(coco['images'])} images of {src.name} redrawn into {out}")
    return out


def look_preview(plain: Path, unseen: Path, out: Path, count: int = 6, scale: int = 2) -> Path | None:
    """`count` test images spread over the unseen set's test split, their plain look (`plain`) above and the unseen
    look below (PNG); None when the test split has no image."""
    from PIL import Image

    names = sorted(p.name for p in (unseen / "test").iterdir()) if (unseen / "test").is_dir() else []
    if not names:
        return None
    pick = names[:: max(1, len(names) // count)][:count]
    first = Image.open(plain / "test" / pick[0])
    w, h = first.width * scale, first.height * scale
    canvas = Image.new("RGB", (w * len(pick), h * 2), "white")
    for k, name in enumerate(pick):
        for row, data in enumerate((plain, unseen)):
            image = Image.open(data / "test" / name).convert("RGB").resize((w, h), Image.NEAREST)
            canvas.paste(image, (k * w, row * h))
    canvas.save(out)
    return out


# ---------------------------------------------------------------------------------------------- figure
COLOURS = {"real": (200, 60, 50), "own": (40, 120, 200), "both": (40, 160, 70)}
# the other arms' (the scenes study's), in their order
ARM_COLOURS = ((40, 120, 200), (200, 60, 50), (40, 160, 70), (150, 90, 190), (230, 140, 30), (90, 90, 90))


def _read_csv(path: Path) -> list[dict[str, str]]:
    if not path.is_file():
        return []
    with path.open() as f:
        return list(csv.DictReader(f))


def run_colours(names: list[str]) -> dict[str, tuple[int, int, int]]:
    """A line colour per run folder name: one hue per training set or arm (`NAME`, `NAME_seedK`), seed 0 in full
    and each later seed lighter (mixed 30% more with white, at most 60%), so that a set's seeds stay one family
    and can be told apart."""
    arms = list(dict.fromkeys(n.split("_seed")[0] for n in names))
    palette = {a: COLOURS.get(a, ARM_COLOURS[i % len(ARM_COLOURS)]) for i, a in enumerate(arms)}
    out = {}
    for n in names:
        arm, _, seed = n.partition("_seed")
        f = min(0.6, 0.3 * (int(seed) if seed.isdigit() else 0))
        out[n] = tuple(int(round(c + (255 - c) * f)) for c in palette[arm])
    return out


def learning_curve(runs: dict[str, Path], out: Path, smooth: int = 25) -> Path:
    """Training loss (a moving mean of `smooth` steps) and valid PDet against step, one line per training set;
    `out`'s suffix picks PNG (1200 x 440 px), SVG or PDF."""
    from opdsynth.inspect.charts import figure, line_chart, save_figure

    losses, pdet = {}, {}
    for name, run in runs.items():
        rows = _read_csv(run / "log.csv")
        values = [float(r["loss"]) for r in rows]
        avg = [
            sum(values[max(0, i - smooth + 1) : i + 1]) / len(values[max(0, i - smooth + 1) : i + 1])
            for i in range(len(values))
        ]
        losses[name] = [(int(r["step"]), a) for r, a in zip(rows, avg, strict=True)]
        pdet[name] = [(int(r["step"]), float(r["PDet"] or 0)) for r in _read_csv(run / "valid.csv")]
    with figure(1200, 440) as fig:
        loss_ax, pdet_ax = fig.subplots(1, 2)
        colours = run_colours(list(runs))
        line_chart(loss_ax, losses, f"training loss (all terms, mean of {smooth} steps)", "step", "loss", colours)
        line_chart(pdet_ax, pdet, "valid PDet (its own valid split, seeded subset)", "step", "PDet (%)", colours)
        pdet_ax.set_ylim(bottom=0)
        return save_figure(fig, out)


# ------------------------------------------------------------------------------------------------ main
def _test_image(data: Path) -> tuple[Path, Path] | None:
    path = annotation_path(data, "test")
    if not path.is_file():
        return None
    coco = read_annotations(path)
    with_parts = {a["image_id"] for a in coco["annotations"]}
    for image in sorted(coco["images"], key=lambda i: ("+bg" not in i["file_name"], i["file_name"])):
        if image["id"] in with_parts:
            return data / "test" / image["file_name"], data / "depth" / image["depth_file_name"]
    return None


REAL_ROOTS = (
    REPO.parent / "shared" / "partnet_mobility_samples",
    REPO.parent / "shared" / "partnet_mobility_more",
)
SETTING_TYPES = {
    "int": int,
    "float": float,
    "str": str,
    "float | None": float,
    "int | None": int,
    "tuple[int, ...]": lambda v: tuple(int(t) for t in v.split(",")),
    "bool": lambda v: {"true": True, "false": False}[v.lower()],
}


def add_render_workers_argument(parser: argparse.ArgumentParser) -> None:
    """--render-workers, of transfer.py and transfer_scenes.py: render_data's `workers`."""
    parser.add_argument(
        "--render-workers",
        type=int,
        default=None,
        help="renderer processes of each render (default: one per core)",
    )


def add_settings_arguments(parser: argparse.ArgumentParser, cls: type) -> None:
    """An option --field-name per field of the dataclass `cls` (default None: the preset's)."""
    for f in dataclasses.fields(cls):
        parser.add_argument(
            "--" + f.name.replace("_", "-"), type=float if f.type == "float" else None, default=None
        )


def settings_overrides(args: argparse.Namespace, cls: type) -> dict[str, Any]:
    """The fields of `cls` given on the command line, converted to their types."""
    overrides = {}
    for f in dataclasses.fields(cls):
        value = getattr(args, f.name)
        if value is not None:
            overrides[f.name] = SETTING_TYPES[f.type](value)
    return overrides


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=REPO / "out" / "transfer")
    parser.add_argument("--preset", choices=sorted(PRESETS), default="cpu")
    parser.add_argument(
        "--real-root",
        type=Path,
        action="append",
        help="folder of real PartNet-Mobility objects (repeatable; default: ../shared's two folders)",
    )
    parser.add_argument("--real-objects", default=None, help="comma-separated ids (default: all)")
    parser.add_argument("--device", default="auto")
    add_render_workers_argument(parser)
    parser.add_argument("--seed", type=int, default=0, help="the objects' and renders' seed")
    parser.add_argument(
        "--seeds", default="0", help="comma-separated training seeds, each a run per training set (default: 0)"
    )
    parser.add_argument("--fresh", action="store_true", help="redo every step")
    parser.add_argument("--data-only", action="store_true", help="stop after rendering and composing")
    parser.add_argument(
        "--train-sets",
        default=",".join(TRAIN_SETS),
        help="which of real,own,both to train and evaluate (default: all)",
    )
    parser.add_argument("--curve-format", choices=("png", "svg", "pdf"), default="png", help="learning curve file")
    parser.add_argument(
        "--curve-only", action="store_true", help="only redraw the learning curve from the runs under --out"
    )
    add_settings_arguments(parser, Settings)
    args = parser.parse_args()
    train_sets = tuple(n for n in TRAIN_SETS if n in args.train_sets.split(","))
    unknown = set(args.train_sets.split(",")) - set(TRAIN_SETS)
    if unknown or not train_sets:
        parser.error(f"--train-sets {args.train_sets!r}: choose from {', '.join(TRAIN_SETS)}")
    overrides = settings_overrides(args, Settings)
    s = dataclasses.replace(PRESETS[args.preset], **overrides)
    out = args.out.resolve()
    curve = out / f"learning_curve.{args.curve_format}"
    if args.curve_only:
        if not (out / "runs").is_dir():
            raise SystemExit(f"--curve-only: no runs under {out / 'runs'}; run the benchmark first")
        say(f"wrote {learning_curve({p.name: p for p in sorted((out / 'runs').iterdir()) if p.is_dir()}, curve)}")
        return 0
    if args.fresh and out.exists():
        shutil.rmtree(out)
    out.mkdir(parents=True, exist_ok=True)
    roots = args.real_root or list(REAL_ROOTS)
    ids = {int(t) for t in args.real_objects.split(",")} if args.real_objects else None
    say(
        f"settings ({args.preset}{', overridden: ' + ', '.join(overrides) if overrides else ''}): {dataclasses.asdict(s)}"
    )
    say(f"device {args.device}, {os.cpu_count()} CPUs, seed {args.seed}")
    timings: dict[str, float] = {}

    tic = time.perf_counter()
    real_root = link_real_objects([Path(r) for r in roots], ids, out / "real_objects")
    own_root = out / "own_objects"
    try:
        make_own_objects(own_root, s.own_count, args.seed)
    except ValueError as error:  # a kept --out of other objects
        parser.error(str(error))
    data = {
        "real": render_set(
            "real",
            real_root,
            out,
            s,
            s.real_views,
            s.real_random_states,
            s.real_backgrounds,
            args.render_workers,
            args.seed,
        ),
        "own": render_set(
            "own",
            own_root,
            out,
            s,
            s.own_views,
            s.own_random_states,
            s.own_backgrounds,
            args.render_workers,
            args.seed,
        ),
    }
    data["both"] = compose([data["real"], data["own"]], out / "data_both")
    look_seed = args.seed + LOOK_SEED_OFFSET
    evals = {  # the evaluation sets: the two test splits and the real one in a look no training set has
        "real": data["real"],
        "real_unseen_look": unseen_look(data["real"], out / "data_real_unseen_look", look_seed),
        "own": data["own"],
    }
    look_preview(evals["real"], evals["real_unseen_look"], out / "unseen_look_preview.png")
    timings["data_s"] = time.perf_counter() - tic
    counts = {k: split_counts(v) for k, v in data.items()}
    for k, c in counts.items():
        say(
            f"{k}: "
            + ", ".join(
                f"{sp} {v['objects']} objects / {v['images']} images / {v['parts']} parts" for sp, v in c.items()
            )
        )

    if args.data_only:
        return 0
    seeds = [int(t) for t in args.seeds.split(",")]
    runs = {(name, k): out / "runs" / run_name(name, k) for name in train_sets for k in seeds}
    for (name, k), run in runs.items():
        timings[f"train_{run.name}_s"] = train_one(run.name, train_config(data[name], run, s, args.device, k))

    by_seed: dict[int, dict[str, dict[str, Any]]] = {k: {} for k in seeds}
    test_time = test_time_motion(s)  # OpdRcnn-O's runs predict with the settings' motion
    tic = time.perf_counter()
    for (name, k), run in runs.items():
        by_seed[k][name] = {}
        for eval_name, eval_data in evals.items():
            say(f"[{run.name}] evaluating on the {eval_name} test split")
            by_seed[k][name][eval_name] = evaluate_model(
                run,
                data[name],
                eval_data,
                args.device,
                k,
                s.own_test_images if eval_name == "own" else None,
                test_time=test_time,
            )
    timings["evaluate_s"] = time.perf_counter() - tic
    evaluations = by_seed[seeds[0]]

    results = {
        "preset": args.preset,
        "settings": dataclasses.asdict(s),
        "device": args.device,
        "train_sets": list(train_sets),
        "seed": seeds[0],
        "seeds": seeds,
        "counts": counts,
        "unseen_look": {"seed": look_seed, "hue_deg": HUE_DEG, "camera": dataclasses.asdict(unseen_camera())},
        "evaluations": evaluations,  # the first seed's (as before seeds)
        "by_seed": {str(k): v for k, v in by_seed.items()},
        "timings": timings,
        "resumed_from": resumed_steps(runs.values()),
    }
    text = table(results)
    (out / "results.json").write_text(json.dumps(results, indent=2))
    (out / "transfer.md").write_text(text + "\n")
    learning_curve({run.name: run for run in runs.values()}, curve)
    sample = _test_image(data["real"])
    if sample is not None:
        for name in train_sets:
            opdsynth(
                "predict",
                sample[0],
                "--depth",
                sample[1],
                "--checkpoint",
                runs[(name, seeds[0])],
                "--out",
                out / f"predict_{name}.png",
                "--score-threshold",
                "0.3",
                "--device",
                args.device,
                # read as the tables are: the settings' test time, not the checkpoint's
                "--pose-refine",
                test_time["pose_refine"],
                "--axis-snap" if test_time["axis_snap"] else "--no-axis-snap",
                "--test-flip" if test_time["test_flip"] else "--no-test-flip",
            )
    say(text)
    say(f"timings (s): {json.dumps({k: round(v) for k, v in timings.items()})}")
    say(f"wrote {out / 'transfer.md'}, {out / 'results.json'}, {curve}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
