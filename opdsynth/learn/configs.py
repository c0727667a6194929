"""What the learn stage's runs take: the configs of training, prediction and evaluation (frozen, torch-free).

The CLI builds its options from these fields (cli/options.py), so they load without torch or pycocotools.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path


@dataclass(frozen=True)
class TrainConfig:
    data_dir: Path
    out_dir: Path
    model: str = "opdrcnn-c"
    input: str = "rgb"
    backbone: str = "resnet50"
    pretrained: str = "none"  # none | coco | imagenet | PATH (never downloaded)
    steps: int = 1000
    batch_size: int = 2
    lr: float = 0.001
    optimizer: str = "sgd"  # sgd (OPD's, with momentum) | adamw (converges in far fewer steps from scratch)
    momentum: float = 0.9
    weight_decay: float = 1e-4
    grad_clip: float | None = None  # max gradient norm; None: no clipping (OPD's default)
    warmup_steps: int = 500
    warmup_factor: float = 0.001
    lr_decay_at: tuple[float, float] = (0.6, 0.8)  # fractions of a stage's steps, x0.1 each
    stages: int = 2  # the paper: detection only, then all losses from the best detection weights; 1: all at once
    motion_weights: tuple[float, float, float] = (1.0, 8.0, 8.0)
    extrinsic_weight: float = 15.0
    extrinsic_beta: float = 1.0  # OpdRcnn-O: smooth L1 beta of the extrinsic loss (OPD's 1; small: nearly L1)
    # OpdRcnn-O: the extrinsic's rotation block as regressed (free, OPD's) or made a rotation (gram_schmidt)
    extrinsic_rotation: str = "free"
    # OpdRcnn-O: the extrinsic head's normalisation, batch (OPD's BatchNorm) or group (GroupNorm, per image)
    extrinsic_norm: str = "batch"
    # OpdRcnn-O: the FPN level the extrinsic head reads, p2 (OPD's, stride 4) to p5 (stride 32)
    extrinsic_level: str = "p2"
    extrinsic_in_stage1: bool = False  # OpdRcnn-O: train the (image-level) extrinsic head in stage 1 too
    axis_loss: str = "signed"  # signed (OPD's smooth L1 to the GT axis) | line (to the nearer of +axis and -axis)
    state_head: bool = False
    device: str = "auto"  # auto: CUDA when available
    amp: bool | None = None  # automatic mixed precision; None: on with CUDA
    seed: int = 0
    resume: Path | None = None
    checkpoint_every: int = 500
    max_seconds: float | None = None  # stop (checkpoint, last validation) after the step that passes it
    select_images: int = 200  # the seeded subset of the valid split that validation evaluates
    select_max: int = 10  # evaluations per run at most
    select_every: int = 100  # steps between two evaluations at least
    valid_curve: bool = False  # also evaluate in stage 2 / a one-stage run (a learning curve; same cap)
    select_window: int = 20  # moving window of the training detection loss (no valid split)
    augment: bool = True
    # OpdRcnn-O: a flipped image keeps its motion targets, its extrinsic mirrored in the object frame too
    # (data.hflip_sample); False: it carries none, as in OPD (half the motion targets at flip probability 0.5)
    mirror_extrinsic: bool = False
    num_workers: int | None = None  # data loader processes; None: automatic (default_num_workers)
    stats_max_images: int = 500
    trainable_layers: int | None = None  # None: 3 with pretrained weights, else 5
    representation_size: int = 1024
    box_batch_size_per_image: int = 256
    # the share of each image's sampled negative RoIs drawn from near misses (box IoU 0.1-0.5 with a part: pieces
    # of parts); 0: torchvision's uniform draw
    near_miss_fraction: float = 0.0
    # the test-time NMS IoU the checkpoint predicts with (OpdRcnnConfig.nms_thresh; OPD's 0.5), also in the
    # validation that picks the best detection weights; a resumed run takes the command's
    nms_iou: float = 0.5
    # OpdRcnn-O's test-time motion settings the checkpoint predicts with (OpdRcnnConfig's; not read in training):
    # the pose refined by the depth (none | depth) and each axis snapped to the nearest object axis
    pose_refine: str = "none"
    axis_snap: bool = False
    # test-time too (OpdRcnnConfig's; not read in training): each image also read mirrored, the readings fused
    test_flip: bool = False
    mask_head_channels: tuple[int, ...] = (256, 256, 256, 256)  # Mask R-CNN's; (128, 128) for CPU work
    fpn_channels: int = 256  # torchvision's; 128 for CPU work
    # RPN anchor sizes in px, one per FPN level: OPD's. Halving them for 128 px renders (parts often under 16 px)
    # did worse on the transfer benchmark's own objects: valid PDet 3.2 against 10.1 after 2,100 steps.
    anchor_sizes: tuple[int, ...] = (16, 32, 64, 128, 192)
    # Images enlarged by this factor inside the model, trained and predicted so (1: the native size, OPD's);
    # predictions come back at the image's size. 2 on the rooms at 256 px (parts often 12-40 px): not told apart
    # in plain real rooms, worse in an unseen look, 3 times a step (docs/benchmarks/learning_cpu.md).
    input_scale: float = 1.0


@dataclass(frozen=True)
class PredictConfig:
    data_dir: Path
    checkpoint: Path
    split: str = "test"
    out: Path | None = None  # the JSON list; None: return only
    device: str = "auto"
    batch_size: int = 4
    num_workers: int | None = None  # image reader processes; None: automatic
    # test-time settings in place of the checkpoint's (None: the checkpoint's): NMS IoU (OpdRcnnConfig.nms_thresh),
    # OpdRcnn-O's pose refined by the depth (none | depth) and axes snapped to object axes (predict.snap_axes)
    nms_iou: float | None = None
    pose_refine: str | None = None
    axis_snap: bool | None = None
    test_flip: bool | None = None  # each image also read mirrored, the two readings fused (tta.py)


@dataclass(frozen=True)
class PredictImageConfig:
    image: Path
    checkpoint: Path
    out: Path  # PNG
    depth: Path | None = None
    device: str = "auto"
    fov_deg: float = 50.0  # vertical field of view for K (cx, cy at the image centre)
    score_threshold: float = 0.5  # parts drawn
    # test-time settings in place of the checkpoint's (None: the checkpoint's), as PredictConfig's
    nms_iou: float | None = None
    pose_refine: str | None = None
    axis_snap: bool | None = None
    test_flip: bool | None = None


@dataclass(frozen=True)
class EvalConfig:
    iou_threshold: float = 0.5
    axis_threshold_deg: float = 10.0
    origin_threshold: float = 0.25  # fraction of the object diagonal
    max_detections: int = 100  # per image and category, as pycocotools' maxDets[-1]
    coco_metrics: bool = True  # also pycocotools bbox/segm AP


@dataclass(frozen=True)
class EvaluateConfig:
    """What `opdsynth evaluate` runs: predictions from a checkpoint or a file (or GT boxes for a
    baseline), optionally with their motion replaced by a baseline."""

    data_dir: Path
    split: str = "test"
    checkpoint: Path | None = None
    predictions: Path | None = None
    baseline: str | None = None  # randmot | mostfreq
    out: Path | None = None
    device: str = "auto"
    seed: int = 0
    batch_size: int = 4
    num_workers: int | None = None  # image reader processes; None: automatic
    # with a checkpoint: test-time settings in place of the checkpoint's (PredictConfig's)
    nms_iou: float | None = None
    pose_refine: str | None = None
    axis_snap: bool | None = None
    test_flip: bool | None = None  # each image also read mirrored, the two readings fused (tta.py)
    metrics: EvalConfig = EvalConfig()
