"""Seconds per training step of OpdRcnn-O (RGBD) against plain torchvision Mask R-CNN (RGB), same backbone,
batch, image size and detection hyper-parameters, measured in the same run (interleaved). Target: at most
20% overhead. Then OpdRcnn-O inference in images per second (eval mode, batches of --batch-size). Not a test.

    python benchmarks/bench_train.py --backbone resnet50 --size 256 --batch-size 2 --steps 10 --device cuda
    python benchmarks/bench_train.py --demo out/demo     # `opdsynth train --steps 20` piped to a file, timed
    python benchmarks/bench_train.py --backbones mobilenet_v2,resnet18 --size 128 --steps 20   # make bench

`--representation-size`, `--box-batch-size-per-image`, `--fpn-channels` and `--mask-head-channels` set both models'
heads (the GPU check's tiny dry run uses small ones: the path, not the paper's cost). `--backbones` times the `cpu` preset's OpdRcnn-O (RGBD) with each backbone instead, interleaved: a pretrained
backbone as the preset trains it (frozen batch norm, `trainable_layers` of the preset), one from scratch as
`--pretrained none` trains it (batch norm, every stage); the weights are random, the cost is the same.
"""

from __future__ import annotations

import argparse
import statistics
import subprocess
import sys
import time
from pathlib import Path

import torch
from torchvision.models.detection import MaskRCNN
from torchvision.models.detection.anchor_utils import AnchorGenerator
from torchvision.models.detection.faster_rcnn import FastRCNNPredictor, TwoMLPHead
from torchvision.models.detection.mask_rcnn import MaskRCNNHeads, MaskRCNNPredictor

from opdsynth.learn.model.opdrcnn import NoResizeTransform, OpdRcnnConfig, build_backbone, build_opdrcnn


def plain_maskrcnn(config: OpdRcnnConfig) -> MaskRCNN:
    rgb = OpdRcnnConfig(**{**config.to_dict(), "input": "rgb", "channel_mean": None, "channel_std": None})
    backbone = build_backbone(rgb)
    rep = config.representation_size
    sizes = tuple((s,) for s in config.anchor_sizes)
    model = MaskRCNN(
        backbone,
        num_classes=None,
        rpn_anchor_generator=AnchorGenerator(sizes, ((0.5, 1.0, 2.0),) * len(sizes)),
        box_head=TwoMLPHead(backbone.out_channels * 7 * 7, rep),
        box_predictor=FastRCNNPredictor(rep, 4),
        mask_head=MaskRCNNHeads(backbone.out_channels, list(config.mask_head_channels), 1),
        mask_predictor=MaskRCNNPredictor(config.mask_head_channels[-1], config.mask_head_channels[-1], 4),
        box_batch_size_per_image=config.box_batch_size_per_image,
    )
    model.transform = NoResizeTransform(rgb.mean, rgb.std)
    return model


def synthetic_batch(batch: int, size: int, channels: int, generator: torch.Generator):
    images, targets = [], []
    for _ in range(batch):
        images.append(torch.rand(channels, size, size, generator=generator) * 255)
        boxes, masks = [], torch.zeros(3, size, size, dtype=torch.uint8)
        for k in range(3):
            x0, y0 = (torch.rand(2, generator=generator) * size * 0.5).tolist()
            w, h = (size * (0.2 + 0.2 * torch.rand(2, generator=generator))).tolist()
            boxes.append([x0, y0, x0 + w, y0 + h])
            masks[k, int(y0) : int(y0 + h), int(x0) : int(x0 + w)] = 1
        axis = torch.nn.functional.normalize(torch.randn(3, 3, generator=generator), dim=1)
        targets.append(
            {
                "boxes": torch.tensor(boxes),
                "labels": torch.tensor([1, 2, 3]),
                "masks": masks,
                "motion_type": torch.tensor([1, 0, 0]),
                "motion_axis": axis,
                "motion_origin": torch.randn(3, 3, generator=generator),
                "motion_closed": torch.ones(3, dtype=torch.long),
                "motion_valid": torch.tensor(True),
                "extrinsic": torch.randn(12, generator=generator),
            }
        )
    return images, targets


def step_seconds(model, images, targets, optimizer, device: str, scaler=None) -> float:
    """One training step; with a GradScaler, under autocast as `opdsynth train --amp` runs it (float16 on CUDA,
    bfloat16 on the CPU)."""
    if device.startswith("cuda"):
        torch.cuda.synchronize()
    tic = time.perf_counter()
    kind = "cuda" if device.startswith("cuda") else "cpu"
    amp_dtype = torch.float16 if kind == "cuda" else torch.bfloat16
    with torch.autocast(kind, dtype=amp_dtype, enabled=scaler is not None):
        losses = model(images, targets)
    optimizer.zero_grad(set_to_none=True)
    if scaler is None:
        sum(losses.values()).backward()
        optimizer.step()
    else:
        scaler.scale(sum(losses.values())).backward()
        scaler.step(optimizer)
        scaler.update()
    if device.startswith("cuda"):
        torch.cuda.synchronize()
    return time.perf_counter() - tic


