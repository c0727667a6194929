"""One check of a redrawn evaluation set (the transfer benchmarks' unseen look), shared by both benchmarks' tests."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
from PIL import Image


def assert_same_labels_other_pixels(plain: Path, unseen: Path) -> None:
    """`unseen`'s test split: the same image files as `plain`'s, written (not links to the plain ones), with other
    pixels and, image by image, the same boxes and motion types."""
    names = sorted(p.name for p in (plain / "test").iterdir())
    assert names and names == sorted(p.name for p in (unseen / "test").iterdir())
    assert not any((unseen / "test" / f).is_symlink() for f in names)
    a = np.asarray(Image.open(plain / "test" / names[0]).convert("RGB"), dtype=np.int16)
    b = np.asarray(Image.open(unseen / "test" / names[0]).convert("RGB"), dtype=np.int16)
    assert a.shape == b.shape and np.abs(a - b).mean() > 1.0
    labels = []
    for d in (plain, unseen):
        coco = json.loads((d / "annotations" / "MotionNet_test.json").read_text())
        files = {i["id"]: i["file_name"] for i in coco["images"]}
        labels.append(sorted((files[x["image_id"]], x["bbox"], x["motion"]["type"]) for x in coco["annotations"]))
    assert labels[0] == labels[1] and labels[0]
