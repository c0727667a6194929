"""A ScenePlan in SAPIEN 3: static boxes for the floor, walls and supports, one articulation per object loaded at
its scale (`loader.scale`, which scales the meshes, the joint origins and the prismatic limits) and pose.

The room's look (scenes/room_look.py, drawn per scene from its seed): floor, walls and supports textured (procedural
textures of render/textures.py over UVs in metres, so a texture keeps its scale on any wall), skirting boards
(visual only: nothing collides with them), and one shadowed spot light, a ceiling lamp or a window (an emissive
pane on a wall with the light just inside it), over the plan's ambient and two directional lights scaled by the
look's `fill_scale`. Room geometry never maps to a link: its segmentation ids stay 0 in `link_ids`.

The camera, its picture formats and its BRDF table are those of render/sapien_renderer.py's SapienRenderer, whose
scene this class fills; conventions are converted there (`entity_pose_from_T_world_cam`).
"""

from __future__ import annotations

import math
import time
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from opdsynth.render.plan import LightSpec, RenderConfig
from opdsynth.render.sapien_renderer import (
    JointPose,
    SapienRenderer,
    _picture_format,
    _shader,
    entity_pose_from_T_world_cam,
    segmentation_shader_dir,
    use_flat_brdf_lut,
)
from opdsynth.scenes.camera import CameraSpec
from opdsynth.scenes.geometry import box_room
from opdsynth.scenes.records import ScenePlan, SceneState
from opdsynth.scenes.room_look import RoomLook, Surface, draw_room_look
from opdsynth.scenes.states import held_values

PICTURES = ("Color", "Position", "Segmentation")


@dataclass(frozen=True)
class SceneFrame:
    rgb: np.ndarray  # H x W x 3 uint8, white where nothing was hit
    depth_m: np.ndarray  # H x W float32 planar depth, 0 where nothing was hit
    link_ids: np.ndarray  # H x W int32: 1 + index into SceneRenderer.links; 0 = room, support or nothing


@dataclass(frozen=True)
class Penetration:
    a: str  # "object <instance>" or a static box's name
    b: str
    separation_m: float  # negative: how deep


