"""Domain randomisation of looks only: light, materials, sensor depth and the camera. Labels never depend on it.

A `RandomizeConfig` (presets `none`, `light`, `full`, details from a JSON file) says what varies and within which
ranges. Every draw is a pure function of (config, seed, object id, image stem), made from its own numpy Generator
(`plan.object_rng`), so any image can be rendered again alone; the draws are written into the image record
(`opdsynth.randomization`, docs/dataset_format.md). Masks, boxes and motion come from the segmentation and joint
poses, which neither light nor material touch, and the depth noise (render/depth_noise.py) is applied to the
saved depth only, after compositing, from the exact depth that the pipeline keeps; the camera's effects
(render/camera_effects.py) to each written RGB image only, after compositing, one draw per image name.
"""

from __future__ import annotations

import json
import math
from dataclasses import asdict, dataclass, fields, replace
from pathlib import Path

import numpy as np

from opdsynth.render.camera_effects import CameraDraw, CameraEffects, camera_record
from opdsynth.render.depth_noise import DepthNoise
from opdsynth.render.seeds import object_rng
from opdsynth.render.textures import TextureSpec, draw_texture, texture_record

PRESETS = ("none", "light", "full")


@dataclass(frozen=True)
class LightRandomization:
    """Per render: colour temperatures, ambient colour and intensity, light directions and intensities. The
    number of lights stays that of the plan (two directional lights): a new count would rebuild SAPIEN's
    pipeline (~0.2 s, docs realism_sapien.md section 1)."""

    kelvin_range: tuple[float, float] = (2700.0, 7500.0)  # K; each light and the ambient draw their own
    ambient_range: tuple[float, float] = (0.2, 0.65)  # ambient intensity (SAPIEN's linear RGB scale)
    ambient_tint: float = 0.1  # each ambient channel is scaled by 1 + U(-tint, tint) after the temperature
    key_range: tuple[float, float] = (0.5, 1.4)  # intensity of the key light
    fill_ratio_range: tuple[float, float] = (0.15, 0.7)  # fill intensity = key * ratio
    elevation_deg_range: tuple[float, float] = (15.0, 80.0)  # lights shine down from this elevation


@dataclass(frozen=True)
class MaterialRandomization:
    """Per render and per link: roughness, metallic and specular shifted on every mesh part of the link (then
    clipped to [0, 1]); on a seeded fraction of the links a new look (alpha kept): a uniform base colour
    (texture cleared) or, for `texture_fraction` of them, a procedural texture (render/textures.py: wood,
    paint or brushed metal, `LINK_TEXTURES`)."""

    roughness_jitter: float = 0.3  # shift drawn in [-j, j]
    metallic_jitter: float = 0.2
    specular_jitter: float = 0.3
    recolor_fraction: float = 0.3
    color_value_range: tuple[float, float] = (0.15, 0.95)  # HSV value of a new colour (saturation up to 0.8)
    texture_fraction: float = 0.5  # of the recoloured links: a texture instead of a uniform colour


LINK_TEXTURES = ("wood", "paint", "metal")  # kinds of render/textures.py that a link may get


@dataclass(frozen=True)
class EnvironmentRandomization:
    """Per render: one environment map of the set, each as likely, or none (the ambient and the two lights
    alone) with probability `none_probability`. The set: opdsynth's own four (render/envmaps.py), or the
    `.ktx` cubemaps and lat-long images of `folder` (--envmaps DIR), converted once and cached."""

    none_probability: float = 0.2
    folder: str | None = None


@dataclass(frozen=True)
class RandomizeConfig:
    preset: str = "none"
    light: LightRandomization | None = None
    materials: MaterialRandomization | None = None
    depth: DepthNoise | None = None
    environment: EnvironmentRandomization | None = None
    camera: CameraEffects | None = None

    def __post_init__(self) -> None:
        if self.preset not in PRESETS:
            raise ValueError(f"--randomize {self.preset!r}: expected one of {', '.join(PRESETS)}")

    @property
    def enabled(self) -> bool:
        return any(s is not None for s in (self.light, self.materials, self.depth, self.environment, self.camera))


