"""What a dataset run writes about itself, for objects and scenes alike: the result of one task (one object or
one scene), the files a shard lists, and where report.json goes. (batch/tasks.py decides from these whether a
task is complete.)
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from opdsynth.dataset.reader import image_files
from opdsynth.dataset.writer import SHARD_VERSION, DatasetPaths, read_shard

OBJECT, SCENE = "object", "scene"  # the kinds of task and of run, spelled once (report.json's `kind`)
TASK_KINDS = (OBJECT, SCENE)


@dataclass(frozen=True)
class TaskResult:
    """One task's outcome, as every executor yields it and report.json's `per_task` lists it."""

    kind: str  # one of TASK_KINDS
    task_id: int  # the model id of an object, the scene id of a scene
    category: str  # the object's category; "Scene" for a scene
    ok: bool
    images: int = 0
    annotations: int = 0
    renders: int = 0
    error: str | None = None
    seconds: float = 0.0
    render_s: float = 0.0
    encode_s: float = 0.0
    skipped: bool = False  # already complete under the same content hash
    peak_rss_mb: float = 0.0  # of the process that rendered it
    pid: int = 0  # the process that rendered it (one per worker)
    node: str = ""  # the host it ran on; under Ray "host/<Ray node id>"
    start_unix_s: float = 0.0  # when that process began the task, wall clock
    end_unix_s: float = 0.0
    lavapipe_threads: int = 0  # LP_NUM_THREADS in that process; 0 = unset (lavapipe takes one per core)
    reason: str | None = None  # coverage reason of a failure when known at the source (else from `error`)
    notes: tuple[str, ...] = ()  # what planning had to give up (scenes: a blocked opening, a skipped object)


@dataclass(frozen=True)
class TaskOutput:
    """What a task's render gives the batch layer: its result and the shard that lists the files it staged (None:
    nothing to commit, e.g. an object with no part in view); batch/staging.py commits them."""

    result: TaskResult
    shard: dict | None = None


def shard_record(
    task_id: int,
    category: str,
    split: str,
    content_hash: str,
    seed: int,
    images: list[dict],
    annotations: list[dict],
    attrs: tuple[float, list[float], list[float]],
    renders: int,
    **extra,
) -> dict:
    """A task's shard: its images and annotations (ids local to it, renumbered by the merge), its urdf-attr entry
    `attrs` (diameter, min_bound, max_bound) and the content hash that marks it complete; `extra` fields last."""
    diameter, lo, hi = attrs
    return {
        "version": SHARD_VERSION,
        "task_id": task_id,
        "category": category,
        "split": split,
        "content_hash": content_hash,
        "seed": seed,
        "images": images,
        "annotations": annotations,
        "urdf_attr": {"diameter": diameter, "min_bound": list(lo), "max_bound": list(hi)},
        "renders": renders,
        **extra,
    }


def shard_listed_files(root: Path | str, shard: dict) -> list[Path]:
    """The files a shard lists besides itself: each image, its depth, and its exact depth when one was kept."""
    return [p for img in shard.get("images", []) for p in image_files(Path(root), shard["split"], img)]


def read_shard_or_none(root: Path | str, task_id: int) -> dict | None:
    """A task's shard, or None when it is missing or unreadable (a run cut short)."""
    try:
        return read_shard(DatasetPaths(Path(root)).shard(task_id))
    except (OSError, ValueError):  # read_shard's ValueError: a corrupt shard
        return None


def report_path(root: Path | str, shard: tuple[int, int] | None = None) -> Path:
    """report.json, or report.shard<i>of<n>.json of a `--shard i/n` run."""
    root = Path(root)
    return DatasetPaths(root).report if shard is None else root / f"report.shard{shard[0]}of{shard[1]}.json"
