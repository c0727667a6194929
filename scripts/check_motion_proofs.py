"""Run the render tests' motion proof on a rendered dataset: `python scripts/check_motion_proofs.py DATASET`.

For one (open state, view) pair of every annotated part: the part's pixels in the all-closed view, moved by the
annotated motion, must land on the part in the other state (tests/motion_proof.py says how). Prints the parts
that passed and those that could not be checked; a failing pair stops it with the pair's numbers (exit 1).
"""

from __future__ import annotations

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "tests"))

from motion_proof import check_motion_proofs  # noqa: E402


def main() -> int:
    if len(sys.argv) != 2:
        print(__doc__)
        return 2
    undecided: list = []
    try:
        passed = check_motion_proofs(Path(sys.argv[1]), max_per_part=1, min_area=200, undecided=undecided)
    except AssertionError as e:
        print(f"motion proof failed: {e}")
        return 1
    never = {(m, p) for m, p, _, _ in undecided} - set(passed)
    print(f"{len(passed)} parts of {len({m for m, _ in passed})} models passed; {len(never)} could not be checked")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