SECTIONS = {
    "light": LightRandomization,
    "materials": MaterialRandomization,
    "depth": DepthNoise,
    "environment": EnvironmentRandomization,
    "camera": CameraEffects,
}


def preset(name: str) -> RandomizeConfig:
    """`none`: today's images, byte for byte; `light`: light only; `full`: light, materials, depth noise,
    environment maps and the camera's effects."""
    if name not in PRESETS:
        raise ValueError(f"--randomize {name!r}: expected one of {', '.join(PRESETS)}")
    if name == "none":
        return RandomizeConfig()
    if name == "light":
        return RandomizeConfig("light", LightRandomization())
    return RandomizeConfig(
        "full",
        LightRandomization(),
        MaterialRandomization(),
        DepthNoise(),
        EnvironmentRandomization(),
        CameraEffects(),
    )


def randomize_config(
    name: str = "none", file: Path | None = None, keep_exact_depth: bool = False, envmaps: Path | None = None
) -> RandomizeConfig:
    """The preset `name`, then the sections of the JSON `file` over it: `{"light": {...}, "materials": {...},
    "depth": {...}}`, each a dict of the fields to change (a section the preset lacks starts from its defaults)
    or null to switch it off. `keep_exact_depth` (--keep-exact-depth) also writes the exact depth beside the
    noisy one (depth_exact/); it needs depth noise. `envmaps` (--envmaps) is the folder of environment maps;
    it needs the environment section (--randomize full)."""
    cfg = _with_file(preset(name), file)
    if keep_exact_depth:
        if cfg.depth is None:
            raise ValueError(
                f'--keep-exact-depth needs depth noise: --randomize full or a "depth" section in '
                f"--randomize-file (got --randomize {name})"
            )
        cfg = replace(cfg, depth=replace(cfg.depth, keep_exact=True))
    if envmaps is not None:
        if cfg.environment is None:
            raise ValueError(
                f'--envmaps needs environment maps: --randomize full or an "environment" section in '
                f"--randomize-file (got --randomize {name})"
            )
        if not Path(envmaps).is_dir():
            raise ValueError(f"--envmaps {envmaps}: not a folder")
        cfg = replace(cfg, environment=replace(cfg.environment, folder=str(Path(envmaps).resolve())))
    return cfg


def _with_file(cfg: RandomizeConfig, file: Path | None) -> RandomizeConfig:
    if file is None:
        return cfg
    path = Path(file)
    try:
        data = json.loads(path.read_text())
    except (OSError, json.JSONDecodeError) as e:
        raise ValueError(f"--randomize-file {path}: {e}") from None
    if not isinstance(data, dict):
        raise ValueError(f"--randomize-file {path}: expected a JSON object with keys {', '.join(SECTIONS)}")
    unknown = set(data) - set(SECTIONS)
    if unknown:
        raise ValueError(f"--randomize-file {path}: unknown keys {sorted(unknown)}; valid: {', '.join(SECTIONS)}")
    changes = {}
    for key, value in data.items():
        changes[key] = None if value is None else _section(path, key, value, getattr(cfg, key))
    return replace(cfg, **changes)


