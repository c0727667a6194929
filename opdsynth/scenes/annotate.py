"""What a scene image shows, as annotations: every part with enough visible pixels, its visible fraction (its
pixels over those of its object rendered alone from the same camera) and its motion in the camera frame with the
room as the world, and in the frame of its scaled object."""

from __future__ import annotations

import numpy as np

from opdsynth.render.annotate import annotate_part, build_motion
from opdsynth.render.joints import scaled_part
from opdsynth.scenes.flavours import object_key
from opdsynth.scenes.records import PlacedObject, SceneConfig, ScenePlan, SceneState
from opdsynth.scenes.sapien_scene import SceneFrame, SceneRenderer


def _obj_frame(obj: PlacedObject, pose) -> tuple[np.ndarray, np.ndarray]:
    T_obj_room = np.linalg.inv(np.array(obj.T_room_obj))
    return T_obj_room[:3, :3] @ pose.axis_obj, T_obj_room[:3, :3] @ pose.origin_obj + T_obj_room[:3, 3]


def annotate_view(
    renderer: SceneRenderer,
    plan: ScenePlan,
    config: SceneConfig,
    frame: SceneFrame,
    T_room_cam: np.ndarray,
    scene_state: SceneState,
    frame_id: str,
    poses: dict,
    initial: dict,
) -> list[tuple[dict, object]]:
    """(extra fields, PartAnnotation) of every part with at least `config.min_part_pixels` visible pixels."""
    state = {o.instance: dict(o.qpos) for o in scene_state.objects}
    link_index = {key: i + 1 for i, key in enumerate(renderer.links)}
    masks = {
        (obj.instance, part.part_id): np.isin(frame.link_ids, [link_index[(obj.instance, n)] for n in part.links])
        for obj in plan.objects
        for part in obj.record.parts
    }
    seen = [o.instance for o in plan.objects if any(masks[(o.instance, p.part_id)].sum() >= config.min_part_pixels for p in o.record.parts)]  # fmt: skip
    solo = renderer.render_solo(seen, T_room_cam, frame) if seen else {}
    out = []
    for obj in plan.objects:
        T_obj_cam_gl = np.linalg.inv(np.array(obj.T_room_obj)) @ T_room_cam
        lo = np.array(obj.record.bbox_min_obj) * obj.scale
        hi = np.array(obj.record.bbox_max_obj) * obj.scale
        for part in obj.record.parts:
            ids = [link_index[(obj.instance, name)] for name in part.links]
            mask = masks[(obj.instance, part.part_id)]
            n = int(mask.sum())
            if n < config.min_part_pixels:
                continue
            amodal = int(np.isin(solo[obj.instance], ids).sum())  # the part's pixels with its object alone
            axis, origin = _obj_frame(obj, poses[(obj.instance, part.joint)])
            axis0, origin0 = _obj_frame(obj, initial[(obj.instance, part.joint)])
            sp = scaled_part(part, obj.scale)
            value = state[obj.instance][part.joint]
            motion = build_motion(sp, part.label, axis, origin, axis0, origin0, value, T_obj_cam_gl, lo, hi)
            ann = annotate_part(mask, motion, config.render.rle, config.render.polygon_tolerance)
            if ann is None:
                continue
            key = object_key(plan.scene_id, frame_id, obj.instance)
            extra = {
                "object_key": key,
                "instance_id": obj.instance,
                "model_id": obj.model_id,
                "visible_fraction": float(n / max(amodal, n)),
                "amodal_pixel_count": amodal,
            }
            out.append((extra, ann))
    return out
