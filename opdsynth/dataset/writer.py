"""Every on-disk path and every JSON record of a rendered dataset (see docs/dataset_format.md).

Per task (an object or a scene) a shard (`shards/<task id>.json`) holds its images and annotations with local ids; `merge_shards`
builds the split files from the shards, so a run can be resumed, sharded and merged.
"""

from __future__ import annotations

import json
import os
import pickle
import shutil
import struct
import zlib
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from zlib_ng import zlib_ng

from opdsynth.assets.manifest import SPLITS
from opdsynth.children import live_as_child, start_child, watch_parent
from opdsynth.dataset.records import PartAnnotation, col_major

CATEGORIES = [
    {"id": 1, "name": "drawer", "supercategory": "Container_parts"},
    {"id": 2, "name": "door", "supercategory": "Container_parts"},
    {"id": 3, "name": "lid", "supercategory": "Container_parts"},
]
SHARD_VERSION = 2  # 2: `task_id` and `content_hash`; version 1 named them `model_id` and `config_hash`
# version 1's names of shard keys, read as their new ones (a dataset made by opdsynth 0.1 resumes as complete)
SHARD_V1_KEYS = {"model_id": "task_id", "config_hash": "content_hash"}


@dataclass(frozen=True)
class DatasetPaths:
    root: Path

    def annotations(self, split: str) -> Path:
        return self.root / "annotations" / f"MotionNet_{split}.json"

    def image(self, split: str, stem: str) -> Path:
        return self.root / split / f"{stem}.png"

    def depth(self, stem: str) -> Path:
        return self.root / "depth" / f"{stem}_d.png"

    def depth_exact(self, stem: str) -> Path:
        """The exact depth of an image whose depth/ file has sensor noise (--randomize full)."""
        return self.root / "depth_exact" / f"{stem}_d.png"

    def shard(self, model_id: int) -> Path:
        return self.root / "shards" / f"{model_id}.json"

    @property
    def shards_dir(self) -> Path:
        return self.root / "shards"

    @property
    def tmp_dir(self) -> Path:
        return self.root / ".tmp"

    @property
    def urdf_attr(self) -> Path:
        return self.root / "urdf-attr.json"

    @property
    def report(self) -> Path:
        return self.root / "report.json"


def write_error(path: Path, e: OSError) -> OSError:
    """`e` as 'could not write PATH: <the OS's reason>' (No space left on device, Permission denied, ...), errno
    kept: a write's OSError names neither the file nor, from cv2, the reason."""
    reason = e.strerror or (os.strerror(e.errno) if e.errno else str(e))
    return OSError(e.errno, f"could not write {path}: {reason}")


@contextmanager
def atomic_open(path: Path):
    """A text file that appears at `path` complete or not at all: written beside it, synced, renamed; on an
    OSError the temporary file goes and the error names `path` and the reason."""
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    try:
        with open(tmp, "w") as f:
            yield f
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except OSError as e:
        tmp.unlink(missing_ok=True)
        raise write_error(path, e) from None
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


def atomic_write_text(path: Path, text: str) -> None:
    with atomic_open(path) as f:
        f.write(text)


def atomic_write_json(path: Path, obj) -> None:
    atomic_write_text(path, json.dumps(obj, separators=(",", ":")) + "\n")


PNG_ROW_FILTERS = {"none": 0, "sub": 1, "up": 2}  # PNG filter types, one for every row of an image
_PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"


def _png_chunk(kind: bytes, data: bytes) -> bytes:
    return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(data, zlib.crc32(kind)))


def deflate(data: bytes, level: int) -> bytes:
    """A zlib stream of `data` at `level` (0 stores), made by zlib-ng (the `zlib-ng` package): 2.5-3x faster than
    zlib here on rendered images (0.41 against 1.05 ms for a 256 x 256 colour image at level 1, docs/scaling.md),
    and about a quarter larger at level 1, whose Huffman codes are fixed. Any zlib decodes it. Its stream depends
    on the input, the level and zlib-ng's version only: zlib-ng clears its hash table and chains and zeroes the
    window beyond the data before it reads them, as zlib does, so reused memory cannot change a byte (unlike
    ISA-L's deflate, which in renderer processes, whose allocator keeps and reuses freed memory, gave the same
    rows other bytes from one process to the next; tests/test_png_writer.py checks zlib-ng across processes)."""
    if not isinstance(level, int) or not 0 <= level <= 9:
        raise ValueError(
            f"PNG compression {level!r}: expected a deflate level 0-9 (0 stores, 1 fastest, 9 smallest)"
        )
    return zlib_ng.compress(data, level)