def predict_images_per_second(model, size: int, batch: int, channels: int, device: str, repeats: int) -> float:
    """Images per second of a model in eval mode on random images (after one untimed batch)."""
    generator = torch.Generator().manual_seed(1)
    images = [(torch.rand(channels, size, size, generator=generator) * 255).to(device) for _ in range(batch)]
    model.eval()
    with torch.inference_mode():
        model(images)
        if device.startswith("cuda"):
            torch.cuda.synchronize()
        tic = time.perf_counter()
        for _ in range(repeats):
            model(images)
        if device.startswith("cuda"):
            torch.cuda.synchronize()
    return repeats * batch / (time.perf_counter() - tic)


def demo_steps(data: Path, steps: int, limit_s: float, out: Path) -> int:
    """`opdsynth train --data DATA --steps N --out OUT` with default options, its output going to a file (no
    terminal): the wall time and the progress lines it printed."""
    log = out.with_suffix(".log")
    log.parent.mkdir(parents=True, exist_ok=True)
    cmd = [sys.executable, "-m", "opdsynth_cli.main", "train", "--data", str(data), "--steps", str(steps)]
    cmd += ["--out", str(out)]
    tic = time.perf_counter()
    with log.open("w") as f:
        rc = subprocess.run(cmd, stdout=f, stderr=subprocess.STDOUT, check=False).returncode
    wall = time.perf_counter() - tic
    lines = log.read_text().splitlines()
    progress = [line for line in lines if line.startswith("train ")]
    print(f"$ {' '.join(cmd[2:])} > {log}")
    print("\n".join(lines[-4:]))
    print(f"exit {rc}; {wall:.0f} s wall ({limit_s:.0f} s allowed); {len(progress)} progress lines in {log}")
    return 0 if rc == 0 and wall <= limit_s and progress else 1


def preset_model_config(backbone: str) -> OpdRcnnConfig:
    """OpdRcnn-O RGBD as `opdsynth train --preset cpu` builds it (train.py's own mapping): the preset's pretrained
    backbone with frozen BN and its trained stages, another backbone from scratch (`--pretrained none`: batch norm,
    every stage). OPDSynth's default channel statistics: the cost does not depend on them."""
    import dataclasses

    from opdsynth.learn.configs import TrainConfig
    from opdsynth.learn.model.opdrcnn import OPDSYNTH_MEAN, OPDSYNTH_STD
    from opdsynth.learn.presets import apply_preset
    from opdsynth.learn.train import _model_config

    config = apply_preset(
        TrainConfig(data_dir=Path("."), out_dir=Path("."), model="opdrcnn-o", input="rgbd"), "cpu"
    )
    if backbone != config.backbone:
        config = dataclasses.replace(config, backbone=backbone, pretrained="none")
    return _model_config(config, OPDSYNTH_MEAN, OPDSYNTH_STD)


