"""PNG encoders on a render's own images: CPU ms per image, size, and whether cv2 decodes the very same array.

`python benchmarks/png_encoders.py DATASET [--images N]`: N colour images (of every split folder) and N depth
images of a rendered dataset, decoded, then encoded by each candidate that is importable here: OpenCV (zlib
level, row filter, zlib strategy), PIL, imagecodecs (libpng, libspng), pyspng, fpng (colour only), and
opdsynth's own writer (dataset/writer.py, its row filters) with each deflate it could use: zlib, zlib-ng
(opdsynth's), ISA-L (isal), libdeflate (imagecodecs). Candidates whose package is missing are listed as skipped:
install them in a scratch folder (`pip install --target DIR ...; PYTHONPATH=DIR`) to compare. Made for
docs/scaling.md ("CPU per image"); single-threaded, so other load on the machine slows every row alike.
"""

from __future__ import annotations

import argparse
import importlib
import io
import json
import sys
import time
import zlib
from pathlib import Path

import cv2
import numpy as np

from opdsynth.dataset import writer


def _load(root: Path, n: int) -> dict[str, list[np.ndarray]]:
    colour = sorted(p for p in root.glob("*/*.png") if not p.parent.name.startswith("depth"))
    depth = sorted((root / "depth").glob("*.png"))
    if not colour or not depth:
        raise ValueError(f"{root}: no colour or no depth PNGs (expected a rendered dataset folder)")
    pick = np.random.default_rng(0)
    out = {}
    for kind, files in (("colour", colour), ("depth", depth)):
        chosen = pick.choice(len(files), min(n, len(files)), replace=False)
        imgs = [cv2.imread(str(files[i]), cv2.IMREAD_UNCHANGED) for i in sorted(chosen)]
        out[kind] = [cv2.cvtColor(im, cv2.COLOR_BGR2RGB) if im.ndim == 3 else im for im in imgs]  # as rendered
    return out


def _cv2(level: int, row_filter: int | None = None, strategy: int | None = None):
    params = [cv2.IMWRITE_PNG_COMPRESSION, level]
    params += [] if row_filter is None else [cv2.IMWRITE_PNG_FILTER, row_filter]
    params += [] if strategy is None else [cv2.IMWRITE_PNG_STRATEGY, strategy]

    def enc(img):  # cv2 wants BGR: the conversion is part of its cost, as it was in the writer
        return cv2.imencode(".png", cv2.cvtColor(img, cv2.COLOR_RGB2BGR) if img.ndim == 3 else img, params)[1]

    return enc


def _own(row_filter: str, deflate=None, level: int = 1):
    def enc(img):
        if deflate is None:
            return writer.encode_png(img, level, row_filter)
        saved, writer.deflate = writer.deflate, lambda data, _level: deflate(bytes(data))
        try:
            return writer.encode_png(img, level, row_filter)
        finally:
            writer.deflate = saved

    return enc


