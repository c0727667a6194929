"""What a run is asked to do (RunConfig, ScenesJob): plain records, light to import (the CLI builds its options
from their defaults)."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

from opdsynth.render.plan import RenderConfig
from opdsynth.scenes.records import FIRST_SCENE_ID, SceneConfig

EXECUTORS = ("local", "ray")
DEMO_COUNT = 11  # one object of each category


@dataclass(frozen=True)
class ScenesJob:
    """`render --scenes N`: N rooms of several of the resolved objects, ids first_id, first_id + 1, ..."""

    config: SceneConfig = field(default_factory=SceneConfig)
    count: int = 1
    first_id: int = FIRST_SCENE_ID

    def __post_init__(self) -> None:
        if self.count < 1:
            raise ValueError(f"scenes: count {self.count}: need 1 or more")


@dataclass(frozen=True)
class RunConfig:
    """One run. `render` and `backgrounds` are what an object run reads; `scenes` makes it a scene run, which reads
    its SceneConfig instead (and refuses the object settings)."""

    out: Path
    render: RenderConfig = field(default_factory=RenderConfig)
    scenes: ScenesJob | None = None
    data_root: Path | None = None
    manifest: Path | None = None
    objects: str = "demo"  # demo | all | comma-separated ids
    seed: int = 0
    workers: int = 0  # 0: render in this process
    executor: str = "local"
    ray_address: str | None = None
    shard: tuple[int, int] | None = None  # (i, n): the i-th of n slices, 0-based
    backgrounds: Path | None = None
    force: bool = False
    timeout_s: float | None = 900.0
    retries: int = 1  # more attempts of a task whose renderer process died (local workers)
    demo_count: int = DEMO_COUNT
    merge: bool = True

    def __post_init__(self) -> None:
        if self.executor not in EXECUTORS:
            raise ValueError(f"executor {self.executor!r}; valid: {EXECUTORS}")
        if self.retries < 0:
            raise ValueError(f"retries {self.retries}: need 0 or more")
        if self.shard is not None and not 0 <= self.shard[0] < self.shard[1]:
            raise ValueError(f"shard {self.shard[0]}/{self.shard[1]}: need 0 <= I < N")
        if self.scenes is not None and (self.render != RenderConfig() or self.backgrounds is not None):
            raise ValueError(
                "a scene run reads its SceneConfig (scenes.config.render), not RunConfig.render or backgrounds"
            )
        if self.objects == "demo" and (self.data_root or self.manifest):
            raise ValueError(
                "--objects demo renders opdsynth's own objects: drop --data-root/--manifest, "
                "or pass --objects all or a list of ids"
            )
