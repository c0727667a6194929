"""The SAPIEN 3 backend: one scene and camera per process, reused across objects.

Camera conventions are converted here and nowhere else: the plan speaks OpenGL camera-to-world poses, SAPIEN's
camera entity wants x forward, y left, z up.
"""

from __future__ import annotations

import math
import time
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from opdsynth.render.envmaps import EnvironmentMap
from opdsynth.render.plan import LightSpec, RenderConfig
from opdsynth.render.randomize import LightDraw, LinkMaterialDraw
from opdsynth.render.textures import TextureSpec, texture_file

INSTALL_HINT = (
    "SAPIEN needs a Vulkan device: on a CPU-only Debian machine run `make system` (Mesa lavapipe >= 24.3), "
    "then `opdsynth doctor`"
)


PICTURES = ("Color", "Position", "Segmentation")  # what a render reads back
TEXTURE_MIP_LEVELS = 6  # 256 px down to 8: far floors and small parts without shimmering


class RendererUnavailable(RuntimeError):
    pass


@contextmanager
def _picture_format(name: str, fmt: str | None, sapien):
    """Cameras made inside get `fmt` for picture `name`; SAPIEN's float default is put back for those made after
    (the setting is process-wide and read when a camera is added to a scene)."""
    if fmt is None:
        yield
        return
    sapien.render.set_picture_format(name, fmt)
    try:
        yield
    finally:
        sapien.render.set_picture_format(name, SAPIEN_DEFAULT_FORMATS[name])


SAPIEN_DEFAULT_FORMATS = {"Color": "r32g32b32a32sfloat"}


_LEAN: list[Path | None] = []  # this process's lean shader folder, once looked for
_SEGMENTATION: list[Path | None] = []  # and its segmentation shader folder


def _lean_shader_dir() -> Path | None:
    """SAPIEN's default shader without what opdsynth never reads (render/lean_shader.py): the same pictures for
    less CPU. None (SAPIEN's own) when switched off, or after one warning when SAPIEN's shader files differ."""
    from opdsynth.render import lean_shader

    return _derived_shader(_LEAN, lean_shader.lean_shader_dir, "own shader")


def segmentation_shader_dir() -> str:
    """The shader folder of cameras whose link ids alone are read: SAPIEN's "minimal" without its lighting
    (render/lean_shader.py), or "minimal" itself when switched off or after one warning (the same ids)."""
    from opdsynth.render import lean_shader

    found = _derived_shader(_SEGMENTATION, lean_shader.segmentation_shader_dir, "minimal shader")
    return "minimal" if found is None else str(found)


def _derived_shader(memo: list, make, instead: str) -> Path | None:
    if not memo:
        from opdsynth.render import lean_shader

        found = None
        if lean_shader.enabled():
            try:
                found = make()
            except (lean_shader.LeanShaderUnavailable, OSError) as e:
                import warnings

                warnings.warn(f"SAPIEN's {instead} is used (the same pictures, slower): {e}", stacklevel=4)
        memo.append(found)
    return memo[0]


@contextmanager
def _shader(config: RenderConfig, sapien):
    """Cameras made inside use `config.shader`; with "rt", SAPIEN's path tracer at `config.spp` samples per pixel
    and no denoiser (OIDN and OptiX need CUDA). Process-wide settings, read when a camera is added: the
    rasteriser is put back for cameras made after."""
    if config.shader == "default":
        lean = _lean_shader_dir()
        if lean is None:  # SAPIEN's own, which is what is set between cameras
            yield
            return
        sapien.render.set_camera_shader_dir(str(lean))
    else:
        sapien.render.set_camera_shader_dir(config.shader)
        sapien.render.set_ray_tracing_samples_per_pixel(config.spp)
        sapien.render.set_ray_tracing_denoiser("none")
    try:
        yield
    finally:
        sapien.render.set_camera_shader_dir("default")


