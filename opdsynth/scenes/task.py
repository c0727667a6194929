"""One scene as a batch task (the protocol of batch/tasks.py): its content hash, its renderer, its files.

The content hash covers exactly what changes a scene's bytes: the scene config (with only the render settings a
scene reads, `SCENE_RENDER_READS`), the seed, the scene id and the object pool it draws from.
"""

from __future__ import annotations

import hashlib
import json
from collections.abc import Sequence
from dataclasses import asdict, dataclass, replace
from pathlib import Path
from typing import ClassVar

from opdsynth.assets.manifest import ObjectRecord
from opdsynth.dataset.obj_info import scene_obj_info_path
from opdsynth.dataset.runs import SCENE, TaskOutput, TaskResult, shard_listed_files
from opdsynth.render.plan import RenderConfig
from opdsynth.scenes.camera import CameraSpec
from opdsynth.scenes.geometry import ObjectGeometry
from opdsynth.scenes.pipeline import SCENE_LABEL, render_scene
from opdsynth.scenes.plan import plan_scene
from opdsynth.scenes.records import SCENE_RENDER_READS, SceneConfig, ScenePlan


def pool_hash(records: Sequence[ObjectRecord], geometry: dict[int, ObjectGeometry]) -> str:
    """Everything of the object pool a plan can depend on: the records (parts, closed states, split, path) and
    their measured boxes. Any change re-plans every scene, since the objects a scene draws depend on the pool."""
    h = hashlib.sha256()
    for r in sorted(records, key=lambda r: r.model_id):
        h.update(json.dumps(asdict(r), sort_keys=True, default=str).encode())
        h.update(json.dumps(asdict(geometry[r.model_id]), sort_keys=True).encode())
    return h.hexdigest()[:16]


def scene_hash(config: SceneConfig, seed: int, scene_id: int, pool: str) -> str:
    """The content hash of one scene's shard: what the scene reads of its config, the seed, the id, the pool."""
    cfg = asdict(config)
    cfg["render"] = {k: cfg["render"][k] for k in SCENE_RENDER_READS}
    text = json.dumps(
        {"config": cfg, "seed": seed, "scene_id": scene_id, "pool": pool}, sort_keys=True, default=str
    )
    return hashlib.sha256(text.encode()).hexdigest()[:16]


@dataclass(frozen=True)
class SceneRendererSpec:
    """The key of a process's scene renderer: a task whose spec equals the one in use reuses it."""

    render: RenderConfig
    camera: CameraSpec

    @classmethod
    def of(cls, config: SceneConfig) -> SceneRendererSpec:
        return cls(config.render, config.camera_spec)

    def make(self):
        from opdsynth.scenes.sapien_scene import SceneRenderer

        return SceneRenderer(self.render, self.camera)


@dataclass(frozen=True)
class SceneTask:
    """One scene to render. Its plan is made by the parent only once the scene is to be rendered (`planned`):
    resume needs only the id and the hash."""

    scene_id: int
    config: SceneConfig
    seed: int
    data_root: str
    out_root: str
    content_hash: str  # of its shard (scene_hash)
    plan: ScenePlan | None = None

    kind: ClassVar[str] = SCENE
    category: ClassVar[str] = SCENE_LABEL

    @property
    def task_id(self) -> int:
        return self.scene_id

    def planned(self, records: Sequence[ObjectRecord], geometry: dict[int, ObjectGeometry]) -> SceneTask:
        return replace(self, plan=plan_scene(self.config, self.seed, self.scene_id, records, geometry))

    @property
    def renderer_spec(self) -> SceneRendererSpec:
        return SceneRendererSpec.of(self.config)

    def render(self, renderer, stage: Path) -> TaskOutput:
        if self.plan is None:
            raise ValueError(f"scene {self.scene_id}: render() before planned()")
        r = render_scene(renderer, self.plan, self.config, self.data_root, stage, self.content_hash)
        result = TaskResult(
            SCENE,
            r.scene_id,
            SCENE_LABEL,
            True,
            images=r.images,
            annotations=r.annotations,
            renders=r.images,
            notes=tuple(r.notes),
        )
        return TaskOutput(result, r.shard)

    def owned_files(self, shard: dict) -> list[Path]:
        return [*shard_listed_files(self.out_root, shard), scene_obj_info_path(self.out_root, self.task_id)]

    def planned_images(self) -> int:
        return 0 if self.plan is None else len(self.plan.states) * len(self.plan.views)
