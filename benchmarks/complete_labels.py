"""Real images with every drawer and door labelled: how much PDet the unlabelled ones cost. Not a test.

GenSim2's copies of PartNet-Mobility objects (`../shared/partnet_mobility_more`, its SOURCES.md) made every joint
but one fixed: a table's other drawers, a refrigerator's second door are drawn in every image but never annotated
(`opdsynth relabel-parts` flags each: "openable label on a fixed joint"), so a detector that finds one is charged
a false positive. This script copies those objects with each such joint given back the motion semantics.txt
names (slider: prismatic, hinge: revolute; the URDF's own axis, origin and limits, which GenSim2 kept), relabels
them, renders the study's real images from them (the restored parts are parts now, so they are opened like the
others and the images differ where they are), and evaluates each run on both sets. `--study` is either

- a `transfer_scenes.py --out` folder: its real rooms rendered again (the same rooms, seed and settings as its
  real_scenes; the study's settings flags, `--size`, ..., must be the study's own), MostFreq's frequencies from
  its own rooms' train split:

      python benchmarks/complete_labels.py out/transfer_scenes_256x2/runs/own_scenes \
          out/transfer_scenes_256x2/runs/own_scenes_seed1 --study out/transfer_scenes_256x2 --size 256 \
          --out out/complete_labels_256

- or a `transfer.py --out` folder (`make bench-transfer`'s): its real objects rendered again with the settings
  its `data_real` was rendered with (read from that render's report.json; no settings flag is read, so none is
  taken), the same object split, MostFreq's frequencies from its own objects' train split:

      python benchmarks/complete_labels.py out/transfer/runs/own out/transfer/runs/own_seed1 \
          out/transfer/runs/own_seed2 --study out/transfer --out out/complete_labels_objects
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import shutil
import statistics
import sys
import xml.etree.ElementTree as ET
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parent))

import transfer  # noqa: E402  (relabel, render_data, evaluate_model, say)
import transfer_scenes  # noqa: E402  (StudySettings, scene_flags, all_test)
from transfer import load_report  # noqa: E402

MOTION_OF = {"slider": "prismatic", "hinge": "revolute"}  # semantics.txt's joint word: the URDF type it names


def restore_object(src: Path, dst: Path) -> list[str]:
    """`src` copied to `dst` with each of its fixed openable joints (relabel.fixed_openable_joints) given the
    motion semantics.txt names; the joints restored ("joint_1 prismatic"). A joint without a range is refused."""
    from opdsynth.assets.partnet import load_object
    from opdsynth.assets.relabel import fixed_openable_joints, load_label_table

    asset = load_object(src)
    found = fixed_openable_joints(asset, load_label_table())
    if dst.is_symlink() or dst.is_file():
        dst.unlink()
    elif dst.exists():
        shutil.rmtree(dst)
    if not found:
        dst.symlink_to(src.resolve(), target_is_directory=True)
        return []
    shutil.copytree(src.resolve(), dst)  # a copy: mesh paths must stay inside the object's folder
    tree = ET.parse(dst / "mobility.urdf")
    joints = {j.get("name"): j for j in tree.getroot().iter("joint")}
    restored = []
    for joint, _, _ in found:
        element = joints[joint.name]
        limit, axis = element.find("limit"), element.find("axis")
        if limit is None or axis is None or float(limit.get("upper", 0)) <= float(limit.get("lower", 0)):
            raise ValueError(f"{src.name}: fixed joint {joint.name!r} has no axis or range to restore")
        kind = MOTION_OF[asset.link(joint.child).semantics_joint]
        element.set("type", kind)
        restored.append(f"{joint.name} {kind}")
    tree.write(dst / "mobility.urdf", encoding="utf-8", xml_declaration=False)
    return restored


def _splits(manifest: Path) -> dict[int, str]:
    """Each object's split in a relabel-parts manifest (read and checked by `load_manifest`)."""
    from opdsynth.assets.manifest import load_manifest

    return {o.model_id: o.split for o in load_manifest(manifest).objects}


def object_flags(report: dict[str, Any]) -> list[Any]:
    """`opdsynth render` flags that render objects as the render of `report` (its report.json) did: size, views,
    random states, backgrounds per image and seed, with the plain look (transfer.py's real objects)."""
    r = report["config"]["job"]["render"]
    if (look := r["randomize"]["preset"]) != "none":
        raise SystemExit(f"error: {report['config']['out']} was rendered with --randomize {look}, not plain")
    return [
        "--size", r["size"], "--views", r["views"], "--random-states", r["random_states"],
        "--backgrounds-per-image", r["backgrounds_per_image"], "--randomize", "none", "--seed", report["seed"],
    ]  # fmt: skip


