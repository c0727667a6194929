"""The streamed `merge_shards` writes the bytes of the simple in-memory merge (the whole COCO dict through
atomic_write_json), on shards with the awkward cases: shared file names, interleaved names, non-ASCII text,
orphan annotations, splits that are empty or unknown, a shard name that is not a model id."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from opdsynth.assets.manifest import SPLITS
from opdsynth.dataset import writer
from opdsynth.dataset.writer import (
    CATEGORIES,
    SHARD_VERSION,
    DatasetPaths,
    atomic_write_json,
    merge_shards,
    read_shards,
)


def in_memory_merge(root: Path) -> dict[str, tuple[int, int]]:
    """The merge as it was before streaming: every shard in memory, one json.dumps per split file."""
    paths = DatasetPaths(root)
    shards = read_shards(paths)
    counts = {}
    for split in SPLITS:
        entries = []
        for shard in shards:
            if shard["split"] != split:
                continue
            anns_by_image: dict[int, list[dict]] = {}
            for a in shard["annotations"]:
                anns_by_image.setdefault(a["image_id"], []).append(a)
            entries.extend((img, anns_by_image.get(img["id"], [])) for img in shard["images"])
        entries.sort(key=lambda e: e[0]["file_name"])
        images, annotations = [], []
        for image_id, (img, anns) in enumerate(entries, start=1):
            images.append({**img, "id": image_id})
            for a in anns:
                annotations.append({**a, "id": len(annotations) + 1, "image_id": image_id})
        coco = {
            "info": {"description": "opdsynth", "version": "1", "format": "docs/dataset_format.md"},
            "licenses": [{"id": 0, "name": "see the asset licenses"}],
            "categories": CATEGORIES,
            "images": images,
            "annotations": annotations,
        }
        atomic_write_json(paths.annotations(split), coco)
        counts[split] = (len(images), len(annotations))
    attrs = {str(s["task_id"]): s["urdf_attr"] for s in shards}
    atomic_write_json(paths.urdf_attr, dict(sorted(attrs.items(), key=lambda kv: int(kv[0]))))
    return counts


def _shard(model_id: int, split: str, names: list[str], anns_per_image: int, label: str = "Table") -> dict:
    images = [
        {"id": k + 1, "file_name": f"{n}.png", "label": label, "camera": {"m": [0.1 * k, 1e-17, -3.0]}, "x": None}
        for k, n in enumerate(names)
    ]
    anns = [
        {"id": len(names) * a + k + 1, "image_id": k + 1, "segmentation": [[1.25, 2.5, 3.0 + a]], "area": 2.0}
        for a in range(anns_per_image)
        for k in range(len(names))
    ]  # grouped by part, not by image: the merge reorders them by image
    return {
        "version": SHARD_VERSION,
        "task_id": model_id,
        "split": split,
        "images": images,
        "annotations": anns,
        "urdf_attr": {"diameter": float(model_id), "min_bound": [0, 0, 0], "max_bound": [1, 1, 1]},
    }


def _write_awkward_shards(root: Path) -> None:
    shards_dir = DatasetPaths(root).shards_dir
    shards = {
        "7": _shard(7, "train", ["7-1-2-0", "7-0-0", "7-0-0+bg1"], 2, label="Tür ø"),
        "70": _shard(70, "train", ["70-0-1", "70-0-0"], 1),
        "100": _shard(100, "train", ["7-0-0", "8-0-0"], 3),  # a name shared with shard 7, names interleaved
        "8": _shard(8, "valid", ["8-0-0"], 0),
        "9": _shard(9, "nosuchsplit", ["9-0-0"], 1),  # not merged into any split, its urdf_attr still is
        "extra": _shard(70, "valid", ["a-0-0"], 1),  # not a model id: first in order; model 70 again
    }
    shards["70"]["annotations"].append({"id": 99, "image_id": 42, "segmentation": [], "area": 0.0})  # orphan
    for stem, shard in shards.items():
        atomic_write_json(shards_dir / f"{stem}.json", shard)


def _outputs(root: Path) -> dict[str, bytes]:
    paths = DatasetPaths(root)
    return {p.name: p.read_bytes() for p in [*(paths.annotations(s) for s in SPLITS), paths.urdf_attr]}


@pytest.mark.parametrize("workers", [1, 3])  # 3: slices of two shards; shards 7 and 100 share a name
def test_streamed_merge_writes_the_in_memory_bytes(tmp_path, workers):
    _write_awkward_shards(tmp_path)
    expected_counts = in_memory_merge(tmp_path)
    expected = _outputs(tmp_path)
    for p in DatasetPaths(tmp_path).root.glob("annotations/*"):
        p.unlink()
    counts = merge_shards(tmp_path, workers=workers)
    assert _outputs(tmp_path) == expected
    assert {s: (counts.images[s], counts.annotations[s]) for s in SPLITS} == expected_counts
    train = json.loads(expected["MotionNet_train.json"])
    assert [i["file_name"] for i in train["images"]][:3] == ["7-0-0+bg1.png", "7-0-0.png", "7-0-0.png"]
    assert expected_counts["test"] == (0, 0) and expected_counts["valid"] == (2, 1)
    assert not [p.name for p in tmp_path.rglob(".*")]  # spill folder and temporary files removed


def test_a_string_that_is_the_id_placeholder_is_refused_and_leaves_the_old_files(tmp_path):
    _write_awkward_shards(tmp_path)
    merge_shards(tmp_path)
    before = _outputs(tmp_path)
    shard_path = DatasetPaths(tmp_path).shards_dir / "8.json"
    shard = json.loads(shard_path.read_text())
    shard["images"][0]["label"] = writer._ID
    atomic_write_json(shard_path, shard)
    with pytest.raises(ValueError, match=r"8\.json: a string in it is opdsynth's merge placeholder"):
        merge_shards(tmp_path)
    assert _outputs(tmp_path) == before
    assert not [p.name for p in tmp_path.rglob(".*")]  # spill folder and temporary files removed


def test_a_corrupt_shard_names_itself(tmp_path):
    _write_awkward_shards(tmp_path)
    (DatasetPaths(tmp_path).shards_dir / "70.json").write_text('{"images": [')
    with pytest.raises(ValueError, match=r"shard .*70\.json is corrupt"):
        merge_shards(tmp_path)