def encode_png(image: np.ndarray, compression: int, row_filter: str = "up") -> bytes:
    """A PNG of a uint8 H x W x 3 (RGB), uint8 H x W or uint16 H x W (grey) image, every row with `row_filter`.
    Lossless: PIL, cv2 and libpng decode it to `image` exactly (tests/test_png_writer.py)."""
    if row_filter not in PNG_ROW_FILTERS:
        raise ValueError(f"PNG row filter {row_filter!r}: expected one of {', '.join(PNG_ROW_FILTERS)}")
    if image.ndim == 3 and image.shape[2] == 3 and image.dtype == np.uint8:
        colour_type, bit_depth, bpp = 2, 8, 3
    elif image.ndim == 2 and image.dtype in (np.uint8, np.uint16):
        colour_type, bit_depth, bpp = 0, 8 * image.itemsize, image.itemsize
    else:
        raise ValueError(
            f"PNG of a {image.dtype} image of shape {image.shape}: expected uint8 H x W x 3 (RGB), "
            "uint8 H x W or uint16 H x W"
        )
    h, w = image.shape[:2]
    rows = np.ascontiguousarray(image, dtype=image.dtype.newbyteorder(">")).view(np.uint8).reshape(h, w * bpp)
    raw = np.empty((h, w * bpp + 1), np.uint8)  # each row: its filter type, then its filtered bytes
    raw[:, 0] = PNG_ROW_FILTERS[row_filter]
    if row_filter == "none":
        raw[:, 1:] = rows
    elif row_filter == "up":  # byte minus the byte above, modulo 256; the first row has none above
        raw[0, 1:] = rows[0]
        np.subtract(rows[1:], rows[:-1], out=raw[1:, 1:])
    else:  # sub: byte minus the byte of the pixel to its left
        raw[:, 1 : 1 + bpp] = rows[:, :bpp]
        np.subtract(rows[:, bpp:], rows[:, :-bpp], out=raw[:, 1 + bpp :])
    header = struct.pack(">IIBBBBB", w, h, bit_depth, colour_type, 0, 0, 0)
    return b"".join(
        (
            _PNG_SIGNATURE,
            _png_chunk(b"IHDR", header),
            _png_chunk(b"IDAT", deflate(raw.data, compression)),
            _png_chunk(b"IEND", b""),
        )
    )


def _write_png(path: Path, image: np.ndarray, compression: int, row_filter: str) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    try:
        png = encode_png(image, compression, row_filter)
    except ValueError as e:
        raise ValueError(f"could not encode {path} as PNG: {e}") from None
    try:
        with open(path, "wb") as f:
            f.write(png)
    except OSError as e:
        path.unlink(missing_ok=True)  # no truncated PNG left behind
        raise write_error(path, e) from None


def write_rgb_png(path: Path, rgb: np.ndarray, compression: int, row_filter: str = "none") -> None:
    """Colour, by default with no row filter: on rendered images (flat backgrounds, composites on photos) it is
    faster and smaller than 'up' or 'sub' (docs/scaling.md). Images through the camera's effects (noise,
    vignetting, JPEG) take `CAMERA_RGB_ROW_FILTER`."""
    _write_png(path, rgb, compression, row_filter)


# The row filter of colour images after render/camera_effects.py: their smooth gradients (vignetting, a tone
# curve) and grain leave rows alike but no run of equal bytes, so differences to the row above compress better:
# with zlib-ng at level 1, 0.60 against 0.73 CPU ms and 60 against 70 KiB per 256 x 256 image (docs/scaling.md)
CAMERA_RGB_ROW_FILTER = "up"


def depth_to_mm(depth_m: np.ndarray) -> np.ndarray:
    return np.clip(np.round(depth_m * 1000.0), 0, 65535).astype(np.uint16)


def write_depth_png(path: Path, depth_m: np.ndarray, compression: int) -> None:
    """Exact depth, uint16 millimetres, 'up' filtered: smooth surfaces make small differences between rows."""
    _write_png(path, depth_to_mm(depth_m), compression, "up")


