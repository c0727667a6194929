"""One training recipe of the transfer benchmark, tried on one rendered set: train with the `cpu` preset's
settings (or those overridden) and score the model on that set's test split (a seeded subset). Not a test.

    python benchmarks/recipe_trial.py out/transfer/data_own out/recipes/adamw --steps 2400
    python benchmarks/recipe_trial.py out/transfer/data_own out/recipes/sgd --optimizer sgd --lr 0.01 --steps 2400
    python benchmarks/recipe_trial.py out/transfer/data_own out/recipes/anchors --anchor-sizes 8,16,32,64,96

How the `cpu` preset's optimizer and anchors were chosen (README, "Does the data generalize?").
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

import transfer  # noqa: E402  (the benchmark's own settings and steps)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("data", type=Path, help="a rendered dataset (e.g. out/transfer/data_own)")
    parser.add_argument("run", type=Path, help="run directory (reused when complete)")
    parser.add_argument("--steps", type=int, default=2400)
    parser.add_argument("--stages", type=int, default=2)
    parser.add_argument("--optimizer", default=None, help="default: the cpu preset's")
    parser.add_argument("--lr", type=float, default=None, help="default: the cpu preset's")
    parser.add_argument("--warmup-steps", type=int, default=None, help="default: the cpu preset's")
    parser.add_argument("--anchor-sizes", default=None, help="5 comma-separated px (default: OPD's)")
    parser.add_argument("--test-images", type=int, default=200)
    parser.add_argument("--device", default="cpu")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    s = dataclasses.replace(
        transfer.PRESETS["cpu"],
        steps=args.steps,
        stages=args.stages,
        train_minutes=None,
        **{
            k: v
            for k, v in (
                ("optimizer", args.optimizer),
                ("lr", args.lr),
                ("warmup_steps", args.warmup_steps),
            )
            if v is not None
        },
    )
    config = transfer.train_config(args.data, args.run, s, args.device, args.seed)
    if args.anchor_sizes:
        config = dataclasses.replace(config, anchor_sizes=tuple(int(t) for t in args.anchor_sizes.split(",")))
    transfer.say(f"settings: {dataclasses.asdict(s)}; anchors {config.anchor_sizes}")
    seconds = transfer.train_one(args.run.name, config)
    result = transfer.evaluate_model(args.run, args.data, args.data, args.device, args.seed, args.test_images)
    result["train_seconds"] = seconds
    result["anchor_sizes"] = list(config.anchor_sizes)
    result["settings"] = dataclasses.asdict(s)
    (args.run / "trial.json").write_text(json.dumps(result, indent=2))
    row = result["rows"]["OpdRcnn-O"]
    transfer.say(
        f"{args.run.name}: test split ({result['images']} of {result['of_images']} images) "
        + ", ".join(f"{m} {row[m] or 0:.1f}" for m in transfer.METRICS)
        + f"; MostFreq PDet {result['rows']['MostFreq']['PDet'] or 0:.1f}, RandMot PDet "
        f"{result['rows']['RandMot']['PDet'] or 0:.1f}"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
