"""OpdRcnn-C and OpdRcnn-O: torchvision Mask R-CNN with OPD's motion heads.

`build_opdrcnn(OpdRcnnConfig(...))` builds the model with no weights loaded; `load_pretrained` loads a state
dict from a file or the local torchvision cache and never downloads.
"""

from __future__ import annotations

import dataclasses
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch
from torch import nn
from torchvision.models import mobilenet_v2, resnet
from torchvision.models.detection import MaskRCNN
from torchvision.models.detection.anchor_utils import AnchorGenerator
from torchvision.models.detection.backbone_utils import BackboneWithFPN
from torchvision.models.detection.faster_rcnn import FastRCNNPredictor, TwoMLPHead
from torchvision.models.detection.mask_rcnn import MaskRCNNHeads, MaskRCNNPredictor
from torchvision.models.detection.transform import GeneralizedRCNNTransform, resize_boxes
from torchvision.ops.feature_pyramid_network import LastLevelMaxPool
from torchvision.ops.misc import FrozenBatchNorm2d

from opdsynth.dataset.reader import INPUT_CHANNELS, check_input
from opdsynth.learn.model.heads import ExtrinsicHead, MotionHead, MotionRoIHeads
from opdsynth.learn.model.losses import AXIS_LOSSES
from opdsynth.learn.model.weights import CHECKED_IMAGENET, checked_path
from opdsynth.learn.pose_refine import POSE_REFINES

MODELS = ("opdrcnn-c", "opdrcnn-o")
RESNETS = ("resnet18", "resnet34", "resnet50", "resnet101")
BACKBONES = (*RESNETS, "mobilenet_v2")
# MobileNetV2's `features` blocks that end each stride (2, 4, 8, 16, 32) and their widths: the FPN reads the
# outputs of blocks 3, 6, 13 and 17 (strides 4-32; the 1x1 block 18 to 1280 channels is left out, as
# torchvision's detection backbones of MobileNet do). `trainable_layers` k trains the last k stride groups.
MOBILENET_V2_STAGE_ENDS = (1, 3, 6, 13, 17)
MOBILENET_V2_FPN_WIDTHS = (24, 32, 96, 320)
# The statistics torchvision's ImageNet weights were trained with, in 0..255 RGB units (the model's input units).
IMAGENET_MEAN = (123.675, 116.28, 103.53)
IMAGENET_STD = (58.395, 57.12, 57.375)
# OPDSynth's per-channel statistics in RGBD order (configs/motionnet.yaml); the trainer replaces them with
# statistics of the training split.
OPDSYNTH_MEAN = (140.20, 130.66, 121.67, 3082.05)
OPDSYNTH_STD = (54.84, 57.41, 63.31, 630.38)


def _default_stats(values: tuple[float, ...], input: str) -> tuple[float, ...]:
    return {"rgb": values[:3], "depth": values[3:], "rgbd": values}[input]


