"""Optional OPD h5 layout (`--h5`): `{split}.h5` with RGB and `depth.h5` with depth for all splits.

Dataset names and dtypes follow OPD's loader (docs: ../shared/docs/opd_format.md 1.1): `{split}_images` uint8
N x H x W x 3, `{split}_filenames` (basenames), `depth_images` float32 N x H x W x 1 in millimetres,
`depth_filenames`.
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from opdsynth.assets.manifest import SPLITS
from opdsynth.dataset.reader import depth_path, read_annotations
from opdsynth.dataset.writer import DatasetPaths


def _write_h5(out: Path, key: str, names: list[str], files: list[Path], dtype, read) -> None:
    """`<key>_images` (N x H x W x C, `dtype`) and `<key>_filenames`, one chunk per image, as OPD's converter."""
    import h5py

    first = read(files[0])
    with h5py.File(out, "w") as f:
        ds = f.create_dataset(
            f"{key}_images",
            (len(files), *first.shape),
            dtype,
            chunks=(1, *first.shape),
            compression="gzip",
            compression_opts=4,
            shuffle=True,
        )
        for i, path in enumerate(files):
            ds[i] = read(path)
        f.create_dataset(f"{key}_filenames", data=np.array(names, dtype=h5py.string_dtype("utf-8")))


def _read_rgb(path: Path) -> np.ndarray:
    return cv2.cvtColor(cv2.imread(str(path)), cv2.COLOR_BGR2RGB)


def _read_depth_mm(path: Path) -> np.ndarray:
    return cv2.imread(str(path), cv2.IMREAD_UNCHANGED).astype(np.float32)[..., None]


def export_h5(root: Path) -> list[Path]:
    paths = DatasetPaths(Path(root))
    written = []
    depth_names, depth_files = [], []
    for split in SPLITS:
        coco = read_annotations(paths.annotations(split))
        names = [img["file_name"] for img in coco["images"]]
        if not names:
            continue
        out = paths.root / f"{split}.h5"
        _write_h5(out, split, names, [paths.image(split, n[:-4]) for n in names], np.uint8, _read_rgb)
        written.append(out)
        depth_names += [img["depth_file_name"] for img in coco["images"]]
        depth_files += [depth_path(paths.root, img["depth_file_name"]) for img in coco["images"]]
    if depth_names:
        out = paths.root / "depth.h5"
        _write_h5(out, "depth", depth_names, depth_files, np.float32, _read_depth_mm)
        written.append(out)
    return written