def use_flat_brdf_lut(scene, camera) -> bool:
    """Give `camera` a 1 x 1 zero BRDF lookup table instead of the one SAPIEN would compute; True if it did.

    The first time a scene is drawn, SAPIEN's renderer (svulkan2) computes a 512 x 512 split-sum BRDF table
    with a compute shader on the device: milliseconds on a GPU, seconds of CPU on lavapipe, paid once by
    every renderer process. The table only scales the specular light sampled from the environment map. With
    no environment map set, svulkan2 binds a black cubemap, that term is zero whatever finite values the
    table holds, and the images are bit-identical (tests/test_first_frame.py compares the arrays). A scene
    with an environment map keeps the computed table.
    """
    if scene.render_system.cubemap is not None:
        return False
    import sapien

    zero = np.zeros((1, 1, 4), np.float32)
    camera.set_texture("BRDFLUT", sapien.render.RenderTexture(zero, 2, "R32G32B32A32Sfloat", 1, "nearest", "edge"))
    return True


def install_brdf_lut(camera) -> None:
    """Give `camera` opdsynth's split-sum BRDF table (render/envmaps.py: numpy, 64 x 64, ~0.1 s once per
    process) instead of SAPIEN's computed one (seconds on lavapipe) or the flat zero one, which would silently
    drop the environment map's reflections: SAPIEN only looks for a map when a camera is made
    (docs/realism.md)."""
    import sapien

    from opdsynth.render.envmaps import brdf_lut

    table = sapien.render.RenderTexture(brdf_lut(), 2, "R32G32B32A32Sfloat", 1, "linear", "edge")
    camera.set_texture("BRDFLUT", table)


@dataclass(frozen=True)
class Frame:
    rgb: np.ndarray  # H x W x 3 uint8, white where there is no object
    depth_m: np.ndarray  # H x W float32 planar depth, 0 where there is no object
    link_ids: np.ndarray  # H x W int32: index into `link_names` + 1; 0 = background


@dataclass(frozen=True)
class JointPose:
    axis_obj: np.ndarray  # unit
    origin_obj: np.ndarray


def entity_pose_from_T_world_cam(T_world_cam: np.ndarray) -> np.ndarray:
    """OpenGL camera-to-world (x right, y up, z back) -> SAPIEN camera entity pose (x forward, y left, z up)."""
    T = np.asarray(T_world_cam, float)
    pose = np.eye(4)
    pose[:3, :3] = np.stack([-T[:3, 2], -T[:3, 0], T[:3, 1]], axis=1)
    pose[:3, 3] = T[:3, 3]
    return pose


def _import_sapien():
    try:
        import sapien
    except ImportError as e:
        raise RendererUnavailable(f"cannot import sapien ({e}); run `make setup`") from None
    return sapien


def load_visual_articulation(scene, urdf_path: Path):
    """The URDF's one articulation, root fixed, with its visual shapes and no collision shapes. Rendering reads
    none, and building them is most of a load: SAPIEN cooks a PhysX convex hull per collision mesh, about 170 of
    the 175 ms of a PartNet-Mobility object on this machine's CPU (docs/scaling.md). Without them a link's
    centre of mass is its own frame instead of its hulls' centroid, so link and joint poses come out of PhysX
    rounded differently, by float32's last bits (a few 1e-7 m). Scenes keep theirs: their contact checks need
    them (scenes/sapien_scene.py)."""
    loader = scene.create_urdf_loader()
    loader.fix_root_link = True
    builders, loose_bodies, _cameras = loader.parse(str(urdf_path))
    if len(builders) != 1 or loose_bodies:
        raise RuntimeError(
            f"{urdf_path}: SAPIEN reads {len(builders)} articulations and {len(loose_bodies)} loose bodies "
            "from it; an object is one articulation"
        )
    for link in builders[0].link_builders:
        link.collision_records = []
    art = builders[0].build()
    if art is None:
        raise RuntimeError(f"SAPIEN could not load {urdf_path}")
    return art