@dataclass(frozen=True)
class OpdRcnnConfig:
    model: str = "opdrcnn-c"
    input: str = "rgb"
    backbone: str = "resnet50"
    channel_mean: tuple[float, ...] | None = None  # None: OPDSynth's values for the input
    channel_std: tuple[float, ...] | None = None
    num_classes: int = 3
    motion_weights: tuple[float, float, float] = (1.0, 8.0, 8.0)  # type, axis, origin
    extrinsic_weight: float = 15.0
    extrinsic_beta: float = 1.0  # smooth L1 beta of the extrinsic loss (OPD's 1)
    extrinsic_rotation: str = "free"  # free (OPD's 9 regressed numbers) | gram_schmidt: heads.EXTRINSIC_ROTATIONS
    extrinsic_norm: str = "batch"  # the extrinsic head's BatchNorm (OPD's) | group: heads.EXTRINSIC_NORMS
    extrinsic_level: str = "p2"  # the FPN level the extrinsic head reads (OPD's p2): heads.EXTRINSIC_LEVELS
    axis_loss: str = "signed"  # signed (OPD's) | line (sign-agnostic, as the metric): losses.AXIS_LOSSES
    state_head: bool = False
    state_weight: float = 1.0
    frozen_bn: bool = False  # FrozenBatchNorm2d in the backbone (use with pretrained weights)
    trainable_layers: int = 5
    representation_size: int = 1024
    box_batch_size_per_image: int = 256
    # the share of each image's sampled negative RoIs drawn from near misses (heads.NEAR_MISS_IOU: box IoU
    # 0.1-0.5 with a part); 0: torchvision's uniform draw
    near_miss_fraction: float = 0.0
    # Mask R-CNN's mask head: 4 convolutions of 256 channels. On the CPU it is most of a step's cost (it runs on
    # every positive RoI while training and every detection at test time); (128, 128) is about 5x cheaper.
    mask_head_channels: tuple[int, ...] = (256, 256, 256, 256)
    # FPN width (torchvision's 256). Its 3x3 convolutions and the RPN's on the stride-4 level cost more than a
    # ResNet-18 itself at 128 px; 128 halves a CPU step.
    fpn_channels: int = 256
    anchor_sizes: tuple[int, ...] = (16, 32, 64, 128, 192)  # one per FPN level (OPD's sizes)
    # Every image enlarged by this factor inside the model, at training and test time (1: OPD's native size);
    # the predictions come back at the image's own size
    input_scale: float = 1.0
    score_thresh: float = 0.05
    # The box IoU over which a lower-scoring detection of the same category is dropped at test time (OPD's and
    # detectron2's 0.5); `opdsynth predict/evaluate --nms-iou` sets it for one run of a checkpoint
    nms_thresh: float = 0.5
    # Test-time too, OpdRcnn-O's: its predicted pose's rotation refined by the image's depth (none | depth:
    # pose_refine.POSE_REFINES; needs a depth channel) and each axis snapped to the nearest object axis through
    # the pose (predict.snap_axes); `opdsynth predict/evaluate --pose-refine/--axis-snap` set them for one run
    pose_refine: str = "none"
    axis_snap: bool = False
    # Test-time too: each image read again left-right mirrored and the two readings fused (tta.py: scores,
    # pose and motion; before the pose refinement); `opdsynth predict/evaluate --test-flip` sets it for one run
    test_flip: bool = False
    # Test-time counts sized for three classes and a few parts per image: torchvision's 1000 proposals
    # and 100 detections cost most of the CPU time of inference (the mask head runs on every detection).
    detections_per_img: int = 20
    rpn_pre_nms_top_n_test: int = 500
    rpn_post_nms_top_n_test: int = 200

    def __post_init__(self) -> None:
        if self.model not in MODELS:
            raise ValueError(f"unknown model {self.model!r}; valid models: {', '.join(MODELS)}")
        if self.backbone not in BACKBONES:
            raise ValueError(f"unknown backbone {self.backbone!r}; valid backbones: {', '.join(BACKBONES)}")
        if self.axis_loss not in AXIS_LOSSES:
            raise ValueError(f"unknown axis_loss {self.axis_loss!r}; valid: {', '.join(AXIS_LOSSES)}")
        n = check_input(self.input)
        for name in ("channel_mean", "channel_std"):
            value = getattr(self, name)
            if value is not None and len(value) != n:
                raise ValueError(f"{name} needs {n} values for input {self.input!r}, got {len(value)}")
        if not self.mask_head_channels or min(self.mask_head_channels) < 1:
            raise ValueError(
                f"mask_head_channels needs at least one positive width, got {self.mask_head_channels}"
            )
        if self.fpn_channels < 1:
            raise ValueError(f"fpn_channels must be >= 1, got {self.fpn_channels}")
        if not 0.0 < self.nms_thresh <= 1.0:
            raise ValueError(f"nms_thresh (--nms-iou) must be in (0, 1], got {self.nms_thresh}")
        if self.pose_refine not in POSE_REFINES:
            raise ValueError(f"unknown pose_refine {self.pose_refine!r}; valid: {', '.join(POSE_REFINES)}")
        for name, on in (("pose_refine", self.pose_refine != "none"), ("axis_snap", self.axis_snap)):
            if on and self.model != "opdrcnn-o":
                raise ValueError(
                    f"{name} (--{name.replace('_', '-')}) needs OpdRcnn-O's predicted camera pose; model "
                    f"{self.model!r} predicts none"
                )
        if self.pose_refine == "depth" and self.input == "rgb":
            raise ValueError("pose_refine 'depth' (--pose-refine) reads the depth channel; input 'rgb' has none")
        if not 0.0 <= self.near_miss_fraction <= 1.0:
            raise ValueError(f"near_miss_fraction must be in [0, 1], got {self.near_miss_fraction}")
        if not 0.25 <= self.input_scale <= 4.0:
            raise ValueError(f"input_scale must be in 0.25..4, got {self.input_scale}")
        if len(self.anchor_sizes) != 5:
            raise ValueError(f"anchor_sizes needs one size per FPN level (5), got {self.anchor_sizes}")

    @property
    def in_channels(self) -> int:
        return INPUT_CHANNELS[self.input]

    @property
    def mean(self) -> tuple[float, ...]:
        return tuple(self.channel_mean or _default_stats(OPDSYNTH_MEAN, self.input))

    @property
    def std(self) -> tuple[float, ...]:
        return tuple(self.channel_std or _default_stats(OPDSYNTH_STD, self.input))

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> OpdRcnnConfig:
        names = {f.name for f in dataclasses.fields(cls)}
        clean = {k: tuple(v) if isinstance(v, list) else v for k, v in d.items() if k in names}
        return cls(**clean)