def _section(path: Path, key: str, value, current):
    cls = SECTIONS[key]
    if not isinstance(value, dict):
        raise ValueError(f"--randomize-file {path}: {key!r} must be an object or null, not {value!r}")
    valid = {f.name: f for f in fields(cls)}
    unknown = set(value) - set(valid)
    if unknown:
        raise ValueError(
            f"--randomize-file {path}: {key} has unknown fields {sorted(unknown)}; valid: {sorted(valid)}"
        )
    base = current if current is not None else cls()
    typed = {}
    for name, v in value.items():
        default = getattr(base, name)
        if isinstance(default, tuple):
            if not (
                isinstance(v, list) and len(v) == 2 and all(isinstance(x, int | float) for x in v) and v[0] <= v[1]
            ):
                raise ValueError(
                    f"--randomize-file {path}: {key}.{name} = {v!r}: expected [low, high], low <= high"
                )
            typed[name] = (float(v[0]), float(v[1]))
        elif valid[name].type == "str | None":
            if v is not None and not isinstance(v, str):
                raise ValueError(f"--randomize-file {path}: {key}.{name} = {v!r}: expected a string or null")
            typed[name] = v
        elif isinstance(default, bool):
            if not isinstance(v, bool):
                raise ValueError(f"--randomize-file {path}: {key}.{name} = {v!r}: expected true or false")
            typed[name] = v
        else:
            if not isinstance(v, int | float) or isinstance(v, bool) or v < 0:
                raise ValueError(f"--randomize-file {path}: {key}.{name} = {v!r}: expected a number >= 0")
            typed[name] = float(v)
    return replace(base, **typed)


def config_record(cfg: RandomizeConfig) -> dict:
    """The resolved config as plain data (for the config hash and the run report)."""
    return asdict(cfg)


# ---- light ----------------------------------------------------------------------------------------------------


def kelvin_to_rgb(kelvin: float) -> tuple[float, float, float]:
    """Colour of a black body at `kelvin`, in [0, 1] with the brightest channel 1: Tanner Helland's fit (2012)
    to Mitchell Charity's blackbody table, valid 1000-40000 K."""
    t = min(max(float(kelvin), 1000.0), 40000.0) / 100.0
    r = 255.0 if t <= 66 else 329.698727446 * (t - 60) ** -0.1332047592
    g = 99.4708025861 * math.log(t) - 161.1195681661 if t <= 66 else 288.1221695283 * (t - 60) ** -0.0755148492
    b = 255.0 if t >= 66 else (0.0 if t <= 19 else 138.5177312231 * math.log(t - 10) - 305.0447927307)
    rgb = np.clip(np.array([r, g, b]) / 255.0, 0.0, 1.0)
    return tuple(float(v) for v in rgb / rgb.max())


@dataclass(frozen=True)
class LightDraw:
    ambient_rgb: tuple[float, float, float]
    directions: tuple[tuple[float, float, float], ...]  # object frame, where the light shines to
    colors_rgb: tuple[tuple[float, float, float], ...]  # colour times intensity, per light
    kelvin: tuple[float, ...]  # ambient, then each light


def draw_light(cfg: LightRandomization, seed: int, model_id: int, stem: str, n_lights: int) -> LightDraw:
    rng = object_rng(seed, model_id, f"randomize.light:{stem}")
    kelvin = [float(rng.uniform(*cfg.kelvin_range)) for _ in range(n_lights + 1)]
    ambient = float(rng.uniform(*cfg.ambient_range))
    tint = 1.0 + rng.uniform(-cfg.ambient_tint, cfg.ambient_tint, 3)
    ambient_rgb = tuple(float(v) for v in np.asarray(kelvin_to_rgb(kelvin[0])) * ambient * tint)
    key = float(rng.uniform(*cfg.key_range))
    directions, colors = [], []
    for i in range(n_lights):
        a = rng.uniform(0.0, 2.0 * math.pi)
        e = math.radians(rng.uniform(*cfg.elevation_deg_range))
        directions.append((-math.cos(e) * math.cos(a), -math.cos(e) * math.sin(a), -math.sin(e)))
        w = key if i == 0 else key * float(rng.uniform(*cfg.fill_ratio_range))
        colors.append(tuple(float(c * w) for c in kelvin_to_rgb(kelvin[i + 1])))
    return LightDraw(ambient_rgb, tuple(directions), tuple(colors), tuple(kelvin))


# ---- materials ------------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class LinkMaterialDraw:
    link: str
    roughness_shift: float
    metallic_shift: float
    specular_shift: float
    base_color: tuple[float, float, float] | None  # None: the part keeps its colour and texture
    texture: TextureSpec | None = None  # with a base colour: this texture over it (None: the colour alone)


