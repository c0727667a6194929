"""The ground truth of one split for the evaluator and the baselines, and the check of prediction records.

Both `evaluator.py` and `baselines.py` read it; neither imports the other's module for it.
"""

from __future__ import annotations

import copy
from collections.abc import Iterable
from pathlib import Path
from typing import Any

from pycocotools.coco import COCO

from opdsynth.dataset.reader import (
    annotation_path,
    check_prediction,
    coco_from_dict,
    load_coco,
    load_model_attributes,
    load_obj_info,
    model_id_of,
    object_key_of,
)


class GroundTruth:
    """The GT of one split: a pycocotools COCO plus the per-model diagonals of urdf-attr.json and, for scenes, the
    per-object records of obj_info.json (OPDMulti's): a part's diagonal is then its own object's."""

    def __init__(
        self,
        coco: COCO,
        model_attr: dict[str, dict[str, Any]],
        obj_info: dict[str, dict[str, Any]] | None = None,
    ) -> None:
        self.coco = coco
        self.model_attr = model_attr
        self.obj_info = obj_info
        self.image_ids = sorted(coco.imgs)

    @classmethod
    def from_dir(cls, data_dir: Path, split: str) -> GroundTruth:
        coco = load_coco(annotation_path(data_dir, split))
        return cls(coco, load_model_attributes(data_dir), load_obj_info(data_dir))

    @classmethod
    def from_dict(
        cls,
        dataset: dict[str, Any],
        model_attr: dict[str, dict[str, Any]],
        obj_info: dict[str, dict[str, Any]] | None = None,
    ) -> GroundTruth:
        return cls(coco_from_dict(copy.deepcopy(dataset)), model_attr, obj_info)

    def subset(self, image_ids: Iterable[int]) -> GroundTruth:
        """The same GT restricted to some of its images (ids keep their values)."""
        keep = set(int(i) for i in image_ids)
        unknown = keep - set(self.image_ids)
        if unknown:
            raise ValueError(f"image ids {sorted(unknown)[:5]} are not images of this ground truth")
        dataset = self.coco.dataset
        sub = {
            **{k: v for k, v in dataset.items() if k not in ("images", "annotations")},
            "images": [i for i in dataset["images"] if i["id"] in keep],
            "annotations": [a for a in dataset.get("annotations", []) if a["image_id"] in keep],
        }
        return GroundTruth(coco_from_dict(copy.deepcopy(sub)), self.model_attr, self.obj_info)

    def annotations(self, image_id: int) -> list[dict[str, Any]]:
        return self.coco.imgToAnns.get(image_id, [])

    def model_attributes(self, image_id: int) -> dict[str, Any]:
        image = self.coco.imgs[image_id]
        key = str(model_id_of(image))
        if key not in self.model_attr:
            raise KeyError(f"model {key} of image {image['file_name']!r} is missing from urdf-attr.json")
        return self.model_attr[key]

    def diagonal(self, image_id: int) -> float:
        return float(self.model_attributes(image_id)["diameter"])

    def object_info(self, record: dict[str, Any]) -> dict[str, Any] | None:
        """The obj_info.json entry of a GT annotation (or a detection that carries its `object_key`); None for
        data without obj_info.json. A key missing from a dataset that has the file raises."""
        key = object_key_of(record)
        if self.obj_info is None or key is None:
            return None
        if key not in self.obj_info:
            raise KeyError(f"object_key {key!r} of image {record.get('image_id')} is missing from obj_info.json")
        return self.obj_info[key]

    def part_diagonal(self, annotation: dict[str, Any]) -> float:
        """The origin normaliser of one GT part: its object's diagonal (obj_info.json, as OPDMulti's evaluator
        looks it up by `object_key`), else the image's model diagonal (urdf-attr.json, as OPD's)."""
        info = self.object_info(annotation)
        if info is not None:
            return float(info["diagonal"])
        return self.diagonal(annotation["image_id"])


def check_predictions(predictions: Iterable[dict[str, Any]], gt: GroundTruth) -> list[dict[str, Any]]:
    """Validate prediction records; raises naming the first bad one."""
    out = list(predictions)
    known = set(gt.image_ids)
    for i, p in enumerate(out):
        check_prediction(p, f"prediction {i}")
        if p["image_id"] not in known:
            raise ValueError(f"prediction {i}: image_id {p['image_id']} is not an image of the ground truth")
    return out
