"""Re-render a written scene dataset and compare: each mask must be exactly its part's visible pixels in the
segmentation render of the same scene, state and camera (`opdsynth validate DIR --data-root ROOT`).

The scene is rebuilt from what its images record (`opdsynth.scene`: walls, supports, each object's model, scale,
pose and joint values) and the objects' manifest records (their parts' links), not re-planned, so it checks the
files against the renderer whatever produced them.
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path

import numpy as np

from opdsynth.assets.manifest import SPLITS, ObjectRecord
from opdsynth.dataset.reader import (
    T_world_cam_gl,
    decode_mask,
    fov_deg_of,
    instance_of,
    load_split,
    object_key_of,
    scene_of,
)
from opdsynth.dataset.scene_block import SceneBlock, SceneDistractor
from opdsynth.render.plan import LightSpec
from opdsynth.scenes.camera import CameraSpec
from opdsynth.scenes.placement import floor_box
from opdsynth.scenes.records import (
    Distractor,
    ObjectState,
    PlacedObject,
    RoomSpec,
    ScenePlan,
    SceneState,
    SupportBox,
    Wall,
)

GREY = (0.7, 0.7, 0.7)


def plan_of_record(scene: SceneBlock, records: Mapping[int, ObjectRecord]) -> ScenePlan:
    """A ScenePlan that builds the scene an image's `opdsynth.scene` describes (state 0 = its joint values)."""
    room = scene.room
    walls = tuple(Wall(w.name, w.normal_room, w.box_room, GREY) for w in room.walls)
    height = max(w.box_room[1][2] for w in walls)
    spec = RoomSpec(room.layout, room.size_m, height, walls, floor_box(room.layout, room.size_m), GREY)
    supports = tuple(SupportBox(s.name, s.box_room, GREY) for s in scene.supports)
    objects, states = [], []
    for o in scene.objects:
        if o.model_id not in records:
            raise KeyError(f"scene {scene.scene_id}: object {o.model_id} is not in the manifest")
        objects.append(
            PlacedObject(
                o.instance, records[o.model_id], o.scale, 0.0, tuple(map(tuple, o.T_room_obj())), o.wall,
                o.support, o.box_room, 0.0, o.diagonal_m,
            )
        )  # fmt: skip
        states.append(ObjectState(o.instance, o.state_kind, (), o.qpos))
    light = LightSpec(0.5, ((0.0, 0.0, -1.0),), (1.0,))
    state = SceneState(0, tuple(states))
    distractors = tuple(_distractor(d, records, scene.scene_id) for d in scene.distractors)
    return ScenePlan(
        scene.scene_id, 0, scene.split, spec, supports, tuple(objects), (state,), (), light,
        distractors=distractors,
    )  # fmt: skip


def _distractor(d: SceneDistractor, records: Mapping[int, ObjectRecord], scene_id: int) -> Distractor:
    """A distractor as its scene record describes it (they hide parts, so the re-render needs them)."""
    if d.model_id is not None and d.model_id not in records:
        raise KeyError(f"scene {scene_id}: distractor {d.model_id} is not in the manifest")
    record = None if d.model_id is None else records[d.model_id]
    T = tuple(map(tuple, d.T_room_obj()))
    return Distractor(d.index, d.kind, record, d.pieces, d.scale, 0.0, T, d.place, d.wall, d.box_room)


def _camera_of(img: dict) -> CameraSpec:
    return CameraSpec(int(img["width"]), int(img["height"]), fov_deg_of(img))


def check_scene_renders(
    root: Path | str, records: Mapping[int, ObjectRecord], data_root: Path | str, limit: int | None = None
) -> list[str]:
    """Problems (empty: every mask equals its part's pixels in the re-render) over the scene images of a dataset,
    at most `limit` images. Needs SAPIEN."""
    from opdsynth.render.plan import RenderConfig
    from opdsynth.scenes.sapien_scene import SceneRenderer

    problems: list[str] = []
    renderers: dict[CameraSpec, SceneRenderer] = {}
    checked = 0
    try:
        for split in SPLITS:
            try:
                data = load_split(Path(root), split)
            except FileNotFoundError:
                continue
            built = None
            for img in data.images:
                scene = scene_of(img)
                if scene is None or (limit is not None and checked >= limit):
                    continue
                cam = _camera_of(img)
                if cam not in renderers:
                    renderers[cam] = SceneRenderer(RenderConfig(size=cam.height, fov_deg=cam.fov_deg), cam)
                renderer = renderers[cam]
                plan = plan_of_record(scene, records)
                placed = tuple((o.instance, o.model_id, o.scale, o.pose_room) for o in scene.objects)
                layout = (id(renderer), scene.room, scene.supports, placed)
                if built != layout:  # the same scene in another state or view is not built again
                    renderer.build(plan, data_root)
                    built = layout
                renderer.set_state(plan.states[0])
                frame = renderer.render(T_world_cam_gl(img))
                index = {key: i + 1 for i, key in enumerate(renderer.links)}
                objects = {o.instance: o for o in plan.objects}
                for a in data.annotations(img["id"]):
                    obj = objects[instance_of(a)]
                    part_id = int(a["motion"]["partId"])
                    part = next(p for p in obj.record.parts if p.part_id == part_id)
                    want = np.isin(frame.link_ids, [index[(obj.instance, n)] for n in part.links])
                    got = decode_mask(a["segmentation"], img["height"], img["width"])
                    if not np.array_equal(got, want):
                        problems.append(
                            f"{img['file_name']}: {object_key_of(a)} part {part_id}: the mask differs from the part's "
                            f"pixels in the re-render in {int((got != want).sum())} px"
                        )
                checked += 1
    finally:
        for r in renderers.values():
            r.close()
    return problems