class NoResizeTransform(GeneralizedRCNNTransform):
    """Normalise and batch; OPD trains and predicts at the native image size (`scale` 1). Another `scale`
    enlarges every image by that factor inside the model (bilinear; a target's boxes and masks with it), and
    `postprocess` brings the boxes and masks back to the image's own size."""

    def __init__(self, mean, std, scale: float = 1.0) -> None:
        super().__init__(1, 1, list(mean), list(std))
        self.scale = float(scale)

    def resize(self, image, target=None):
        if self.scale == 1.0:
            return image, target
        h, w = image.shape[-2:]
        size = (round(h * self.scale), round(w * self.scale))
        image = nn.functional.interpolate(image[None], size=size, mode="bilinear", align_corners=False)[0]
        if target is not None:
            target = dict(target)
            target["boxes"] = resize_boxes(target["boxes"], [h, w], list(size))  # postprocess's inverse
            if "masks" in target:
                masks = target["masks"][:, None].float()
                target["masks"] = nn.functional.interpolate(masks, size=size, mode="nearest")[:, 0].to(
                    target["masks"].dtype
                )
        return image, target


def build_backbone(config: OpdRcnnConfig) -> nn.Module:
    """The backbone with an FPN of `fpn_channels` over its stride 4-32 outputs, its first convolution adapted to
    the input's channel count: ResNet (torchvision's `resnet_fpn_backbone`, same parameter names) or MobileNetV2
    (its `features` blocks, parameter names `body.<block>....`)."""
    if not 0 <= config.trainable_layers <= 5:
        raise ValueError(f"trainable_layers must be in 0..5, got {config.trainable_layers}")
    norm = FrozenBatchNorm2d if config.frozen_bn else nn.BatchNorm2d
    if config.backbone == "mobilenet_v2":
        return _mobilenet_v2_fpn(config, norm)
    body = getattr(resnet, config.backbone)(weights=None, norm_layer=norm)
    trained = ["layer4", "layer3", "layer2", "layer1", "conv1"][: config.trainable_layers]
    if config.trainable_layers == 5:
        trained.append("bn1")
    for name, parameter in body.named_parameters():
        if not any(name.startswith(layer) for layer in trained):
            parameter.requires_grad_(False)
    stage2 = body.inplanes // 8
    backbone = BackboneWithFPN(
        body,
        {f"layer{k}": str(k - 1) for k in (1, 2, 3, 4)},
        [stage2 * 2 ** (k - 1) for k in (1, 2, 3, 4)],
        config.fpn_channels,
        extra_blocks=LastLevelMaxPool(),
    )
    if config.in_channels != 3:
        conv = nn.Conv2d(config.in_channels, 64, kernel_size=7, stride=2, padding=3, bias=False)
        nn.init.kaiming_normal_(conv.weight, mode="fan_out", nonlinearity="relu")
        backbone.body.conv1 = conv
    return backbone


def _mobilenet_v2_fpn(config: OpdRcnnConfig, norm: type[nn.Module]) -> nn.Module:
    features = mobilenet_v2(weights=None, norm_layer=norm).features
    if config.in_channels != 3:
        old = features[0][0]
        conv = nn.Conv2d(config.in_channels, old.out_channels, 3, 2, 1, bias=False)
        nn.init.kaiming_normal_(conv.weight, mode="fan_out")
        features[0][0] = conv
    # frozen: every block before the first trained stride group
    ends = MOBILENET_V2_STAGE_ENDS
    first_trained = 0 if config.trainable_layers == 5 else ends[len(ends) - config.trainable_layers - 1] + 1
    for index, block in enumerate(features):
        if index < first_trained:
            block.requires_grad_(False)
    return BackboneWithFPN(
        features,
        {str(end): str(k) for k, end in enumerate(ends[1:])},
        list(MOBILENET_V2_FPN_WIDTHS),
        config.fpn_channels,
        extra_blocks=LastLevelMaxPool(),
    )


