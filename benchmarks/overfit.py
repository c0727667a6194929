"""Overfit check: train a few hundred steps on a tiny dataset and evaluate on that same (train) split;
PDet should reach >= 80. Not a test.

    python benchmarks/overfit.py DATA_DIR [--make-fixture] [--steps 300] [--backbone resnet18]

`--make-fixture` first writes the tests' fixture dataset into DATA_DIR. `make overfit` renders a tiny set of two
real samples (20279, 7236) at 128 px, 24 images, and runs this on it with 600 steps.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

from opdsynth.learn.evaluate import EvaluateConfig, run_evaluation
from opdsynth.learn.train import TrainConfig, TrainProgress, TrainStatus, train

METRICS = ("PDet", "PDet+M", "PDet+MA", "PDet+MAO", "MDet", "MDet+MA", "MDet+MAO")


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("data", type=Path)
    parser.add_argument("--make-fixture", action="store_true")
    parser.add_argument("--size", type=int, default=64, help="fixture image size")
    parser.add_argument("--out", type=Path, default=None, help="run directory (default DATA/overfit_run)")
    parser.add_argument("--model", default="opdrcnn-c")
    parser.add_argument("--input", default="rgb")
    parser.add_argument("--backbone", default="resnet18")
    parser.add_argument("--steps", type=int, default=300)
    parser.add_argument("--batch-size", type=int, default=2)
    parser.add_argument("--lr", type=float, default=0.005)
    parser.add_argument("--grad-clip", type=float, default=10.0)
    parser.add_argument("--box-batch", type=int, default=64, help="sampled RoIs per image")
    parser.add_argument("--representation-size", type=int, default=256, help="box head width")
    parser.add_argument("--warmup-steps", type=int, default=50)
    parser.add_argument("--device", default="cpu")
    parser.add_argument("--target", type=float, default=80.0)
    args = parser.parse_args()

    if args.make_fixture:
        sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
        from fixtures_dataset import write_fixture_dataset

        write_fixture_dataset(args.data, size=args.size, views=3, models={"train": (101, 102, 103)})
    out = args.out or args.data / "overfit_run"
    tic = time.perf_counter()

    def report(event) -> None:
        # the trainer reports TrainStatus and ValidationDone events too, not only steps
        if isinstance(event, TrainStatus):
            print(event.message, flush=True)
        elif isinstance(event, TrainProgress) and (event.step % 25 == 0 or event.step == event.total_steps):
            print(
                f"step {event.step}/{event.total_steps} lr {event.lr:.2e} loss {event.losses['loss']:.3f} "
                f"({time.perf_counter() - tic:.0f} s)",
                flush=True,
            )

    config = TrainConfig(
        data_dir=args.data,
        out_dir=out,
        model=args.model,
        input=args.input,
        backbone=args.backbone,
        steps=args.steps,
        batch_size=args.batch_size,
        lr=args.lr,
        warmup_steps=args.warmup_steps,
        device=args.device,
        augment=False,
        checkpoint_every=args.steps,
        grad_clip=args.grad_clip,
        box_batch_size_per_image=args.box_batch,
        representation_size=args.representation_size,
    )
    result = train(config, progress=report)
    metrics = run_evaluation(
        EvaluateConfig(
            data_dir=args.data,
            split="train",
            checkpoint=result.checkpoint,
            device=args.device,
            out=out / "overfit_metrics.json",
        )
    )
    print("  ".join(f"{k} {metrics[k]:.1f}" for k in METRICS if metrics[k] is not None))
    pdet = metrics["PDet"] or 0.0  # None: no ground truth to score against
    print(f"{time.perf_counter() - tic:.0f} s in all; PDet {'>=' if pdet >= args.target else '<'} {args.target}")
    return 0 if pdet >= args.target else 1


if __name__ == "__main__":
    sys.exit(main())
