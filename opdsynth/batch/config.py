"""What a run is asked to do: plain records, light to import (the CLI builds its options from their defaults).

A run (RunConfig) renders one kind of job (`RunConfig.job`): the objects one by one (ObjectsJob), or rooms of them
(ScenesJob). A kind (the JobKind protocol) knows its name, the render settings it reads, how many tasks it makes,
the renderer its tasks need and how to make them (batch/jobs.py); the runner asks it and never branches on it.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, ClassVar, Protocol

from opdsynth.dataset.runs import OBJECT, SCENE
from opdsynth.render.plan import RenderConfig
from opdsynth.scenes.records import FIRST_SCENE_ID, SCENE_RENDER_READS, SceneConfig

if TYPE_CHECKING:
    from opdsynth.assets.manifest import Manifest
    from opdsynth.batch.jobs import Job

EXECUTORS = ("local", "ray")
DEMO_COUNT = 11  # one object of each category


class JobKind(Protocol):
    """One kind of run: what its tasks are and what of the run's settings it reads."""

    name: ClassVar[str]  # its tasks' kind, one of dataset.runs.TASK_KINDS: report.json's `kind`

    @classmethod
    def reads(cls, setting: str) -> bool:
        """Whether it reads the render setting `setting` (a RenderConfig field, or a dotted part of one)."""
        ...

    def expected_tasks(self, objects: int) -> int:
        """Its tasks, at most, from `objects` objects (0: unknown), before a --shard slice."""
        ...

    def warm_spec(self):
        """The renderer spec its tasks render with (a worker started ahead makes that renderer)."""
        ...

    def make(self, seed: int, manifest: Manifest, root: Path, out: Path, shard: tuple[int, int] | None) -> Job:
        """Its tasks over the manifest's objects (`root`: their data root) into `out`, the `shard` slice of them."""
        ...


@dataclass(frozen=True)
class ObjectsJob:
    """`render` without --scenes: every resolved object alone, under `render`, composited over the backgrounds
    of the folder `backgrounds` (None: the bundled ones). It reads every render setting."""

    render: RenderConfig = field(default_factory=RenderConfig)
    backgrounds: Path | None = None

    name: ClassVar[str] = OBJECT

    @classmethod
    def reads(cls, setting: str) -> bool:
        return True

    def expected_tasks(self, objects: int) -> int:
        return objects

    def warm_spec(self):
        from opdsynth.batch.jobs import object_warm_spec

        return object_warm_spec(self.render, self.backgrounds)

    def make(self, seed, manifest, root, out, shard) -> Job:
        from opdsynth.batch.jobs import object_job

        return object_job(self.render, self.backgrounds, seed, manifest, root, out, shard)


@dataclass(frozen=True)
class ScenesJob:
    """`render --scenes N`: N rooms of several of the resolved objects, ids first_id, first_id + 1, ... It reads
    of the render settings (`config.render`) only SCENE_RENDER_READS (scenes/records.py; a part of one it does not
    name is not read: `randomize.environment`, since a room's walls hide an environment map)."""

    config: SceneConfig = field(default_factory=SceneConfig)
    count: int = 1
    first_id: int = FIRST_SCENE_ID

    name: ClassVar[str] = SCENE

    def __post_init__(self) -> None:
        if self.count < 1:
            raise ValueError(f"scenes: count {self.count}: need 1 or more")

    @classmethod
    def reads(cls, setting: str) -> bool:
        return setting in SCENE_RENDER_READS

    def expected_tasks(self, objects: int) -> int:
        return self.count

    def warm_spec(self):
        from opdsynth.batch.jobs import scene_warm_spec

        return scene_warm_spec(self.config)

    def make(self, seed, manifest, root, out, shard) -> Job:
        from opdsynth.batch.jobs import scene_job

        ids = range(self.first_id, self.first_id + self.count)
        return scene_job(self.config, ids, seed, manifest, root, out, shard)


JOB_KINDS = (ObjectsJob, ScenesJob)


def object_ids(objects: str) -> tuple[int, ...] | None:
    """The model ids of `--objects` (comma- or space-separated); None for 'demo' and 'all'."""
    if objects in ("demo", "all"):
        return None
    try:
        return tuple(int(t) for t in objects.replace(",", " ").split())
    except ValueError:
        raise ValueError(f"--objects {objects!r}: expected 'demo', 'all' or integer model ids") from None


@dataclass(frozen=True)
class RunConfig:
    """One run: its job (what it renders: ObjectsJob or ScenesJob), the objects it draws on, and how it runs."""

    out: Path
    job: ObjectsJob | ScenesJob = field(default_factory=ObjectsJob)
    data_root: Path | None = None
    manifest: Path | None = None
    objects: str = "demo"  # demo | all | comma-separated ids
    seed: int = 0
    workers: int = 0  # 0: render in this process
    executor: str = "local"
    ray_address: str | None = None
    shard: tuple[int, int] | None = None  # (i, n): the i-th of n slices, 0-based
    force: bool = False
    timeout_s: float | None = 900.0
    retries: int = 1  # more attempts of a task whose renderer process died (local workers)
    demo_count: int = DEMO_COUNT
    merge: bool = True
    wait_s: float = 0.0  # how long to wait for another live run that holds `out` (0: refuse at once)

    def __post_init__(self) -> None:
        if not isinstance(self.job, JOB_KINDS):
            raise ValueError(f"job {self.job!r}: expected one of {', '.join(k.__name__ for k in JOB_KINDS)}")
        if self.executor not in EXECUTORS:
            raise ValueError(f"executor {self.executor!r}; valid: {EXECUTORS}")
        if self.retries < 0:
            raise ValueError(f"retries {self.retries}: need 0 or more")
        if self.wait_s < 0:
            raise ValueError(f"wait {self.wait_s}: need 0 or more seconds")
        if self.shard is not None and not 0 <= self.shard[0] < self.shard[1]:
            raise ValueError(f"shard {self.shard[0]}/{self.shard[1]}: need 0 <= I < N")
        object_ids(self.objects)  # its error names the value
        if self.objects == "demo" and (self.data_root or self.manifest):
            raise ValueError(
                "--objects demo renders opdsynth's own objects: drop --data-root/--manifest, "
                "or pass --objects all or a list of ids"
            )