class OpdRcnn(MaskRCNN):
    """Mask R-CNN whose RoI heads are `MotionRoIHeads`; OpdRcnn-O adds the extrinsic head on p2."""

    def __init__(self, config: OpdRcnnConfig) -> None:
        backbone = build_backbone(config)
        rep = config.representation_size
        sizes = tuple((s,) for s in config.anchor_sizes)
        super().__init__(
            backbone,
            num_classes=None,
            rpn_anchor_generator=AnchorGenerator(sizes, ((0.5, 1.0, 2.0),) * len(sizes)),
            box_head=TwoMLPHead(backbone.out_channels * 7 * 7, rep),
            box_predictor=FastRCNNPredictor(rep, config.num_classes + 1),
            box_score_thresh=config.score_thresh,
            box_nms_thresh=config.nms_thresh,
            box_detections_per_img=config.detections_per_img,
            box_batch_size_per_image=config.box_batch_size_per_image,
            rpn_pre_nms_top_n_test=config.rpn_pre_nms_top_n_test,
            rpn_post_nms_top_n_test=config.rpn_post_nms_top_n_test,
            mask_head=MaskRCNNHeads(backbone.out_channels, list(config.mask_head_channels), 1),
            mask_predictor=MaskRCNNPredictor(
                config.mask_head_channels[-1], config.mask_head_channels[-1], config.num_classes + 1
            ),
        )
        self.config = config
        self.transform = NoResizeTransform(config.mean, config.std, config.input_scale)
        old = self.roi_heads
        world = config.model == "opdrcnn-o"
        self.roi_heads = MotionRoIHeads(
            old.box_roi_pool,
            old.box_head,
            old.box_predictor,
            0.5,
            0.5,
            config.box_batch_size_per_image,
            0.25,
            None,
            config.score_thresh,
            config.nms_thresh,
            config.detections_per_img,
            mask_roi_pool=old.mask_roi_pool,
            mask_head=old.mask_head,
            mask_predictor=old.mask_predictor,
            motion_head=MotionHead(rep, state=config.state_head),
            extrinsic_head=ExtrinsicHead(
                backbone.out_channels, config.extrinsic_rotation, config.extrinsic_norm, config.extrinsic_level
            )
            if world
            else None,
            motion_frame="world" if world else "camera",
            motion_weights=config.motion_weights,
            extrinsic_weight=config.extrinsic_weight,
            extrinsic_beta=config.extrinsic_beta,
            state_weight=config.state_weight,
            axis_loss=config.axis_loss,
            near_miss_fraction=config.near_miss_fraction,
        )


def build_opdrcnn(config: OpdRcnnConfig) -> OpdRcnn:
    return OpdRcnn(config)


DEVICES = ("auto", "cpu", "cuda")


def resolve_device(device: str) -> torch.device:
    """'auto' is CUDA when available, else the CPU; 'cuda' without CUDA raises with the fix."""
    if device == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    if not (device == "cpu" or device == "cuda" or device.startswith("cuda:")):
        raise ValueError(f"unknown device {device!r}; valid devices: {', '.join(DEVICES)} (or cuda:N)")
    if device.startswith("cuda") and not torch.cuda.is_available():
        raise ValueError(f"device {device!r} asked for but CUDA is not available; use --device cpu or auto")
    return torch.device(device)


# --------------------------------------------------------------------------------------------- weights
def _cache_file(url: str) -> Path:
    return Path(torch.hub.get_dir()) / "checkpoints" / os.path.basename(url)


PRETRAINED = ("none", "coco", "imagenet")  # or a PATH