def write_sensor_depth_png(path: Path, depth_mm: np.ndarray, compression: int) -> None:
    """Depth with sensor noise, uint16 millimetres: no row filter, since its values repeat along a row (steps of
    a quantised disparity) and differences of them do not: a fifth faster and smaller than 'up'
    (render/depth_noise.py)."""
    if depth_mm.dtype != np.uint16:
        raise ValueError(f"sensor depth for {path}: expected uint16 millimetres, got {depth_mm.dtype}")
    _write_png(path, depth_mm, compression, "none")


def image_record(
    local_id: int,
    stem: str,
    size: int,
    fov_deg: float,
    K: np.ndarray,
    T_world_cam: np.ndarray,
    category: str,
    diagonal: float,
    seed: int,
    view,
    extra: dict,
) -> dict:
    return {
        "id": local_id,
        "file_name": f"{stem}.png",
        "depth_file_name": f"{stem}_d.png",
        "width": size,
        "height": size,
        "label": category,
        "camera": {
            "intrinsic": {"fov": float(fov_deg), "aspect": 1.0, "matrix": col_major(K)},
            "extrinsic": {"matrix": col_major(T_world_cam), "position": [float(v) for v in T_world_cam[:3, 3]]},
            "viewpoint": {
                "azimuth_deg": view.azimuth_deg,
                "elevation_deg": view.elevation_deg,
                "distance_scale": view.distance_scale,
                "distance_m": view.distance_m,
                "mode": view.mode,
            },
        },
        "object_pose": col_major(np.eye(4)),
        "diagonal": float(diagonal),
        "seed": int(seed),
        "opdsynth": extra,
        "license": 0,
        "coco_url": "",
        "flickr_url": "",
        "date_captured": "",
    }


def annotation_record(local_id: int, image_id: int, ann: PartAnnotation, size: int) -> dict:
    m = ann.motion
    return {
        "id": local_id,
        "image_id": image_id,
        "category_id": ann.category_id,
        "iscrowd": 0,
        "area": float(ann.area),
        "bbox": list(ann.bbox),
        "segmentation": ann.segmentation,
        "width": size,
        "height": size,
        "motion": {
            "partId": str(m.part_id),
            "label": m.label,
            "type": m.type,
            "current_axis": list(m.axis_cam),
            "current_origin": list(m.origin_cam),
            "initial_axis": list(m.initial_axis_cam),
            "initial_origin": list(m.initial_origin_cam),
            "axis_obj": list(m.axis_obj),
            "origin_obj": list(m.origin_obj),
            "initial_axis_obj": list(m.initial_axis_obj),
            "initial_origin_obj": list(m.initial_origin_obj),
            "axis_anocs": list(m.axis_anocs),
            "origin_anocs": list(m.origin_anocs),
            "initial_axis_anocs": list(m.initial_axis_anocs),
            "initial_origin_anocs": list(m.initial_origin_anocs),
            "rangeMin": m.range_min,
            "rangeMax": m.range_max,
            "value": m.value,
            "closedValue": m.closed_value,
            "isClosed": bool(abs(m.value - m.closed_value) < 1e-9),
            "openness": float((m.value - m.closed_value) / (m.open_value - m.closed_value)),
            "pixel_count": ann.pixel_count,
        },
    }


def shard_files(paths: DatasetPaths) -> list[Path]:
    """The shard files in merge order: by model id (names that are not ids first, in directory order)."""
    if not paths.shards_dir.is_dir():
        return []
    return sorted(paths.shards_dir.glob("*.json"), key=lambda p: int(p.stem) if p.stem.isdigit() else -1)


def read_shard(path: Path) -> dict:
    """A shard, with the keys of version 1 under their version-2 names (SHARD_V1_KEYS)."""
    try:
        shard = json.loads(path.read_text())
    except json.JSONDecodeError as e:
        raise ValueError(
            f"shard {path} is corrupt ({e}); delete it and rerun the render to redo that object"
        ) from None
    return {SHARD_V1_KEYS.get(k, k): v for k, v in shard.items()}


def read_shards(paths: DatasetPaths) -> list[dict]:
    return [read_shard(p) for p in shard_files(paths)]


