"""How a scene's room looks: floor, wall and support textures, skirting boards, and its shadowed light (a ceiling
lamp or a window). A pure draw per scene from its own stream (`scene_rng(seed, scene_id, "room_look")`), so a scene
plan's other draws do not move; sapien_scene.py builds it, `room_look_record` is what the scene record holds.

Frames and units: the room frame of scenes/records.py (z up, floor at z = 0), metres, radians; colours linear RGB
in [0, 1] times intensity for lights (SAPIEN's units: a spot light's irradiance falls off with the squared
distance).
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import numpy as np

from opdsynth.render.randomize import kelvin_to_rgb
from opdsynth.render.textures import TextureSpec, draw_texture, texture_record
from opdsynth.scenes.records import RoomSpec, Vec3, scene_rng

FLOORS = {"wood": 0.5, "tiles": 0.25, "carpet": 0.25}  # kind: probability
WALLS = {"paint": 0.85, "tiles": 0.15}
SUPPORTS = {"wood": 0.6, "paint": 0.4}  # tables and counters under objects
TILE_M = {"wood": 1.6, "tiles": 1.2, "carpet": 0.8, "paint": 1.5}  # metres one texture repeat covers
ROUGHNESS = {"wood": (0.35, 0.6), "tiles": (0.15, 0.35), "carpet": (0.9, 1.0), "paint": (0.7, 0.95)}
SPECULAR = {"wood": 0.4, "tiles": 0.6, "carpet": 0.05, "paint": 0.2}
LIGHTS = ("ceiling", "window")
SKIRTING_RGB = {"white": (0.9, 0.9, 0.88), "grey": (0.5, 0.5, 0.5), "wood": (0.5, 0.34, 0.2)}


@dataclass(frozen=True)
class Surface:
    texture: TextureSpec
    tile_m: float
    roughness: float
    specular: float


@dataclass(frozen=True)
class Window:
    wall: str  # a Wall.name of the room
    centre_room: Vec3  # on the wall's inner face
    size_m: tuple[float, float]  # width along the wall, height
    sky_rgb: Vec3  # emitted


@dataclass(frozen=True)
class RoomLight:
    kind: str  # one of LIGHTS
    position_room: Vec3
    direction_room: Vec3  # unit, where it shines
    color_rgb: Vec3  # colour x intensity
    kelvin: float
    outer_fov_rad: float
    inner_fov_rad: float


@dataclass(frozen=True)
class RoomLook:
    floor: Surface
    wall: Surface
    skirting_height_m: float  # 0: none
    skirting_depth_m: float
    skirting_rgb: Vec3
    light: RoomLight
    window: Window | None  # with a window light
    fill_scale: float  # the plan's ambient and directional lights are scaled by this (the room light is the key)
    support: Surface  # every support box of the scene


def _pick(rng: np.random.Generator, probs: dict[str, float]) -> str:
    keys = sorted(probs)
    return keys[int(rng.choice(len(keys), p=np.array([probs[k] for k in keys]) / sum(probs.values())))]


def _surface(rng: np.random.Generator, kind: str) -> Surface:
    spec = draw_texture(rng, (kind,))
    return Surface(
        spec, TILE_M[kind] * float(rng.uniform(0.8, 1.25)), float(rng.uniform(*ROUGHNESS[kind])), SPECULAR[kind]
    )


def draw_room_look(room: RoomSpec, seed: int, scene_id: int) -> RoomLook:
    rng = scene_rng(seed, scene_id, "room_look")
    floor, wall = _surface(rng, _pick(rng, FLOORS)), _surface(rng, _pick(rng, WALLS))
    skirting = rng.random() < 0.8 and wall.texture.kind == "paint"
    height = float(rng.uniform(0.06, 0.12)) if skirting else 0.0
    skirting_rgb = SKIRTING_RGB[sorted(SKIRTING_RGB)[int(rng.integers(len(SKIRTING_RGB)))]]
    kind = LIGHTS[int(rng.integers(len(LIGHTS)))]
    (lx, ly), h = room.size_m, room.wall_height_m
    window = None
    if kind == "ceiling":
        kelvin = float(rng.uniform(2700.0, 4500.0))
        pos = (float(rng.uniform(0.3, 0.7) * lx), float(rng.uniform(0.3, 0.7) * ly), h - 0.05)
        direction = (0.0, 0.0, -1.0)
        fov = math.radians(float(rng.uniform(140.0, 160.0)))
        power = float(rng.uniform(5.0, 11.0))  # at 1.5-2.5 m: about the directional key light of a bare room
    else:
        w = room.walls[int(rng.integers(len(room.walls)))]
        kelvin = float(rng.uniform(5000.0, 7500.0))
        size = (float(rng.uniform(0.8, 1.5)), float(rng.uniform(1.0, 1.4)))
        bottom = float(rng.uniform(0.7, min(1.0, h - size[1] - 0.1)))
        along = float(rng.uniform(0.25, 0.75))
        nx, ny = w.normal_room
        face = w.box_room[1] if nx > 0 or ny > 0 else w.box_room[0]  # the inner face of the wall
        x = float(face[0]) if nx != 0 else along * lx
        y = float(face[1]) if ny != 0 else along * ly
        centre = (x, y, bottom + size[1] / 2)
        window = Window(w.name, centre, size, tuple(0.8 * c for c in kelvin_to_rgb(kelvin * 1.2)))
        down = math.radians(float(rng.uniform(20.0, 45.0)))
        direction = (nx * math.cos(down), ny * math.cos(down), -math.sin(down))
        pos = (x + 0.05 * nx, y + 0.05 * ny, centre[2])
        fov = math.radians(float(rng.uniform(110.0, 140.0)))
        power = float(rng.uniform(6.0, 14.0))
    color = tuple(float(c * power) for c in kelvin_to_rgb(kelvin))
    light = RoomLight(kind, pos, direction, color, kelvin, fov, 0.6 * fov)
    fill = float(rng.uniform(0.35, 0.7))
    support = _surface(rng, _pick(rng, SUPPORTS))
    return RoomLook(floor, wall, height, 0.008, skirting_rgb, light, window, fill, support)


def room_look_record(look: RoomLook) -> dict:
    """The room's look as plain data, for the scene record."""
    rec = asdict(look)
    rec["floor"]["texture"] = texture_record(look.floor.texture)
    rec["wall"]["texture"] = texture_record(look.wall.texture)
    rec["support"]["texture"] = texture_record(look.support.texture)
    for key in ("position_room", "direction_room", "color_rgb"):
        rec["light"][key] = list(rec["light"][key])
    rec["skirting_rgb"] = list(look.skirting_rgb)
    if look.window is not None:
        rec["window"] = {**rec["window"], "centre_room": list(look.window.centre_room)}
        rec["window"]["size_m"], rec["window"]["sky_rgb"] = list(look.window.size_m), list(look.window.sky_rgb)
    return rec