def pretrained_path(spec: str, backbone: str) -> Path | None:
    """Where `--pretrained` points: None for 'none'; 'coco' (Mask R-CNN R50-FPN) and 'imagenet' (the
    backbone) name files of the local torchvision cache; anything else is a path. Raises if absent. MobileNetV2's
    ImageNet file is checked by its full sha256 (`weights.py`); a missing or other file raises `WeightsError`."""
    from torchvision.models import (
        ResNet18_Weights,
        ResNet34_Weights,
        ResNet50_Weights,
        ResNet101_Weights,
    )
    from torchvision.models.detection import MaskRCNN_ResNet50_FPN_Weights

    if spec == "none":
        return None
    if spec == "coco":
        if backbone != "resnet50":
            raise ValueError(f"--pretrained coco exists for backbone resnet50 only, not {backbone!r}")
        path = _cache_file(MaskRCNN_ResNet50_FPN_Weights.COCO_V1.url)
    elif spec == "imagenet":
        if backbone in CHECKED_IMAGENET:
            return checked_path(CHECKED_IMAGENET[backbone])
        enum = {
            "resnet18": ResNet18_Weights,
            "resnet34": ResNet34_Weights,
            "resnet50": ResNet50_Weights,
            "resnet101": ResNet101_Weights,
        }[backbone]
        path = _cache_file(enum.IMAGENET1K_V1.url)
    else:
        path = Path(spec)
    if not path.is_file():
        raise FileNotFoundError(
            f"pretrained weights {spec!r} not found at {path}; nothing is downloaded. Put the file there "
            "or pass --pretrained none"
        )
    return path


def imagenet_normalised(spec: str) -> bool:
    """Whether `--pretrained spec` names torchvision weights trained on ImageNet-normalised RGB (coco, imagenet):
    their RGB channels then take ImageNet's mean and std, not the training split's."""
    return spec in ("coco", "imagenet")


def input_stats(input: str, mean: tuple[float, ...], std: tuple[float, ...], pretrained: str):
    """The channel mean and std the model normalises with: the training split's, with the RGB channels
    replaced by ImageNet's for torchvision's pretrained weights (depth keeps the split's)."""
    if not imagenet_normalised(pretrained) or input == "depth":
        return tuple(mean), tuple(std)
    return (*IMAGENET_MEAN, *mean[3:]), (*IMAGENET_STD, *std[3:])


def _torch_load(path: Path, mmap: bool = False) -> Any:
    """torch.load on the CPU, tensors only; `mmap`: memory-mapped (a tensor is read when touched), or read in full
    when the file is in torch's legacy (non-zip) format, which cannot be mapped."""
    if mmap:
        try:
            return torch.load(path, map_location="cpu", weights_only=True, mmap=True)
        except RuntimeError:  # the legacy format's refusal to map; any other fault is raised by the full read
            pass
    return torch.load(path, map_location="cpu", weights_only=True)


def checkpoint_stats(spec: str, input: str) -> tuple[tuple[float, ...], tuple[float, ...]] | None:
    """The channel mean and std of an opdsynth checkpoint named by `--pretrained PATH` of the same input (a model
    fine-tuned from it keeps the normalisation it learnt with, as OPDMulti from OPDSynth weights); None for any
    other spec or file."""
    if spec in PRETRAINED or not Path(spec).is_file():
        return None
    ckpt = _torch_load(Path(spec), mmap=True)  # only the config is read here (load_pretrained reads the weights)
    if not (isinstance(ckpt, dict) and isinstance(ckpt.get("model_config"), dict)):
        return None
    config = OpdRcnnConfig.from_dict(ckpt["model_config"])
    if config.input != input:
        raise ValueError(f"--pretrained {spec}: a checkpoint of input {config.input!r}, not {input!r}")
    return config.mean, config.std


def _adapt_conv1(weight: torch.Tensor, in_channels: int) -> torch.Tensor:
    """RGB first-convolution weights for 1 (their mean) or 4 channels (RGB plus their mean for depth)."""
    mean = weight.mean(dim=1, keepdim=True)
    return mean if in_channels == 1 else torch.cat([weight, mean], dim=1)


FIRST_CONV = {"resnet": "backbone.body.conv1.weight", "mobilenet_v2": "backbone.body.0.0.weight"}


