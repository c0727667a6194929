"""The recipe trials as one Markdown table: for each `trial.json` (benchmarks/recipe_trial.py) and each set it was
scored on, the model's PDet, +MA and +MAO beside MostFreq's, the mean axis error and OpdRcnn-O's camera-pose error
(when its evaluation has it). Not a test.

    python benchmarks/trials_table.py out/recipes/*/trial.json
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

import transfer  # noqa: E402


def rows(path: Path) -> list[str]:
    trial = json.loads(path.read_text())
    s = trial["settings"]
    name = transfer.model_row_name(s["model"])
    out = []
    for data, ev in trial["evaluations"].items():
        m, mf = ev["rows"][name], ev["rows"]["MostFreq"]
        e = ev.get("extrinsic")
        pose = "-" if not e else f"{e['rotation_deg_median']:.1f}"
        cells = [
            path.parent.name, Path(data).name.removeprefix("data_"), f"{ev['images']}", f"{ev['steps_trained']}",
            transfer._fmt(m["PDet"]), f"{transfer._fmt(m['PDet+MA'])} / {transfer._fmt(mf['PDet+MA'])}",
            f"{transfer._fmt(m['PDet+MAO'])} / {transfer._fmt(mf['PDet+MAO'])}",
            transfer._fmt(m["errors"]["axis_deg_mean"]), pose, f"{trial.get('train_seconds', 0) / 60:.0f}",
        ]  # fmt: skip
        out.append("| " + " | ".join(cells) + " |")
    return out


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("trials", type=Path, nargs="+", help="trial.json files")
    args = parser.parse_args()
    print(
        "| trial | scored on (test) | images | steps | PDet | +MA / MostFreq | +MAO / MostFreq | axis err (deg) "
        "| pose err (deg, median) | train min |"
    )
    print("|---|---|---:|---:|---:|---:|---:|---:|---:|---:|")
    for path in args.trials:
        print("\n".join(rows(path)))
    return 0


if __name__ == "__main__":
    sys.exit(main())