def _hsv_to_rgb(h: float, s: float, v: float) -> tuple[float, float, float]:
    i = int(h * 6.0) % 6
    f = h * 6.0 - int(h * 6.0)
    p, q, t = v * (1 - s), v * (1 - f * s), v * (1 - (1 - f) * s)
    return [(v, t, p), (q, v, p), (p, v, t), (p, q, v), (t, p, v), (v, p, q)][i]


def draw_materials(
    cfg: MaterialRandomization, seed: int, model_id: int, stem: str, links: list[str]
) -> tuple[LinkMaterialDraw, ...]:
    """One draw per link, each from its own stream: the same link gets the same draw whatever the others."""
    out = []
    for link in links:
        rng = object_rng(seed, model_id, f"randomize.materials:{stem}:{link}")
        shifts = rng.uniform(-1.0, 1.0, 3) * (cfg.roughness_jitter, cfg.metallic_jitter, cfg.specular_jitter)
        recolor, h, s, v = rng.random(), rng.random(), rng.uniform(0.0, 0.8), rng.uniform(*cfg.color_value_range)
        color = tuple(float(c) for c in _hsv_to_rgb(h, s, v)) if recolor < cfg.recolor_fraction else None
        textured, spec = rng.random() < cfg.texture_fraction, draw_texture(rng, LINK_TEXTURES)  # drawn last
        out.append(
            LinkMaterialDraw(link, *(float(x) for x in shifts), color, spec if color and textured else None)
        )
    return tuple(out)


# ---- environment maps -----------------------------------------------------------------------------------------


def draw_environment(
    cfg: EnvironmentRandomization, seed: int, model_id: int, stem: str, names: list[str]
) -> str | None:
    """The name of this render's environment map, or None (no map)."""
    rng = object_rng(seed, model_id, f"randomize.environment:{stem}")
    if not names or rng.random() < cfg.none_probability:
        return None
    return names[int(rng.integers(len(names)))]


# ---- depth ----------------------------------------------------------------------------------------------------


def depth_rng(seed: int, model_id: int, render_stem: str) -> np.random.Generator:
    """The stream of one render's depth noise, shared by its plain image and its `+bg` variants."""
    return object_rng(seed, model_id, f"randomize.depth:{render_stem}")


# ---- the record -----------------------------------------------------------------------------------------------


def randomization_record(
    cfg: RandomizeConfig,
    light: LightDraw | None,
    materials: tuple[LinkMaterialDraw, ...] | None,
    depth_exact_file: str | None,
    render_stem: str,
    environment: str | None = None,
    camera: CameraDraw | None = None,
) -> dict:
    """What was drawn for one image, as written to `opdsynth.randomization`; `camera` is the image's own draw
    (camera_effects.draw_camera_effects with the image's name)."""
    rec: dict = {"preset": cfg.preset}
    if light is not None:
        rec["light"] = {
            "ambient_rgb": list(light.ambient_rgb),
            "directions_obj": [list(d) for d in light.directions],
            "colors_rgb": [list(c) for c in light.colors_rgb],
            "kelvin": list(light.kelvin),
        }
    if materials is not None:
        rec["materials"] = [
            {
                "link": m.link,
                "roughness_shift": m.roughness_shift,
                "metallic_shift": m.metallic_shift,
                "specular_shift": m.specular_shift,
                "base_color": None if m.base_color is None else list(m.base_color),
                "texture": None if m.texture is None else texture_record(m.texture),
            }
            for m in materials
        ]
    if cfg.environment is not None:
        rec["environment_map"] = environment
    if cfg.depth is not None:
        rec["depth_noise"] = {
            "model": "nguyen2012+khoshelham2012",
            "render_stem": render_stem,  # the draw is this render's, shared by its plain and +bg images
            "exact_file_name": depth_exact_file,
        }
    if camera is not None:
        rec["camera"] = camera_record(camera)
    return rec
