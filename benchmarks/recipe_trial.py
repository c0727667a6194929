"""One training recipe of the transfer benchmark, tried on one rendered set: train with the `cpu` preset's
settings (`opdsynth train --preset cpu`, through transfer.py's Settings) or those overridden, then score the model
on the test split of each `--eval` set, with MostFreq and RandMot on its detections. Not a test.

    python benchmarks/recipe_trial.py out/transfer/data_own out/recipes/preset --eval out/transfer/data_real
    python benchmarks/recipe_trial.py out/transfer/data_own out/recipes/line --set axis_loss=line --seed 1
    python benchmarks/recipe_trial.py out/transfer/data_own out/recipes/c --set model=opdrcnn-c --set steps=2000
    python benchmarks/recipe_trial.py out/transfer/data_own out/recipes/mirror --set mirror_extrinsic=true \
        --branch-from out/recipes/line_at2000     # stage 2 only, from a copy of another trial's stage-1 end

`--branch-from DIR` copies DIR (a run folder whose checkpoint is at the end of stage 1, e.g. a copy taken when
another trial reached it: the detection-only stage does not depend on the motion settings) into the run and
resumes it there with this trial's settings: its schedule and its losses (axis loss, loss weights, extrinsic
beta); the model itself (model, backbone, widths, extrinsic rotation: train.RESUMED_MODEL_FIELDS) is the copy's,
and a `--set` of one of those to another value is refused, as `opdsynth train --resume` refuses it.

Each run writes `trial.json` (settings, train seconds, every evaluation) beside its checkpoint; a complete run is
reused. How the `cpu` preset was chosen: docs/benchmarks/learning_cpu.md.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

import transfer  # noqa: E402  (the benchmark's own settings and steps)


def parse_settings(items: list[str], parser: argparse.ArgumentParser) -> dict:
    """FIELD=VALUE items as Settings fields, converted to their types."""
    fields = {f.name: f for f in dataclasses.fields(transfer.Settings)}
    out = {}
    for item in items:
        key, sep, value = item.partition("=")
        if not sep or key not in fields:
            parser.error(f"--set {item!r}: expected FIELD=VALUE with FIELD one of {', '.join(fields)}")
        kind = fields[key].type
        out[key] = None if value == "None" else transfer.SETTING_TYPES[kind](value)
    return out


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("data", type=Path, help="a rendered dataset to train on (e.g. out/transfer/data_own)")
    parser.add_argument("run", type=Path, help="run directory (reused when complete)")
    parser.add_argument("--set", action="append", default=[], metavar="FIELD=VALUE",
                        help="a field of transfer.py's Settings over the cpu preset (repeatable)")  # fmt: skip
    parser.add_argument("--eval", type=Path, action="append", default=None,
                        help="datasets whose test split scores the model (default: the training set)")  # fmt: skip
    parser.add_argument("--test-images", type=int, default=200, help="a seeded subset of each test split")
    parser.add_argument("--branch-from", type=Path, default=None, help="resume a copy of this run folder")
    parser.add_argument("--device", default="cpu")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    asked = parse_settings(args.set, parser)
    # the trial trains on the data it is given: the render fields are refused (its size is checked below)
    if error := transfer.refused_data_fields(set(asked) - {"size"}, "--set", {"own_test_images": "--test-images"}):
        parser.error(error)
    try:  # the trial trains at the size the data was rendered at, and records that size
        size = transfer.image_size(args.data)
    except ValueError as error:
        parser.error(str(error))
    if asked.setdefault("size", size) != size:
        parser.error(
            f"--set size={asked['size']}: {args.data} is rendered at {size} px and a trial trains on its images as "
            "they are (render the size with `transfer.py --size`)"
        )
    s = dataclasses.replace(transfer.PRESETS["cpu"], train_minutes=None, **asked)
    config = transfer.train_config(args.data, args.run, s, args.device, args.seed)
    if args.branch_from is not None:
        from opdsynth.learn.model.opdrcnn import read_checkpoint
        from opdsynth.learn.train import RESUMED_MODEL_FIELDS, resumed_config

        # its config only: the weights stay in the file (training reads the copy's whole checkpoint once)
        copy = read_checkpoint(args.branch_from, mmap=True, what="--branch-from checkpoint")
        try:  # the check training does on resume (a --set model field other than the copy's), before copying
            config = resumed_config(dataclasses.replace(config, resume=args.branch_from), copy, asked=set(asked))
        except ValueError as error:
            parser.error(f"--set with --branch-from: {error}")
        # the trial trains and records the copy's model (a preset value it does not --set included)
        names = {f.name for f in dataclasses.fields(transfer.Settings)}
        s = dataclasses.replace(s, **{k: getattr(config, k) for k in RESUMED_MODEL_FIELDS if k in names})
        # the run folder is this copy (made now, its source recorded) or the copy an earlier call made of it: a
        # folder of another source would resume its own checkpoint, not --branch-from's
        source = str(args.branch_from.resolve())
        mark = args.run / "branched_from.json"
        if not args.run.exists():
            import shutil

            shutil.copytree(args.branch_from, args.run)
            mark.write_text(json.dumps({"branch_from": source}) + "\n")
        elif (json.loads(mark.read_text()) if mark.is_file() else {}).get("branch_from") != source:
            parser.error(
                f"--branch-from {args.branch_from}: {args.run} is there and is not a copy of it (its {mark.name}: "
                f"{mark.read_text().strip() if mark.is_file() else 'none'}); give another run folder"
            )
        config = dataclasses.replace(config, resume=args.run / "checkpoint.pt")
    transfer.say(f"settings: {dataclasses.asdict(s)}; seed {args.seed}")
    seconds = transfer.train_one(args.run.name, config)
    result = {"settings": dataclasses.asdict(s), "seed": args.seed, "train_seconds": seconds, "evaluations": {}}
    for data in args.eval or [args.data]:
        ev = transfer.evaluate_model(
            args.run, args.data, data, args.device, args.seed, args.test_images, transfer.test_time_motion(s)
        )  # the settings' test-time reading (a kept run's checkpoint may record another)
        result["evaluations"][str(data)] = ev
        name = transfer.model_row_name(s.model)
        row, mf = ev["rows"][name], ev["rows"]["MostFreq"]
        transfer.say(
            f"{args.run.name} on {data.name} test ({ev['images']} of {ev['of_images']} images): "
            + ", ".join(f"{m} {row[m] or 0:.1f}" for m in transfer.METRICS)
            + f"; MostFreq +MA {mf['PDet+MA'] or 0:.1f}, axis err {transfer._fmt(row['errors']['axis_deg_mean'])}"
            + (
                f", extrinsic rotation err median {ev['extrinsic']['rotation_deg_median']:.1f} deg"
                if ev.get("extrinsic")
                else ""
            )
        )
    trial = args.run / "trial.json"
    if not seconds and trial.is_file():  # reused: keep the train seconds of the run that trained
        result["train_seconds"] = json.loads(trial.read_text()).get("train_seconds", 0.0)
    trial.write_text(json.dumps(result, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