class SceneRenderer:
    """Builds one scene at a time into a long-lived SAPIEN scene and renders it."""

    def __init__(self, config: RenderConfig, camera: CameraSpec | None = None):
        if config.supersample != 1 or config.shader != "default":
            raise ValueError("scenes render with supersample 1 and the default shader (for now)")
        self.base = SapienRenderer(config)
        self.sapien, self.scene, self.camera = self.base.sapien, self.base.scene, self.base.camera
        self.camera_spec = camera or CameraSpec(config.size, config.size, config.fov_deg)
        self._seg_camera = None  # made on first use (link_ids)
        self._support_boxes: list = []
        if self.camera_spec != CameraSpec(config.size, config.size, config.fov_deg):
            self.camera = self._add_camera(self.camera_spec)
        self.links: list[tuple[int, str]] = []  # (instance, link name) per link id - 1
        self.articulations: dict[int, object] = {}
        self._statics: list = []  # (name, entity)
        self._lights: list = []
        self._entity_to_link = np.zeros(1, np.int32)
        self._joints: dict[tuple[int, str], object] = {}
        self._distractor_arts: list = []
        self.room_look: RoomLook | None = None  # the built scene's (room_look.room_look_record for its record)

    def warm_up(self) -> dict[str, float]:
        """This process's one-off costs before any scene (SapienRenderer.warm_up, then an empty frame from the
        scene camera and the segmentation camera, each compiling its pipelines); the pictures do not change."""
        times = self.base.warm_up()
        t0 = time.perf_counter()
        if self.camera is not self.base.camera:
            self.camera.take_picture()
            for name in PICTURES:
                self.camera.get_picture(name)
        self.link_ids(np.eye(4))
        times["scene_cameras_s"] = time.perf_counter() - t0
        return times

    # ---- building ---------------------------------------------------------------------------------------------
    def build(self, plan: ScenePlan, data_root: Path | str) -> None:
        self.clear()
        room = plan.room
        look = self.room_look = draw_room_look(room, plan.seed, plan.scene_id)
        boxes = [("floor", room.floor_box_room, room.floor_color_rgb, look.floor)]
        boxes += [(w.name, w.box_room, w.color_rgb, look.wall) for w in room.walls]
        boxes += [(s.name, s.box_room, s.color_rgb, look.support) for s in plan.supports]
        for name, box, color, surface in boxes:
            self._statics.append((name, self._static_box(name, box, color, surface)))
        self._statics += self._room_details(room, look)
        self._support_boxes = [s.box_room for s in plan.supports] + [d.box_room for d in plan.distractors]
        self._build_distractors(plan, data_root)
        entity_links = []
        for obj in plan.objects:
            loader = self.scene.create_urdf_loader()
            loader.fix_root_link = True
            loader.scale = float(obj.scale)
            urdf = Path(data_root) / obj.record.path / "mobility.urdf"
            art = loader.load(str(urdf))
            if art is None:
                raise RuntimeError(f"SAPIEN could not load {urdf}")
            art.set_root_pose(self.sapien.Pose(np.array(obj.T_room_obj)))
            self.articulations[obj.instance] = art
            for link in art.get_links():
                self.links.append((obj.instance, link.name))
                entity_links.append((link.entity.per_scene_id, len(self.links)))
            for j in art.get_active_joints():
                self._joints[(obj.instance, j.name)] = j
        lut = np.zeros(max(e for e, _ in entity_links) + 1, np.int32)
        for eid, index in entity_links:
            lut[eid] = index
        self._entity_to_link = lut
        self.base.look_at_articulations([(f"{i}:", art) for i, art in self.articulations.items()])
        self._set_lights(plan.light, look)

    def _build_distractors(self, plan: ScenePlan, data_root: Path | str) -> None:
        """Distractors occlude like supports (render_solo) and are never a part: their entities map to link id 0."""
        for d in plan.distractors:
            T = np.array(d.T_room_obj)
            for piece in d.pieces:
                box = box_room(piece.lo_obj, piece.hi_obj, d.scale, T)
                name = f"{d.name} {piece.name}"
                self._statics.append((name, self._static_box(name, box, piece.color_rgb)))
            if d.record is None:
                continue
            loader = self.scene.create_urdf_loader()
            loader.fix_root_link, loader.scale = True, float(d.scale)
            art = loader.load(str(Path(data_root) / d.record.path / "mobility.urdf"))
            if art is None:
                raise RuntimeError(f"SAPIEN could not load distractor {d.record.path}/mobility.urdf")
            art.set_root_pose(self.sapien.Pose(T))
            held = held_values(d)
            art.set_qpos(np.array([held.get(j.name, 0.0) for j in art.get_active_joints()], np.float32))
            self._distractor_arts.append(art)

    def _add_camera(self, spec: CameraSpec):
        """A camera of another size than the base renderer's square one, made the way it makes its own (Color
        format, shader, BRDF table)."""
        base = self.base
        with _picture_format("Color", "r8g8b8a8unorm" if base.color_u8 else None, self.sapien):
            with _shader(base.config, self.sapien):
                cam = self.scene.add_camera(
                    "scene", spec.width, spec.height, math.radians(spec.fov_deg), 0.01, 100.0
                )
        if base.flat_brdf_lut:
            use_flat_brdf_lut(self.scene, cam)
        return cam

    def _static_box(
        self, name: str, box, color, surface: Surface | None = None, collide: bool = True, emission=None
    ):
        """A static box: a plain colour, or `surface`'s texture over UVs in metres; `emission` (rgb) makes it glow."""
        render = self.sapien.render
        lo, hi = np.array(box[0]), np.array(box[1])
        half = ((hi - lo) / 2.0).tolist()
        builder = self.scene.create_actor_builder()
        if collide:
            builder.add_box_collision(half_size=half)
        material = render.RenderMaterial(base_color=[*color, 1.0], roughness=0.8)
        if emission is not None:
            material.emission = [*emission, 1.0]
        if surface is None:
            builder.add_box_visual(half_size=half, material=material)
        entity = builder.build_entity()
        if surface is not None:
            material.roughness, material.specular = surface.roughness, surface.specular
            material.base_color_texture = self.base.texture(surface.texture)
            body = render.RenderBodyComponent()
            body.attach(render.RenderShapeTriangleMesh(*box_mesh(lo, hi, surface.tile_m), material))
            entity.add_component(body)
        entity.name = name
        entity.pose = self.sapien.Pose(((lo + hi) / 2.0).tolist())
        self.scene.add_entity(entity)
        return entity

    def _room_details(self, room, look: RoomLook) -> list:
        """Skirting boards along each wall's inner face, and the window pane; (name, entity) pairs."""
        out, t = [], look.skirting_depth_m
        for w in room.walls if look.skirting_height_m > 0 else ():
            lo, hi = np.array(w.box_room[0], float), np.array(w.box_room[1], float)
            axis = 0 if w.normal_room[0] != 0 else 1
            if w.normal_room[axis] > 0:
                lo[axis], hi[axis] = hi[axis], hi[axis] + t
            else:
                lo[axis], hi[axis] = lo[axis] - t, lo[axis]
            hi[2] = look.skirting_height_m
            box = (tuple(lo), tuple(hi))
            out.append(
                (
                    f"skirting_{w.name}",
                    self._static_box(f"skirting_{w.name}", box, look.skirting_rgb, collide=False),
                )
            )
        if look.window is not None:
            win = look.window
            wall = next(w for w in room.walls if w.name == win.wall)
            c, (width, height) = np.array(win.centre_room), win.size_m
            axis = 0 if wall.normal_room[0] != 0 else 1
            half = np.array([width / 2, width / 2, height / 2])
            half[axis] = 0.003
            c[axis] += 0.003 * wall.normal_room[axis]
            box = (tuple(c - half), tuple(c + half))
            out.append(
                ("window", self._static_box("window", box, win.sky_rgb, collide=False, emission=win.sky_rgb))
            )
        return out

    # ---- randomised looks (render/randomize.py; render/looks.py) ---------------------
    @property
    def link_names(self) -> list[str]:
        """The key of each object link for material draws: `<instance>:<link name>`."""
        return [f"{instance}:{name}" for instance, name in self.links]

    def set_light_draw(self, light) -> None:
        """The drawn colours and directions on the plan's directional lights, the drawn ambient, both dimmed by
        the room look's fill as the plan's are; the room's own shadowed light stays."""
        f = self.room_look.fill_scale
        self.base.apply_light_draw(light, self._lights[:-1], ambient_scale=0.5 + 0.5 * f, color_scale=f)

    def set_material_draws(self, draws) -> None:
        self.base.set_material_draws(draws)

    def set_environment_map(self, env) -> None:
        """Scenes draw no environment map (a room's walls hide one): only None is taken."""
        if env is not None:
            raise ValueError("scenes are lit without environment maps")

    def _set_lights(self, light: LightSpec, look: RoomLook) -> None:
        a, f = light.ambient * (0.5 + 0.5 * look.fill_scale), look.fill_scale
        self.scene.set_ambient_light([a, a, a])
        self._lights = [
            self.scene.add_directional_light(list(d), [w * f, w * f, w * f])
            for d, w in zip(light.directions, light.intensities, strict=True)
        ]
        lt = look.light
        self._lights.append(
            self.scene.add_spot_light(
                list(lt.position_room), list(lt.direction_room), lt.inner_fov_rad, lt.outer_fov_rad,
                list(lt.color_rgb), shadow=True, shadow_near=0.05, shadow_far=12.0, shadow_map_size=SHADOW_MAP_PX,
            )
        )  # fmt: skip

    def clear(self) -> None:
        for art in [*self.articulations.values(), *self._distractor_arts]:
            self.scene.remove_articulation(art)
        self._distractor_arts = []
        for _, entity in self._statics:
            self.scene.remove_entity(entity)
        for lt in self._lights:
            self.scene.remove_light(lt)
        self.articulations, self._statics, self._lights, self.links, self._joints = {}, [], [], [], {}

    def close(self) -> None:
        self.clear()
        self.base.close()

    # ---- articulating -----------------------------------------------------------------------------------------
    def qlimits(self, instance: int) -> dict[str, tuple[float, float]]:
        art = self.articulations[instance]
        lim = art.get_qlimits()
        return {j.name: (float(lim[i][0]), float(lim[i][1])) for i, j in enumerate(art.get_active_joints())}

    def set_state(self, state: SceneState) -> None:
        for obj in state.objects:
            art = self.articulations[obj.instance]
            qpos = dict(obj.qpos)
            joints = art.get_active_joints()
            unknown = set(qpos) - {j.name for j in joints}
            if unknown:
                raise KeyError(f"object {obj.instance}: joints {sorted(unknown)} are not active joints")
            art.set_qpos(np.array([float(qpos.get(j.name, 0.0)) for j in joints], np.float32))

    def joint_pose_room(self, instance: int, joint: str) -> JointPose:
        """Room-frame axis and a point on it, at the current state."""
        T = self._joints[(instance, joint)].get_global_pose().to_transformation_matrix()
        axis = T[:3, 0] / np.linalg.norm(T[:3, 0])
        return JointPose(axis.astype(np.float64), T[:3, 3].astype(np.float64))

    def link_poses_room(self, instance: int) -> dict[str, np.ndarray]:
        return {
            link.name: link.entity.pose.to_transformation_matrix()
            for link in self.articulations[instance].get_links()
        }

    # ---- pictures ---------------------------------------------------------------------------------------------
    def render(self, T_world_cam: np.ndarray) -> SceneFrame:
        cam = self.camera
        cam.set_entity_pose(self.sapien.Pose(entity_pose_from_T_world_cam(T_world_cam)))
        self.scene.update_render()
        cam.take_picture()
        color, position, seg = (cam.get_picture(name) for name in PICTURES)
        on = position[..., 3] < 1.0
        depth = np.where(on, -position[..., 2], np.float32(0.0))
        eid = seg[..., 1]
        link_ids = self._entity_to_link[np.where(eid < len(self._entity_to_link), eid, 0)].astype(np.int32)
        if self.base.color_u8:
            rgb = np.where(on[..., None], color[..., :3], np.uint8(255))
        else:
            rgb = np.clip(color[..., :3], 0.0, 1.0) * on[..., None] + (1.0 - on[..., None])
            rgb = np.round(rgb * 255.0).astype(np.uint8)
        return SceneFrame(rgb, depth, link_ids)

    def link_ids(self, T_world_cam: np.ndarray) -> np.ndarray:
        """Only the link ids of a render (SceneFrame.link_ids), from a camera of the same size with SAPIEN's
        "minimal" shader less its lighting, shadow maps and composite (render/lean_shader.py): its vertex stage
        and alpha test are the default shader's (the same triangles cover the same pixels, the same ids come
        out), and it lights nothing."""
        if self._seg_camera is None:
            self._seg_camera = self.add_id_camera("segmentation", segmentation_shader_dir())
        return self.ids_of(self._seg_camera, T_world_cam)

    def ids_of(self, cam, T_world_cam: np.ndarray) -> np.ndarray:
        """The link ids (SceneFrame.link_ids) that camera `cam` of `add_id_camera` sees from `T_world_cam`."""
        cam.set_entity_pose(self.sapien.Pose(entity_pose_from_T_world_cam(T_world_cam)))
        self.scene.update_render()
        cam.take_picture()
        eid = cam.get_picture("PositionSegmentation")[..., 3]  # (x, y, z in mm, the entity's id)
        return self._entity_to_link[np.where(eid < len(self._entity_to_link), eid, 0)].astype(np.int32)

    def add_id_camera(self, name: str, shader_dir: str):
        """A camera of the scene camera's size and field of view with SAPIEN shader `shader_dir` (a folder or
        one of SAPIEN's names), for `ids_of`; cameras made after get SAPIEN's default again."""
        spec = self.camera_spec
        self.sapien.render.set_camera_shader_dir(shader_dir)
        try:
            return self.scene.add_camera(name, spec.width, spec.height, math.radians(spec.fov_deg), 0.01, 100.0)
        finally:
            self.sapien.render.set_camera_shader_dir("default")

    def image_rect(self, instance: int, T_world_cam: np.ndarray) -> tuple[int, int, int, int]:
        """(col0, row0, col1, row1), exclusive ends: a rectangle that holds every pixel object `instance` can cover
        from this camera at its current state (its links' tight visual boxes, projected)."""
        corners = []
        for link in self.articulations[instance].get_links():
            body = self._render_body(link.entity)
            if body is not None:
                corners += _corners(*body.compute_global_aabb_tight())
        return self._rect(corners, T_world_cam)

    def _rect(self, corners_world, T_world_cam: np.ndarray, margin_px: int = 2) -> tuple[int, int, int, int]:
        """The pixel rectangle around projected points, plus `margin_px`; the whole image when one is behind the
        camera, an empty one for no points."""
        spec, f = self.camera_spec, self.camera_spec.focal_px
        if len(corners_world) == 0:
            return (0, 0, 0, 0)
        T_cam_world = np.linalg.inv(np.asarray(T_world_cam, float))
        p = np.asarray(corners_world, float) @ T_cam_world[:3, :3].T + T_cam_world[:3, 3]
        if np.any(p[:, 2] > -1e-3):
            return (0, 0, spec.width, spec.height)
        u = f * p[:, 0] / -p[:, 2] + spec.width / 2.0
        v = -f * p[:, 1] / -p[:, 2] + spec.height / 2.0
        c0, c1 = int(np.floor(u.min())) - margin_px, int(np.ceil(u.max())) + margin_px
        r0, r1 = int(np.floor(v.min())) - margin_px, int(np.ceil(v.max())) + margin_px
        return (max(c0, 0), max(r0, 0), min(c1, spec.width), min(r1, spec.height))

    def render_solo(self, instances, T_world_cam: np.ndarray, frame: SceneFrame) -> dict[int, np.ndarray]:
        """Per object of `instances`, link ids (as SceneFrame.link_ids) of a render in which nothing hides it: the
        scene's `frame` itself when no other object's and no support's image rectangle meets the object's (walls
        and floor cannot hide an object: the camera and the objects are inside the room, above the floor);
        otherwise a render with only it drawn, shared by objects whose rectangles do not meet (no pixel of one can
        cover the other). Either way exactly what a render of the object alone gives."""
        rects = {inst: self.image_rect(inst, T_world_cam) for inst in self.articulations}
        supports = [self._rect(_corners(*box), T_world_cam) for box in self._support_boxes]
        out: dict[int, np.ndarray] = {}
        groups: list[tuple[list[int], list[tuple[int, int, int, int]]]] = []
        for inst in instances:
            rect = rects[inst]
            others = [r for i, r in rects.items() if i != inst] + supports
            if not any(_meet(rect, r) for r in others):
                out[inst] = frame.link_ids
                continue
            for members, taken in groups:
                if not any(_meet(rect, r) for r in taken):
                    members.append(inst)
                    taken.append(rect)
                    break
            else:
                groups.append(([inst], [rect]))
        for members, _ in groups:
            ids = self.render_alone(members, T_world_cam)
            out.update(dict.fromkeys(members, ids))
        return out

    def render_alone(self, instances, T_world_cam: np.ndarray) -> np.ndarray:
        """The link ids (SceneFrame.link_ids) of the same camera with only the objects `instances` (one instance or
        several) drawn: the others, the room and supports hidden."""
        with self.only(instances):
            return self.link_ids(T_world_cam)

    @contextmanager
    def only(self, instances):
        """While inside, only the objects `instances` (one instance or several) are drawn: the other objects, the
        room, the supports and the distractors are hidden, and shown again on the way out."""
        keep = {instances} if isinstance(instances, int) else set(instances)
        hidden = [link.entity for inst, art in self.articulations.items() if inst not in keep for link in art.get_links()]  # fmt: skip
        hidden += [entity for _, entity in self._statics]
        hidden += [link.entity for art in self._distractor_arts for link in art.get_links()]
        bodies = [b for b in (self._render_body(e) for e in hidden) if b is not None]
        for b in bodies:
            b.visibility = 0.0
        try:
            yield
        finally:
            for b in bodies:
                b.visibility = 1.0

    def _render_body(self, entity):
        return entity.find_component_by_type(self.sapien.render.RenderBodyComponent)

    # ---- contacts -----------------------------------------------------------------------------------------------
    def penetrations(self, tol_m: float = 1e-3) -> list[Penetration]:
        """Contacts deeper than `tol_m` between different bodies (objects, walls, floor, supports) at the current
        state, from PhysX's contact generation on the collision shapes (convex pieces of the meshes) after one
        step of 1e-6 s. Contacts inside one object are not reported."""
        owner = {}
        for inst, art in self.articulations.items():
            for link in art.get_links():
                owner[link.entity.per_scene_id] = f"object {inst}"
        for name, entity in self._statics:
            owner[entity.per_scene_id] = name
        states = {inst: art.get_qpos().copy() for inst, art in self.articulations.items()}
        dt = self.scene.get_timestep()
        self.scene.set_timestep(1e-6)
        try:
            self.scene.step()
            contacts = self.scene.get_contacts()
        finally:
            self.scene.set_timestep(dt)
            for inst, q in states.items():
                self.articulations[inst].set_qpos(q)
                self.articulations[inst].set_qvel(np.zeros_like(q))
        out = []
        for c in contacts:
            a, b = (owner.get(body.entity.per_scene_id, "?") for body in c.bodies)
            if a == b or not c.points:
                continue
            deepest = min(float(p.separation) for p in c.points)
            if deepest < -tol_m:
                out.append(Penetration(a, b, deepest))
        return out


