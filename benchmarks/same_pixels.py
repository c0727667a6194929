"""Two renders of the same objects and settings hold the same pictures and the same annotations.

`python benchmarks/same_pixels.py BEFORE AFTER`: every PNG under each dataset folder decoded (cv2, unchanged:
16-bit depth stays 16-bit) and its pixels hashed with their dtype and shape; the annotation files, urdf-attr.json
and the shards compared byte for byte. PNG bytes may differ (an encoder, a row filter, a compression level): the
decoded arrays may not. Prints one line and the sizes of the colour and depth PNGs of each; exit 1 on any
difference. Made for the PNG writer's change (docs/scaling.md), for any change that must not move a pixel.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import sys
from pathlib import Path

import cv2
import numpy as np

JSON_FILES = ("annotations/*.json", "urdf-attr.json", "shards/*.json")


def pixel_digests(root: Path) -> dict[str, str]:
    """sha256 of each PNG's decoded pixels (dtype, shape, bytes), by path under `root`."""
    out = {}
    for path in sorted(root.rglob("*.png")):
        rel = path.relative_to(root)
        if rel.parts[0].startswith("."):
            continue  # a run's leftovers (.tmp)
        img = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
        if img is None:
            raise ValueError(f"{path}: not a PNG that cv2 can read")
        h = hashlib.sha256(f"{img.dtype}{img.shape}".encode())
        h.update(np.ascontiguousarray(img).data)
        out[str(rel)] = h.hexdigest()
    return out


def file_digests(root: Path) -> dict[str, str]:
    return {
        str(p.relative_to(root)): hashlib.sha256(p.read_bytes()).hexdigest()
        for pattern in JSON_FILES
        for p in sorted(root.glob(pattern))
    }


def png_bytes(root: Path) -> dict[str, int]:
    """Bytes and count of colour and depth PNGs."""
    sizes = {"colour_files": 0, "colour_bytes": 0, "depth_files": 0, "depth_bytes": 0}
    for path in root.rglob("*.png"):
        top = path.relative_to(root).parts[0]
        if top.startswith("."):
            continue
        kind = "depth" if top.startswith("depth") else "colour"
        sizes[f"{kind}_files"] += 1
        sizes[f"{kind}_bytes"] += path.stat().st_size
    return sizes


def compare(before: Path, after: Path) -> dict:
    """What differs between two datasets' pictures and annotations; `same` is True when nothing does."""
    pa, pb = pixel_digests(before), pixel_digests(after)
    ja, jb = file_digests(before), file_digests(after)
    if not pa or not ja:
        raise ValueError(f"{before}: no PNG or no annotation file to compare (is it a rendered dataset?)")
    differ = sorted(k for k in pa.keys() & pb.keys() if pa[k] != pb[k])
    json_differ = sorted(k for k in ja.keys() & jb.keys() if ja[k] != jb[k])
    missing = sorted((pa.keys() ^ pb.keys()) | (ja.keys() ^ jb.keys()))
    return {
        "pngs": len(pa),
        "json_files": len(ja),
        "pixels_differ": differ,
        "json_differ": json_differ,
        "only_in_one": missing,
        "same": not (differ or json_differ or missing),
        "png_bytes_before": png_bytes(before),
        "png_bytes_after": png_bytes(after),
    }


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("before", type=Path)
    ap.add_argument("after", type=Path)
    ap.add_argument("--json", type=Path, default=None, help="write the comparison here too")
    args = ap.parse_args()
    res = compare(args.before, args.after)
    if args.json:
        args.json.write_text(json.dumps(res, indent=1))
    verdict = "same pixels and annotations" if res["same"] else "DIFFERENT"
    print(
        f"{verdict}: {res['pngs']} PNGs ({len(res['pixels_differ'])} with other pixels), {res['json_files']} JSON "
        f"files ({len(res['json_differ'])} other bytes), {len(res['only_in_one'])} only in one"
    )
    for when in ("before", "after"):
        b = res[f"png_bytes_{when}"]
        print(
            f"{when}: colour {b['colour_files']} PNGs, {b['colour_bytes'] / 2**20:.1f} MiB; depth "
            f"{b['depth_files']} PNGs, {b['depth_bytes'] / 2**20:.1f} MiB"
        )
    return 0 if res["same"] else 1


if __name__ == "__main__":
    sys.exit(main())