def compare_backbones(names: list[str], args) -> None:
    """Median seconds per AdamW step of each backbone's preset model on the same synthetic batches, interleaved."""
    torch.manual_seed(0)
    models = {n: build_opdrcnn(preset_model_config(n)).to(args.device).train() for n in names}
    optimizers = {n: torch.optim.AdamW([p for p in m.parameters() if p.requires_grad], lr=1e-5) for n, m in models.items()}  # fmt: skip
    generator = torch.Generator().manual_seed(0)
    batches = [synthetic_batch(args.batch_size, args.size, 4, generator) for _ in range(4)]
    times: dict[str, list[float]] = {n: [] for n in names}
    for i in range(args.warmup + args.steps):
        for n, m in models.items():
            imgs, tgts = batches[i % len(batches)]
            s = step_seconds(m, [x.to(args.device) for x in imgs], tgts, optimizers[n], args.device)
            if i >= args.warmup:
                times[n].append(s)
    print(
        f"the cpu preset's OpdRcnn-O (RGBD), device {args.device}, {torch.get_num_threads()} threads, "
        f"{args.size}px, batch {args.batch_size}, {args.steps} steps (median, interleaved)"
    )
    for n in names:
        trained = sum(p.numel() for p in models[n].parameters() if p.requires_grad)
        print(f"  {n:14s} {statistics.median(times[n]):.4f} s/step  ({trained / 1e6:.1f} M trained parameters)")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--demo", type=Path, default=None, help="time `opdsynth train --steps` on this dataset")
    parser.add_argument("--demo-steps", type=int, default=20)
    parser.add_argument("--demo-limit-s", type=float, default=180.0)
    parser.add_argument("--demo-out", type=Path, default=Path("out") / "bench_train_steps", help="run directory")
    parser.add_argument("--predict-repeats", type=int, default=5)
    parser.add_argument("--backbone", default="resnet50")
    parser.add_argument("--backbones", default=None, help="comma-separated: the cpu preset's model with each")
    parser.add_argument("--size", type=int, default=256)
    parser.add_argument("--batch-size", type=int, default=2)
    parser.add_argument("--steps", type=int, default=10, help="timed steps per model")
    parser.add_argument("--warmup", type=int, default=2, help="untimed steps per model")
    parser.add_argument("--device", default="cuda" if torch.cuda.is_available() else "cpu")
    parser.add_argument("--amp", action="store_true", help="mixed precision, as `opdsynth train --amp`")
    heads = parser.add_argument_group("the heads of both models (default: OpdRcnnConfig's, the paper's sizes)")
    heads.add_argument("--representation-size", type=int, default=None)
    heads.add_argument("--box-batch-size-per-image", type=int, default=None)
    heads.add_argument("--fpn-channels", type=int, default=None)
    heads.add_argument("--mask-head-channels", default=None, help="comma-separated widths, e.g. 64,64")
    args = parser.parse_args()
    head_sizes = {
        "representation_size": args.representation_size,
        "box_batch_size_per_image": args.box_batch_size_per_image,
        "fpn_channels": args.fpn_channels,
        "mask_head_channels": tuple(int(t) for t in args.mask_head_channels.split(","))
        if args.mask_head_channels
        else None,
    }
    head_sizes = {k: v for k, v in head_sizes.items() if v is not None}
    if head_sizes and (args.demo is not None or args.backbones is not None):
        flags = ", ".join("--" + k.replace("_", "-") for k in head_sizes)
        parser.error(f"{flags}: only the Mask R-CNN comparison reads them, not --demo or --backbones")
    # each mode's flags; another mode's, set off its default, is refused (never silently dropped)
    demo = {"demo", "demo_steps", "demo_limit_s", "demo_out"}
    steps = {"size", "batch_size", "steps", "warmup", "device"}
    mode, reads = (
        ("--demo", demo)
        if args.demo is not None
        else ("--backbones", steps | {"backbones"})
        if args.backbones is not None
        else ("the Mask R-CNN comparison", steps | {"backbone", "amp", "predict_repeats"})
    )
    unread = [k for k, v in vars(args).items() if k not in reads | set(head_sizes) and v != parser.get_default(k)]
    if unread:
        parser.error(f"{', '.join('--' + k.replace('_', '-') for k in unread)}: not read by {mode}")
    if args.demo is not None:
        sys.exit(demo_steps(args.demo, args.demo_steps, args.demo_limit_s, args.demo_out))
    if args.backbones is not None:
        return compare_backbones(args.backbones.split(","), args)

    torch.manual_seed(0)
    config = OpdRcnnConfig(model="opdrcnn-o", input="rgbd", backbone=args.backbone, **head_sizes)
    models = {"maskrcnn-rgb": plain_maskrcnn(config), "opdrcnn-o-rgbd": build_opdrcnn(config)}
    channels = {"maskrcnn-rgb": 3, "opdrcnn-o-rgbd": 4}
    generator = torch.Generator().manual_seed(0)
    batches = [synthetic_batch(args.batch_size, args.size, 4, generator) for _ in range(4)]
    optimizers = {k: torch.optim.SGD(m.parameters(), lr=1e-4, momentum=0.9) for k, m in models.items()}
    times: dict[str, list[float]] = {k: [] for k in models}
    scalers = {
        k: torch.amp.GradScaler(enabled=args.device.startswith("cuda")) if args.amp else None for k in models
    }
    for m in models.values():
        m.to(args.device).train()
    for i in range(args.warmup + args.steps):
        for k, m in models.items():  # interleaved, so drift of a shared machine hits both alike
            imgs, tgts = batches[i % len(batches)]
            imgs = [x[: channels[k]].to(args.device) for x in imgs]
            tgts = [{n: v.to(args.device) for n, v in t.items()} for t in tgts]
            s = step_seconds(m, imgs, tgts, optimizers[k], args.device, scalers[k])
            if i >= args.warmup:
                times[k].append(s)
    base = statistics.median(times["maskrcnn-rgb"])
    ours = statistics.median(times["opdrcnn-o-rgbd"])
    print(
        f"device {args.device}, backbone {args.backbone}, {args.size}px, batch {args.batch_size}, "
        f"{args.steps} steps (median), mixed precision {'on' if args.amp else 'off'}, heads: representation "
        f"{config.representation_size}, {config.box_batch_size_per_image} RoIs/image, FPN {config.fpn_channels}, "
        f"mask {','.join(map(str, config.mask_head_channels))}"
    )
    print(f"  plain Mask R-CNN (RGB): {base:.4f} s/step")
    print(f"  OpdRcnn-O (RGBD):       {ours:.4f} s/step")
    print(f"  overhead: {100 * (ours / base - 1):+.1f}% (target <= +20%)")
    ips = predict_images_per_second(
        models["opdrcnn-o-rgbd"], args.size, args.batch_size, 4, args.device, args.predict_repeats
    )
    print(
        f"  OpdRcnn-O (RGBD) predict: {ips:.2f} images/s (untrained weights, so the full "
        f"{config.detections_per_img} detections per image; batches of {args.batch_size})"
    )


if __name__ == "__main__":
    main()
