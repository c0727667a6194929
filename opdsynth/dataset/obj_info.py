"""`obj_info.json`, OPDMulti's per-object file: `object_key -> {object_pose [16], diagonal, min_bound, max_bound}`.

A scene writes its entries to `obj_info/<scene_id>.json` before its shard (the shard, written last, marks the scene
complete); `merge_obj_info` streams the entries of every scene that has a shard into `obj_info.json`, in shard
order, without holding them all. Datasets of single objects have no `obj_info/` and get no file. The reader
(reader.load_obj_info) reads it back.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from opdsynth.dataset.writer import DatasetPaths, atomic_open, atomic_write_json, shard_files

OBJ_INFO_NAME = "obj_info.json"


def obj_info_path(root: Path | str) -> Path:
    return Path(root) / OBJ_INFO_NAME


def scene_obj_info_path(root: Path | str, scene_id: int) -> Path:
    return Path(root) / "obj_info" / f"{scene_id}.json"


def write_scene_obj_info(root: Path | str, scene_id: int, entries: dict[str, dict[str, Any]]) -> None:
    atomic_write_json(scene_obj_info_path(root, scene_id), entries)


def merge_obj_info(root: Path | str) -> int | None:
    """Write obj_info.json from the per-scene files of the scenes that have a shard; the number of entries, or
    None (and nothing written) when the dataset has no per-scene files."""
    root = Path(root)
    if not (root / "obj_info").is_dir():
        return None
    path = obj_info_path(root)
    count = 0
    with atomic_open(path) as f:
        f.write("{")
        for shard in shard_files(DatasetPaths(root)):
            part = scene_obj_info_path(root, int(shard.stem)) if shard.stem.isdigit() else None
            if part is None or not part.is_file():
                continue
            for key, value in json.loads(part.read_text()).items():
                f.write(("," if count else "") + json.dumps(key) + ":" + json.dumps(value, separators=(",", ":")))
                count += 1
        f.write("}\n")
    return count