def candidates() -> tuple[dict, list[str]]:
    """name -> (kinds it can encode, encoder); and the names skipped for a missing package."""
    F = {"none": cv2.IMWRITE_PNG_FILTER_NONE, "sub": cv2.IMWRITE_PNG_FILTER_SUB, "up": cv2.IMWRITE_PNG_FILTER_UP}
    both = ("colour", "depth")
    out = {"cv2 level 1, adaptive filter": (both, _cv2(1))}
    for name, f in F.items():
        out[f"cv2 level 1, {name}"] = (both, _cv2(1, f))
    out["cv2 level 1, up, Z_RLE"] = (both, _cv2(1, F["up"], cv2.IMWRITE_PNG_STRATEGY_RLE))
    for level in (0, 2, 3, 6):
        out[f"cv2 level {level}, up"] = (both, _cv2(level, F["up"]))
    for name in ("none", "sub", "up"):
        out[f"opdsynth writer, zlib-ng 1, {name}"] = (both, _own(name))
    out["opdsynth writer, zlib-ng 2, none"] = (both, _own("none", level=2))
    out["opdsynth writer, zlib 1, none"] = (both, _own("none", lambda b: zlib.compress(b, 1)))
    skipped = []

    def optional(module: str, name: str, kinds, make) -> None:
        try:
            mod = importlib.import_module(module)
        except ImportError:
            skipped.append(f"{name} ({module} not installed)")
            return
        out[name] = (kinds, make(mod))

    def pil(Image):
        def enc(img):
            buf = io.BytesIO()
            Image.fromarray(img).save(buf, "PNG", compress_level=1)
            return buf.getvalue()

        return enc

    optional("PIL.Image", "PIL level 1", both, pil)
    optional(
        "imagecodecs",
        "imagecodecs libpng level 1, up",
        both,
        lambda m: lambda x: m.png_encode(x, 1, filter=m.PNG.FILTER.UP),
    )
    optional("imagecodecs", "imagecodecs libspng level 1", both, lambda m: lambda x: m.spng_encode(x, 1))
    optional("pyspng", "pyspng level 1", ("colour",), lambda m: lambda x: m.encode(x, compress_level=1))
    optional("fpng", "fpng", ("colour",), lambda m: lambda x: m.from_ndarray(x))
    optional(  # fast, but in renderer processes not the same bytes every run (dataset/writer.py's deflate)
        "isal.isal_zlib",
        "opdsynth writer, ISA-L 1, none",
        both,
        lambda m: _own("none", lambda b: m.compress(b, 1)),
    )
    optional(
        "imagecodecs",
        "opdsynth writer, libdeflate 1, none",
        both,
        lambda m: _own("none", lambda b: m.deflate_encode(b, 1, raw=False)),
    )
    return out, skipped


def compare(images: dict[str, list[np.ndarray]]) -> dict:
    cands, skipped = candidates()
    rows = {}
    for name, (kinds, enc) in cands.items():
        for kind in kinds:
            imgs = images[kind]
            c0 = time.process_time()
            pngs = [bytes(enc(im)) for im in imgs]
            cpu_ms = 1000 * (time.process_time() - c0) / len(imgs)
            same = all(np.array_equal(_decoded(p), im) for p, im in zip(pngs, imgs, strict=True))
            rows.setdefault(name, {})[kind] = {
                "cpu_ms": cpu_ms,
                "kib": float(np.mean([len(p) for p in pngs])) / 1024,
                "same_pixels": same,
            }
    return {"images_per_kind": {k: len(v) for k, v in images.items()}, "rows": rows, "skipped": skipped}


def _decoded(png: bytes) -> np.ndarray:
    out = cv2.imdecode(np.frombuffer(png, np.uint8), cv2.IMREAD_UNCHANGED)
    return cv2.cvtColor(out, cv2.COLOR_BGR2RGB) if out.ndim == 3 else out


def table(res: dict) -> str:
    lines = [
        "| encoder | colour ms | colour KiB | depth ms | depth KiB | same pixels |",
        "|---|---:|---:|---:|---:|---|",
    ]
    for name, kinds in res["rows"].items():
        c, d = kinds.get("colour"), kinds.get("depth")
        cells = [f"{v['cpu_ms']:.2f} | {v['kib']:.1f}" if v else "- | -" for v in (c, d)]
        same = all(v["same_pixels"] for v in kinds.values())
        lines.append(f"| {name} | {cells[0]} | {cells[1]} | {'yes' if same else 'NO'} |")
    return "\n".join(lines)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("dataset", type=Path)
    ap.add_argument("--images", type=int, default=150, help="of each kind")
    ap.add_argument("--json", type=Path, default=None)
    args = ap.parse_args()
    res = compare(_load(args.dataset, args.images))
    if args.json:
        args.json.write_text(json.dumps(res, indent=1))
    print(table(res))
    for s in res["skipped"]:
        print(f"skipped: {s}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