# the study settings that rendering a transfer_scenes.py study's real rooms again reads (the rest are its training's)
SCENE_FLAGS_READ = ("size", "real_scenes", "scene_views", "scene_states", "distractors")


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "runs", nargs="*", type=Path, help="trained runs (transfer_scenes.py's runs/...); none: render only"
    )
    parser.add_argument(
        "--study", type=Path, required=True, help="a transfer_scenes.py or transfer.py --out folder"
    )
    parser.add_argument("--out", type=Path, required=True)
    parser.add_argument(
        "--seed",
        type=int,
        default=None,
        help="a transfer_scenes.py study's objects' and renders' seed (default 0)",
    )
    parser.add_argument("--device", default="cpu")
    transfer.add_settings_arguments(parser, transfer_scenes.StudySettings)
    transfer.add_render_workers_argument(parser)
    args = parser.parse_args()
    given = transfer.settings_overrides(args, transfer_scenes.StudySettings)
    s = dataclasses.replace(transfer_scenes.StudySettings(), **given)
    study, out = args.study.resolve(), args.out.resolve()
    scenes = not (study / "data_real").is_dir()  # transfer.py's folder has data_real, transfer_scenes.py's not
    plain = study / ("data_real_scenes" if scenes else "data_real")
    train_data = study / ("data_own_scenes" if scenes else "data_own")
    for path in (study / "real_objects", plain, train_data, *args.runs):
        if not path.exists():
            parser.error(
                f"{path} is not there (a transfer_scenes.py or transfer.py --out folder and its trained runs)"
            )
    if not scenes and args.seed is not None:
        parser.error(f"--seed: {study} is a transfer.py folder, rendered again with its data_real's own seed")
    if not scenes and given:
        parser.error(
            f"{', '.join('--' + k.replace('_', '-') for k in given)}: {study} is a transfer.py folder, whose "
            "real objects are rendered again with its data_real's own settings; these flags are for a "
            "transfer_scenes.py folder"
        )
    if scenes and (unread := [k for k in given if k not in SCENE_FLAGS_READ]):
        parser.error(
            f"{', '.join('--' + k.replace('_', '-') for k in unread)}: not read here; the real rooms are rendered "
            f"again from --{', --'.join(k.replace('_', '-') for k in SCENE_FLAGS_READ)} (the study's values)"
        )
    if scenes and (side := transfer.image_size(plain, "test")) != s.size:
        parser.error(f"--size {s.size}: the study's real rooms are {side} px; give the study's settings")
    out.mkdir(parents=True, exist_ok=True)

    root = out / "real_objects_restored"
    root.mkdir(exist_ok=True)
    restored = {}
    for src in sorted(p for p in (study / "real_objects").iterdir() if (p / "mobility.urdf").is_file()):
        if joints := restore_object(src, root / src.name):
            restored[src.name] = joints
    transfer.say(f"restored {sum(map(len, restored.values()))} joints in {len(restored)} objects: {restored}")
    kept = out / "manifest_real_restored.json"  # relabelled once, then reused: it must be of this study's objects
    objects = sorted(p.name for p in (study / "real_objects").iterdir() if (p / "mobility.urdf").is_file())
    if kept.is_file():  # its objects and those relabel-parts could not read
        made = json.loads(kept.read_text())
        listed = sorted([o["path"] for o in made["objects"]] + [Path(f["object"]).name for f in made["failures"]])
        if listed != objects:
            parser.error(
                f"--out {out}: its {kept.name} lists {len(listed)} objects, not the {len(objects)} of --study "
                f"{study} (another study's): give another --out"
            )
    if scenes:
        manifest = transfer_scenes.all_test(
            transfer.relabel("real_restored", root, out), out / "manifest_real_restored_all_test.json"
        )
        flags = transfer_scenes.scene_flags(
            s, s.real_scenes, "none", 0 if args.seed is None else args.seed, own=False
        )
    else:  # the same objects in the same splits (relabel-parts' split is by object), as data_real was rendered
        manifest = transfer.relabel("real_restored", root, out)
        split_of = {k: _splits(m) for k, m in (("study", study / "manifest_real.json"), ("restored", manifest))}
        if split_of["study"] != split_of["restored"]:
            raise SystemExit(f"error: the restored objects' split {split_of['restored']} is not the study's {split_of['study']}")  # fmt: skip
        flags = object_flags(load_report(plain))
    complete = transfer.render_data(
        f"{plain.name.removeprefix('data_')}_complete", root, manifest, out, *flags, workers=args.render_workers
    )
    sets = {plain.name.removeprefix("data_"): plain, complete.name.removeprefix("data_"): complete}
    counts = {k: transfer.split_counts(v)["test"] for k, v in sets.items()}
    results: dict[str, Any] = {"study": str(study), "restored": restored, "counts": counts, "runs": {}}
    transfer.say(", ".join(f"{k}: {c['images']} images, {c['parts']} parts" for k, c in counts.items()))
    if not args.runs:
        return 0
    for run in args.runs:
        results["runs"][str(run)] = {}
        for name, data in sets.items():
            transfer.say(f"[{run.name}] evaluating on {name}")
            r = transfer.evaluate_model(run, train_data, data, args.device, 0)
            results["runs"][str(run)][name] = {row: v["PDet"] for row, v in r["rows"].items() if row != "RandMot"}
            results["runs"][str(run)][name] |= {f"{row} +MA": v["PDet+MA"] for row, v in r["rows"].items()}
    (out / "complete_labels.json").write_text(json.dumps(results, indent=1) + "\n")
    model = next(iter(next(iter(results["runs"].values()))[next(iter(sets))]))
    lines = [
        f"{len(args.runs)} runs; restored joints: {restored}",
        "",
        "| evaluated on | images | GT parts | PDet | +MA (MostFreq) |",
        "|---|---:|---:|---:|---:|",
    ]
    for name in sets:
        per = [r[name] for r in results["runs"].values()]
        lines.append(
            f"| {name} | {counts[name]['images']} | {counts[name]['parts']} | {transfer._spread([p[model] for p in per])} | "
            f"{statistics.mean(p[f'{model} +MA'] for p in per):.1f} ({statistics.mean(p['MostFreq +MA'] for p in per):.1f}) |"
        )  # fmt: skip
    (out / "complete_labels.md").write_text("\n".join(lines) + "\n")
    transfer.say("\n".join(lines))
    transfer.say(f"wrote {out / 'complete_labels.md'} and {out / 'complete_labels.json'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