class SapienRenderer:
    """Loads objects into a long-lived scene and renders Color, Position and Segmentation."""

    def __init__(self, config: RenderConfig, computed_brdf_lut: bool = False, float_color: bool = False):
        """`computed_brdf_lut` keeps SAPIEN's own BRDF table (seconds on lavapipe; same images, see
        `use_flat_brdf_lut`). Without supersampling the camera reads Color back as 8-bit (the device's rounding
        of the same shaded values: the same bytes as rounding the float picture, tests/test_first_frame.py) unless
        `float_color`; supersampled renders keep float Color to average it."""
        sapien = _import_sapien()
        self.sapien = sapien
        self.config = config
        try:
            self.scene = sapien.Scene()
        except RuntimeError as e:
            raise RendererUnavailable(f"{e}. {INSTALL_HINT}") from None
        self.ray_traced = config.shader == "rt"
        # the path tracer hands Color back as float whatever the picture format asks
        self.color_u8 = config.supersample == 1 and not float_color and not self.ray_traced
        self._computed_brdf_lut = computed_brdf_lut or self.ray_traced
        self.flat_brdf_lut = False  # set by add_camera: whether the cameras got the flat table
        self.camera = self.add_camera("opdsynth")
        self._lights = []
        self.articulation = None
        self._materials: list | None = None  # (link name, RenderMaterial, original values) once asked for
        self._recolored: set[int] = set()  # parts whose colour a draw replaced
        self.look_articulations: list[tuple[str, object]] | None = (
            None  # a scene's objects (look_at_articulations)
        )
        self._environment: str | None = None  # the KTX file of the environment map set, if any
        self._cubemaps: dict[str, object] = {}  # loaded RenderCubemaps by file
        self._environment_sets: dict[str | None, dict[str, EnvironmentMap]] = {}
        self._textures: dict[str, object] = {}  # loaded RenderTexture2Ds by TextureSpec name
        self.link_names: list[str] = []
        self._entity_to_link: np.ndarray | None = None

    def add_camera(self, name: str):
        """A camera of this renderer's kind in its scene: image size, field of view, Color format, BRDF table."""
        ss = self.config.size * self.config.supersample
        with _picture_format("Color", "r8g8b8a8unorm" if self.color_u8 else None, self.sapien):
            with _shader(self.config, self.sapien):
                camera = self.scene.add_camera(name, ss, ss, math.radians(self.config.fov_deg), 0.01, 100.0)
        self.flat_brdf_lut = not self._computed_brdf_lut and use_flat_brdf_lut(self.scene, camera)
        if not self._computed_brdf_lut and not self.flat_brdf_lut:  # a map is set: opdsynth's table
            install_brdf_lut(camera)
        return camera

    def warm_up(self) -> dict[str, float]:
        """Pay this process's one-off costs now, before any object: import SAPIEN's URDF parser (trimesh, scipy)
        and draw the empty scene once (pipelines, render targets, Mesa's shader cache). A worker that calls this
        while its parent is still planning renders its first object sooner; the pictures do not change.
        Returns the seconds of each step."""
        t0 = time.perf_counter()
        self.scene.create_urdf_loader()
        t1 = time.perf_counter()
        self.scene.update_render()
        self.camera.take_picture()
        for name in PICTURES:
            self.camera.get_picture(name)
        return {"import_urdf_loader_s": t1 - t0, "empty_frame_s": time.perf_counter() - t1}

    # ---- objects ------------------------------------------------------------------------------------
    def load(self, urdf_path: Path, light: LightSpec) -> None:
        self.unload()
        art = load_visual_articulation(self.scene, urdf_path)
        self.articulation = art
        self.link_names = [link.name for link in art.get_links()]
        ids = [link.entity.per_scene_id for link in art.get_links()]
        lut = np.zeros(max(ids) + 1, np.int32)
        for i, eid in enumerate(ids):
            lut[eid] = i + 1
        self._entity_to_link = lut
        self._joints = {j.name: j for j in art.get_active_joints()}
        self._set_lights(light)

    def unload(self) -> None:
        self._materials = None
        self._recolored = set()
        if self.articulation is not None:
            self.scene.remove_articulation(self.articulation)
            self.articulation = None

    # ---- randomised looks (render/randomize.py) -----------------------------------------------------------
    def set_light_draw(self, light: LightDraw) -> None:
        """Colours, intensities and directions of the loaded lights, changed in place: the count stays (a new
        count rebuilds SAPIEN's pipeline)."""
        self.apply_light_draw(light, self._lights)

    def apply_light_draw(
        self, light: LightDraw, lights: list, ambient_scale: float = 1.0, color_scale: float = 1.0
    ) -> None:
        """`light` on this scene's ambient and on the directional `lights` (the loaded object's, or a scene's),
        their colours scaled by `color_scale` and the ambient by `ambient_scale`."""
        if len(light.directions) != len(lights):
            raise ValueError(f"a light draw of {len(light.directions)} lights for a scene of {len(lights)}")
        self.scene.set_ambient_light([c * ambient_scale for c in light.ambient_rgb])
        for lt, d, c in zip(lights, light.directions, light.colors_rgb, strict=True):
            lt.color = [v * color_scale for v in c]
            lt.pose = self.sapien.Pose([0, 0, 0], self.sapien.math.shortest_rotation([1, 0, 0], list(d)))

    def _material_parts(self) -> list:
        """Every mesh part's material of the loaded object (or of `look_articulations`, a scene's), with its link's
        key and its values as loaded (each load copies them)."""
        if self._materials is None:
            sapien, self._materials = self.sapien, []
            for prefix, art in self.look_articulations or [("", self.articulation)]:
                for link in art.get_links():
                    body = link.entity.find_component_by_type(sapien.render.RenderBodyComponent)
                    for shape in body.render_shapes if body else []:
                        for part in shape.get_parts():
                            m = part.material
                            loaded = (
                                list(m.base_color),
                                m.base_color_texture,
                                m.roughness,
                                m.metallic,
                                m.specular,
                            )
                            self._materials.append((prefix + link.name, m, loaded))
        return self._materials

    def look_at_articulations(self, keyed: list[tuple[str, object]] | None) -> None:
        """Material draws act on these (key prefix, articulation) pairs from now on (a scene's objects); None:
        the loaded object."""
        self.look_articulations, self._materials, self._recolored = keyed, None, set()

    def texture(self, spec: TextureSpec):
        """The procedural texture `spec` as a SAPIEN texture: made into a cached PNG the first time ever
        (render/textures.py), loaded once per process (sRGB, mipmapped, repeating)."""
        if spec.name not in self._textures:
            path = texture_file(spec)
            self._textures[spec.name] = self.sapien.render.RenderTexture2D(
                str(path), mipmap_levels=TEXTURE_MIP_LEVELS, filter_mode="linear", address_mode="repeat", srgb=True
            )
        return self._textures[spec.name]

    def set_material_draws(self, draws: tuple[LinkMaterialDraw, ...]) -> None:
        """Shift roughness, metallic and specular of each link's parts from their loaded values; a link with a
        new colour gets the draw's procedural texture, or none, and keeps its alpha. Segmentation is
        untouched."""
        by_link = {d.link: d for d in draws}
        for i, (link, m, (color, texture, rough, metal, spec)) in enumerate(self._material_parts()):
            d = by_link[link]
            # colour and texture first: SAPIEN uploads a texture change with the next scalar set
            if d.base_color is not None:
                m.base_color = [*d.base_color, color[3]]
                m.base_color_texture = None if d.texture is None else self.texture(d.texture)
                self._recolored.add(i)
            elif i in self._recolored:  # each set costs a buffer update: only what changes
                m.base_color, m.base_color_texture = color, texture
                self._recolored.discard(i)
            m.roughness = min(max(rough + d.roughness_shift, 0.0), 1.0)  # not np.clip: 5 us a scalar
            m.metallic = min(max(metal + d.metallic_shift, 0.0), 1.0)
            m.specular = min(max(spec + d.specular_shift, 0.0), 1.0)

    def environment_maps(self, folder: str | None) -> dict[str, EnvironmentMap]:
        """The maps of `folder` (None: opdsynth's own) by name, made into KTX files the first time ever and
        found in the cache after (render/envmaps.py); once per process."""
        if folder not in self._environment_sets:
            from opdsynth.render.envmaps import environment_maps

            found = environment_maps(None if folder is None else Path(folder))
            self._environment_sets[folder] = {m.name: m for m in found}
        return self._environment_sets[folder]

    @property
    def environment_ktx(self) -> str | None:
        """The KTX file of the environment map set now; None: none (or the black one that stands for none)."""
        return self._environment

    def set_environment_map(self, env: EnvironmentMap | None) -> None:
        """Light the scene with `env` (None: no map, the ambient light alone). The same map again costs
        nothing; another costs the next render a little more CPU (about 0.5 ms on lavapipe: environment_switch
        in benchmarks/bench_render.py); loading a cached map, once per process, about 0.1 s. With a map the camera gets opdsynth's BRDF
        table, whatever it was made with."""
        key = None if env is None else str(env.ktx)
        if key == self._environment:
            return
        if env is None:  # SAPIEN cannot unset a map (None crashes it): a black one lights as none does
            from opdsynth.render.envmaps import black_map

            env = black_map()
        path = str(env.ktx)
        if path not in self._cubemaps:
            self._cubemaps[path] = self.sapien.render.RenderCubemap(path)
        self.scene.render_system.cubemap = self._cubemaps[path]
        if self.flat_brdf_lut:
            install_brdf_lut(self.camera)
            self.flat_brdf_lut = False
        self._environment = key

    def restore_materials(self) -> None:
        """The loaded object's materials as loaded."""
        for _, m, (color, texture, rough, metal, spec) in self._materials or []:
            m.base_color, m.base_color_texture = color, texture
            m.roughness, m.metallic, m.specular = rough, metal, spec
        self._recolored = set()

    def _set_lights(self, light: LightSpec) -> None:
        for lt in self._lights:
            self.scene.remove_light(lt)
        a = light.ambient
        self.scene.set_ambient_light([a, a, a])
        self._lights = [
            self.scene.add_directional_light(list(d), [w, w, w])
            for d, w in zip(light.directions, light.intensities, strict=True)
        ]

    def qlimits(self) -> dict[str, tuple[float, float]]:
        lim = self.articulation.get_qlimits()
        return {
            j.name: (float(lim[i][0]), float(lim[i][1]))
            for i, j in enumerate(self.articulation.get_active_joints())
        }

    def set_qpos(self, qpos: dict[str, float]) -> None:
        joints = self.articulation.get_active_joints()
        unknown = set(qpos) - {j.name for j in joints}
        if unknown:
            raise KeyError(f"joints {sorted(unknown)} are not active joints of the loaded object")
        q = np.array([float(qpos.get(j.name, 0.0)) for j in joints], np.float32)
        self.articulation.set_qpos(q)

    def joint_pose(self, joint_name: str) -> JointPose:
        """World (= object) axis and a point on it, for the current qpos."""
        T = self._joints[joint_name].get_global_pose().to_transformation_matrix()
        axis = T[:3, 0] / np.linalg.norm(T[:3, 0])
        return JointPose(axis.astype(np.float64), T[:3, 3].astype(np.float64))

    # ---- pictures -----------------------------------------------------------------------------------
    def render(self, T_world_cam: np.ndarray) -> Frame:
        self.camera.set_entity_pose(self.sapien.Pose(entity_pose_from_T_world_cam(T_world_cam)))
        self.scene.update_render()
        self.camera.take_picture()
        color, position, seg = (self.camera.get_picture(name) for name in PICTURES)
        ss = self.config.supersample
        # the path tracer's Position is not marked on empty pixels; its segmentation is
        on = seg[..., 1] > 0 if self.ray_traced else position[..., 3] < 1.0
        depth = np.where(on, -position[..., 2], np.float32(0.0))
        eid = seg[..., 1]
        link_ids = self._entity_to_link[np.where(eid < len(self._entity_to_link), eid, 0)]
        if self.color_u8:  # the object's pixels over white; cv2.copyTo: numpy.where's result, 20x faster
            import cv2

            white = np.full((*on.shape, 3), 255, np.uint8)
            return Frame(
                cv2.copyTo(cv2.cvtColor(color, cv2.COLOR_RGBA2RGB), on.view(np.uint8), white), depth, link_ids
            )
        rgb = np.clip(color[..., :3], 0.0, 1.0)
        alpha = on[..., None].astype(np.float32)
        rgb = (rgb * alpha + (1.0 - alpha)) * 255.0
        if ss > 1:
            import cv2

            n = self.config.size
            rgb = cv2.resize(rgb, (n, n), interpolation=cv2.INTER_AREA)
            c = ss // 2
            depth, link_ids = depth[c::ss, c::ss], link_ids[c::ss, c::ss]
        return Frame(np.round(rgb).astype(np.uint8), depth, link_ids.astype(np.int32))

    def close(self) -> None:
        self.unload()
        for lt in self._lights:
            self.scene.remove_light(lt)
        self._lights = []
        self.scene.remove_camera(self.camera)
        self.scene = None
