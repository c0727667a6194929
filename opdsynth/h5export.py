"""Optional OPD h5 layout (`--h5`): `{split}.h5` with RGB and `depth.h5` with depth for all splits.

Dataset names and dtypes follow OPD's loader (docs: ../shared/docs/opd_format.md 1.1): `{split}_images` uint8
N x H x W x 3, `{split}_filenames` (basenames), `depth_images` float32 N x H x W x 1 in millimetres,
`depth_filenames`.
"""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np

from .manifest import SPLITS
from .writer import DatasetPaths


def export_h5(root: Path) -> list[Path]:
    import h5py

    paths = DatasetPaths(Path(root))
    written = []
    depth_names, depth_arrays = [], []
    for split in SPLITS:
        coco = json.loads(paths.annotations(split).read_text())
        names = [img["file_name"] for img in coco["images"]]
        if not names:
            continue
        h, w = coco["images"][0]["height"], coco["images"][0]["width"]
        out = paths.root / f"{split}.h5"
        with h5py.File(out, "w") as f:
            ds = f.create_dataset(
                f"{split}_images",
                (len(names), h, w, 3),
                np.uint8,
                chunks=(1, h, w, 3),
                compression="gzip",
                compression_opts=4,
                shuffle=True,
            )
            for i, name in enumerate(names):
                ds[i] = cv2.cvtColor(cv2.imread(str(paths.image(split, name[:-4]))), cv2.COLOR_BGR2RGB)
            f.create_dataset(f"{split}_filenames", data=np.array(names, dtype=h5py.string_dtype("utf-8")))
        written.append(out)
        for img in coco["images"]:
            depth_names.append(img["depth_file_name"])
            depth_arrays.append(paths.root / "depth" / img["depth_file_name"])
    if depth_names:
        out = paths.root / "depth.h5"
        h, w = cv2.imread(str(depth_arrays[0]), cv2.IMREAD_UNCHANGED).shape
        with h5py.File(out, "w") as f:
            ds = f.create_dataset(
                "depth_images",
                (len(depth_names), h, w, 1),
                np.float32,
                chunks=(1, h, w, 1),
                compression="gzip",
                compression_opts=4,
                shuffle=True,
            )
            for i, p in enumerate(depth_arrays):
                ds[i] = cv2.imread(str(p), cv2.IMREAD_UNCHANGED).astype(np.float32)[..., None]
            f.create_dataset("depth_filenames", data=np.array(depth_names, dtype=h5py.string_dtype("utf-8")))
        written.append(out)
    return written