@dataclass(frozen=True)
class MergeCounts:
    images: dict[str, int]  # per split
    annotations: dict[str, int]


_JSON = json.JSONEncoder(separators=(",", ":"))  # what atomic_write_json writes, record by record
# Ids are known only once every file name is: records are encoded with these in their place (JSON strings that
# no rendered record holds), then the ids are put in their place as text.
_ID, _IMAGE_ID = "\x00opdsynth:id\x00", "\x00opdsynth:image_id\x00"
_ID_B, _IMAGE_ID_B = _JSON.encode(_ID).encode(), _JSON.encode(_IMAGE_ID).encode()


def merge_shards(root: Path, workers: int | None = None) -> MergeCounts:
    """Build annotations/MotionNet_{split}.json and urdf-attr.json from the shards; returns the counts per split.

    Image ids are 1..N in sorted file-name order per split; annotation ids follow in the same order.
    Streamed, so that memory does not grow with the dataset: each shard is read once and its records, encoded,
    go to spill files per split (next to the output, as large as it) while only each image's file name and
    spill offset stay in memory; each split file is then written in file-name order from the spill. The bytes
    are those of `atomic_write_json` on the whole COCO dict. Decoding and encoding the records is nearly all the
    time: `workers` processes (default: the cores this process may use, one per 32 shards at most) share it, each
    a contiguous slice of the shards.
    """
    paths = DatasetPaths(Path(root))
    files = shard_files(paths)
    if workers is None:
        workers = min(len(os.sched_getaffinity(0)), len(files) // 32)  # a process start-up must pay for itself
    n = max(1, min(workers, len(files)))
    slices = [files[k * len(files) // n : (k + 1) * len(files) // n] for k in range(n)]
    spill_dir = paths.root / f".merge.{os.getpid()}"
    spill_dir.mkdir(parents=True, exist_ok=True)
    try:
        spilled = [_spill_shards(files, spill_dir, 0)] if n == 1 else _spill_in_processes(slices, spill_dir)
        attrs = {}
        for _, part_attrs in spilled:
            attrs.update(part_attrs)
        counts = MergeCounts({}, {})
        for split in SPLITS:
            # by file name; ties in shard order (slices are in order), then in the shard's own order
            keys = sorted((name, part, *rest) for part, (k, _) in enumerate(spilled) for name, *rest in k[split])
            n_images, n_anns = _write_split(paths.annotations(split), split, keys, spill_dir, n)
            counts.images[split], counts.annotations[split] = n_images, n_anns
    finally:
        shutil.rmtree(spill_dir, ignore_errors=True)
    atomic_write_json(paths.urdf_attr, dict(sorted(attrs.items(), key=lambda kv: int(kv[0]))))
    return counts


def _encoded(record: dict, path: Path, **markers: str) -> bytes:
    text = _JSON.encode({**record, **markers}).encode()  # ASCII: the encoder escapes the rest
    if any(text.count(m) != 1 for m in (_ID_B, _IMAGE_ID_B)[: len(markers)]):
        raise ValueError(f"shard {path}: a string in it is opdsynth's merge placeholder {_ID!r} or {_IMAGE_ID!r}")
    return text


def _spill_shards(files: list[Path], spill_dir: Path, part: int) -> tuple[dict[str, list[tuple]], dict]:
    """Encode the records of these shards into `<split>.<part>` spill files. Returns per split (file name, order,
    offset, length) of each image's chunk (its record, then its annotations' records, one per line), and the
    urdf attributes of every shard."""
    keys: dict[str, list[tuple]] = {split: [] for split in SPLITS}
    offsets = dict.fromkeys(SPLITS, 0)
    attrs = {}
    spills = {split: open(spill_dir / f"{split}.{part}", "wb") for split in SPLITS}
    try:
        for path in files:
            shard = read_shard(path)
            attrs[str(shard["task_id"])] = shard["urdf_attr"]
            split = shard["split"]
            if split not in spills:
                continue
            anns_by_image: dict[int, list[dict]] = {}
            for a in shard["annotations"]:
                anns_by_image.setdefault(a["image_id"], []).append(a)
            for img in shard["images"]:
                lines = [_encoded(img, path, id=_ID)]
                lines += [_encoded(a, path, id=_ID, image_id=_IMAGE_ID) for a in anns_by_image.get(img["id"], [])]
                chunk = b"\n".join(lines)  # encoded JSON has no raw newline
                spills[split].write(chunk)
                keys[split].append((img["file_name"], len(keys[split]), offsets[split], len(chunk)))
                offsets[split] += len(chunk)
    finally:
        for f in spills.values():
            f.close()
    return keys, attrs


def _spill_in_processes(slices: list[list[Path]], spill_dir: Path) -> list[tuple]:
    """`_spill_shards` of each slice in a process of its own, each answering on a pipe of its own: a process that
    dies (killed, out of memory) ends the merge with an error that says so, never a wait. The split files are
    written only after every spill, each by atomic rename, so they are then left as they were."""
    import multiprocessing as mp
    import threading
    from multiprocessing.connection import wait

    ctx = mp.get_context("spawn")
    main = threading.current_thread() is threading.main_thread()
    procs, conns = [], []
    try:
        for part, files in enumerate(slices):
            receive_end, send_end = ctx.Pipe(duplex=False)
            args = (send_end, files, spill_dir, part, os.getpid(), main)
            procs.append(ctx.Process(target=_spill_worker, args=args, daemon=True))
            conns.append(receive_end)
            start_child(procs[-1])
            send_end.close()  # the child's copy is then the only one: its death is EOF here
        spilled: list = [None] * len(slices)
        waiting = {conn: part for part, conn in enumerate(conns)}
        while waiting:
            for conn in wait(list(waiting)):
                part = waiting.pop(conn)
                try:
                    status, value = conn.recv()
                except (EOFError, OSError):
                    procs[part].join()
                    first, last = slices[part][0].name, slices[part][-1].name
                    raise RuntimeError(
                        f"a merge process died (exit code {procs[part].exitcode}) on shards {first} to {last}; "
                        f"the split files are as they were: run `opdsynth merge {spill_dir.parent}` again"
                    ) from None
                if status == "error":
                    raise value
                spilled[part] = value
        return spilled
    finally:
        for proc in procs:
            if proc.pid is not None:  # started
                proc.kill()
                proc.join()
        for conn in conns:
            conn.close()


def _spill_worker(conn, files: list[Path], spill_dir: Path, part: int, parent_pid: int, main: bool) -> None:
    live_as_child(parent_pid, die_with_parent=main)
    watch_parent(parent_pid)
    try:
        answer = ("ok", _spill_shards(files, spill_dir, part))
    except Exception as e:  # noqa: BLE001 - raised again in the parent, which reports it
        answer = ("error", e)
    try:
        conn.send(answer)
    except (TypeError, AttributeError, pickle.PicklingError):  # an exception that does not pickle
        conn.send(("error", RuntimeError(f"{type(answer[1]).__name__}: {answer[1]}")))


def _write_split(path: Path, split: str, keys: list[tuple], spill_dir: Path, parts: int) -> tuple[int, int]:
    header = {
        "info": {"description": "opdsynth", "version": "1", "format": "docs/dataset_format.md"},
        "licenses": [{"id": 0, "name": "see the asset licenses"}],
        "categories": CATEGORIES,
    }
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    n_anns = 0
    spills = [open(spill_dir / f"{split}.{part}", "rb") for part in range(parts)]
    try:
        with open(tmp, "wb") as f, open(spill_dir / "annotations", "w+b") as anns_f:
            f.write(_JSON.encode(header)[:-1].encode() + b',"images":[')
            for image_id, (_, part, _, offset, length) in enumerate(keys, start=1):
                spills[part].seek(offset)
                img, *anns = spills[part].read(length).split(b"\n")
                image_id_b = str(image_id).encode()
                f.write((b"," if image_id > 1 else b"") + img.replace(_ID_B, image_id_b))
                for a in anns:
                    n_anns += 1
                    a = a.replace(_ID_B, str(n_anns).encode()).replace(_IMAGE_ID_B, image_id_b)
                    anns_f.write((b"," if n_anns > 1 else b"") + a)
            f.write(b'],"annotations":[')
            anns_f.seek(0)
            shutil.copyfileobj(anns_f, f)
            f.write(b"]}\n")
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    finally:
        for spill in spills:
            spill.close()
        tmp.unlink(missing_ok=True)
    return len(keys), n_anns