SHADOW_MAP_PX = 512  # a 1024 px map cost lavapipe about 10 CPU ms more a 256 px render (48 against 57 ms)


def box_mesh(lo, hi, tile_m: float) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(vertices, triangles, normals, uvs) of the box [lo, hi] about its centre: 6 faces of 4 vertices, wound
    counter-clockwise seen from outside; UVs are room coordinates over `tile_m` (a floor by x and y, a wall
    by its horizontal axis and z), so textures keep their size and meet across boxes."""
    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    centre = (lo + hi) / 2.0
    verts, tris, normals, uvs = [], [], [], []
    uv_axes = {0: (1, 2), 1: (0, 2), 2: (0, 1)}
    for a in range(3):
        b, c = (a + 1) % 3, (a + 2) % 3  # e_b x e_c = e_a
        for sign, level in ((-1.0, lo[a]), (1.0, hi[a])):
            quad = [(lo[b], lo[c]), (hi[b], lo[c]), (hi[b], hi[c]), (lo[b], hi[c])]
            if sign < 0:
                quad = quad[::-1]
            base = len(verts)
            for qb, qc in quad:
                p = np.zeros(3)
                p[a], p[b], p[c] = level, qb, qc
                verts.append(p - centre)
                n = np.zeros(3)
                n[a] = sign
                normals.append(n)
                u, v = uv_axes[a]
                uvs.append((p[u] / tile_m, p[v] / tile_m))
            tris += [(base, base + 1, base + 2), (base, base + 2, base + 3)]
    return (
        np.asarray(verts, np.float32),
        np.asarray(tris, np.uint32),
        np.asarray(normals, np.float32),
        np.asarray(uvs, np.float32),
    )


def _corners(lo, hi) -> list[list[float]]:
    return [[float(x), float(y), float(z)] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])]


def _meet(a: tuple[int, int, int, int], b: tuple[int, int, int, int]) -> bool:
    """Whether two (col0, row0, col1, row1) rectangles with exclusive ends share a pixel."""
    return a[0] < b[2] and b[0] < a[2] and a[1] < b[3] and b[1] < a[3]