def _as_detector_keys(state: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
    """A torchvision classification state dict's keys as the detector's (`backbone.body....`); others as given."""
    if any(k.startswith("backbone.") for k in state):
        return state
    if any(k.startswith("layer1.") for k in state):  # ResNet
        return {f"backbone.body.{k}": v for k, v in state.items() if not k.startswith("fc.")}
    if any(k.startswith("features.") for k in state):  # MobileNetV2: features.N... (block 18 is not used)
        return {f"backbone.body.{k[len('features.') :]}": v for k, v in state.items() if k.startswith("features.")}
    return state


def load_pretrained(model: OpdRcnn, path: Path) -> dict[str, list[str]]:
    """Load matching tensors of a state dict file: a full detector, a torchvision classification backbone
    (ResNet's `conv1.*`, `layer1.*`...; MobileNetV2's `features.*`) or an opdsynth checkpoint. Tensors of other
    shapes (class predictors) stay as initialised; the first convolution is adapted to 1 or 4 input channels.
    Returns the loaded and skipped keys (BatchNorm's `num_batches_tracked` counters, which frozen BatchNorm has
    no place for, are not counted as skipped: no weight of them is lost)."""
    state = torch.load(path, map_location="cpu", weights_only=True)
    if isinstance(state, dict) and isinstance(state.get("model"), dict):
        state = state["model"]
    if not isinstance(state, dict) or not state:
        raise ValueError(f"{path} holds no state dict")
    state = _as_detector_keys(state)
    own = model.state_dict()
    conv1 = FIRST_CONV["mobilenet_v2" if model.config.backbone == "mobilenet_v2" else "resnet"]
    if conv1 in state and state[conv1].shape[1] == 3 and own[conv1].shape[1] != 3:
        state = dict(state, **{conv1: _adapt_conv1(state[conv1], own[conv1].shape[1])})
    loadable = {k: v for k, v in state.items() if k in own and own[k].shape == v.shape}
    if not loadable:
        raise ValueError(f"no tensor of {path} matches the model (keys like {next(iter(state))!r})")
    model.load_state_dict(loadable, strict=False)
    skipped = {k for k in set(state) - set(loadable) if not k.endswith("num_batches_tracked")}
    return {"loaded": sorted(loadable), "skipped": sorted(skipped)}


def checkpoint_file(checkpoint: Path) -> Path:
    """The checkpoint file a path names: a run directory means its checkpoint.pt."""
    path = Path(checkpoint)
    return path / "checkpoint.pt" if path.is_dir() else path


def read_checkpoint(checkpoint: Path, mmap: bool = False, what: str = "checkpoint") -> dict[str, Any]:
    """An opdsynth checkpoint's contents (a run directory means its checkpoint.pt). `mmap`: the tensors stay in the
    file until touched, so reading only its config and step costs no more than those (torch.load's mmap).
    FileNotFoundError names the path (as `what`); a file without 'model' and 'model_config' is a ValueError."""
    path = checkpoint_file(checkpoint)
    if not path.is_file():
        raise FileNotFoundError(f"{what} not found: {path}")
    ckpt = _torch_load(path, mmap=mmap)
    if not isinstance(ckpt, dict) or "model" not in ckpt or "model_config" not in ckpt:
        raise ValueError(f"{path} is not an opdsynth checkpoint (needs keys 'model' and 'model_config')")
    return ckpt


def load_checkpoint_model(
    checkpoint: Path,
    device: str | torch.device = "cpu",
    nms_iou: float | None = None,
    pose_refine: str | None = None,
    axis_snap: bool | None = None,
    test_flip: bool | None = None,
) -> tuple[OpdRcnn, dict[str, Any]]:
    """The model of an opdsynth checkpoint (a run directory means its checkpoint.pt), in eval mode; the test-time
    settings given in place of the checkpoint's (None: the checkpoint's; `model_from_checkpoint`)."""
    ckpt = read_checkpoint(checkpoint)
    return model_from_checkpoint(ckpt, device, nms_iou, pose_refine, axis_snap, test_flip), ckpt


def model_from_checkpoint(
    ckpt: dict[str, Any],
    device: str | torch.device = "cpu",
    nms_iou: float | None = None,
    pose_refine: str | None = None,
    axis_snap: bool | None = None,
    test_flip: bool | None = None,
) -> OpdRcnn:
    """The model of a loaded opdsynth checkpoint dict (`model_config` and `model`), in eval mode; `nms_iou`,
    `pose_refine`, `axis_snap` and `test_flip` in place of its test-time settings (None: the checkpoint's)."""
    config = OpdRcnnConfig.from_dict(ckpt["model_config"])
    given = {"nms_thresh": nms_iou, "pose_refine": pose_refine, "axis_snap": axis_snap, "test_flip": test_flip}
    config = dataclasses.replace(config, **{k: v for k, v in given.items() if v is not None})
    model = build_opdrcnn(config)
    model.load_state_dict(ckpt["model"])
    return model.to(device).eval()
