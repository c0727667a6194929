"""The `opdsynth.scene` block of a scene image (docs/dataset_format.md, "Scenes") as typed, frozen records.

`scene_block(image)` reads what the scene re-render check (scenes/check.py), `validate` and the scene statistics
need: the room's walls, the supports, the distractors and every object's model, scale, pose and joint values. The
block's look (`room_look`), per-part openness and the state's draw are left in the JSON: nothing reads them back.
A missing or mistyped field raises a ValueError naming the image and the field.

Frames and units: `_room` the scene's world frame, `_obj` an object's scaled frame; metres. Poses are stored as
the file stores them, 16 numbers column-major (`T_room_obj()` gives the 4x4).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from opdsynth.assets.procedural.distractors import BoxPiece
from opdsynth.dataset.records import matrix4_from_col_major

Vec3 = tuple[float, float, float]
Box = tuple[Vec3, Vec3]  # (lo, hi)


@dataclass(frozen=True)
class SceneWall:
    name: str
    normal_room: tuple[float, float]  # inward, horizontal
    box_room: Box


@dataclass(frozen=True)
class SceneRoom:
    layout: str
    size_m: tuple[float, float]  # Lx, Ly
    walls: tuple[SceneWall, ...]


@dataclass(frozen=True)
class SceneSupport:
    name: str
    box_room: Box


@dataclass(frozen=True)
class SceneObject:
    instance: int  # 1.. in the scene
    model_id: int
    category: str
    scale: float
    pose_room: tuple[float, ...]  # T_room_obj, 16 numbers column-major
    wall: str | None
    support: str | None
    box_room: Box
    diagonal_m: float  # the scaled all-closed diagonal
    state_kind: str
    qpos: tuple[tuple[str, float], ...]  # joint name -> value (radians or metres)

    def T_room_obj(self) -> np.ndarray:
        return matrix4_from_col_major(self.pose_room, "pose_room")


@dataclass(frozen=True)
class SceneDistractor:
    index: int
    kind: str
    model_id: int | None  # None for a procedural one
    scale: float
    pose_room: tuple[float, ...]  # T_room_obj, 16 numbers column-major
    place: str  # wall | interior
    wall: str | None
    box_room: Box
    pieces: tuple[BoxPiece, ...]  # the boxes of a procedural one, in its object frame

    def T_room_obj(self) -> np.ndarray:
        return matrix4_from_col_major(self.pose_room, "pose_room")


@dataclass(frozen=True)
class SceneBlock:
    scene_id: int
    split: str
    room: SceneRoom
    supports: tuple[SceneSupport, ...]
    objects: tuple[SceneObject, ...]
    distractors: tuple[SceneDistractor, ...]
    draws: tuple[tuple[str, int], ...]  # the scene's counts (states drawn, redrawn, left out, images dropped)


class _Fields:
    """Typed reads of one JSON object of the block; a bad field raises naming the image and the field's path."""

    def __init__(self, d: Any, where: str) -> None:
        if not isinstance(d, dict):
            raise ValueError(f"{where}: expected a JSON object, got {type(d).__name__}")
        self.d, self.where = d, where

    def raw(self, key: str) -> Any:
        if key not in self.d:
            raise ValueError(f"{self.where}: no {key!r}")
        return self.d[key]

    def integer(self, key: str, optional: bool = False) -> int | None:
        v = self.raw(key)
        if not ((isinstance(v, int) and not isinstance(v, bool)) or (optional and v is None)):
            raise ValueError(f"{self.where}.{key} = {v!r}: expected an integer")
        return v

    def number(self, key: str) -> float:
        v = self.raw(key)
        if not _is_number(v):
            raise ValueError(f"{self.where}.{key} = {v!r}: expected a number")
        return float(v)

    def text(self, key: str, optional: bool = False) -> str | None:
        v = self.raw(key)
        if not (isinstance(v, str) or (optional and v is None)):
            raise ValueError(f"{self.where}.{key} = {v!r}: expected a string")
        return v

    def numbers(self, key: str, n: int | None = None) -> tuple[float, ...]:
        return _numbers(self.raw(key), n, f"{self.where}.{key}")

    def box(self, key: str) -> Box:
        v = self.raw(key)
        if not (isinstance(v, list) and len(v) == 2):
            raise ValueError(f"{self.where}.{key} = {v!r}: expected a box [lo, hi]")
        lo, hi = (_numbers(c, 3, f"{self.where}.{key}") for c in v)
        return lo, hi

    def objects(self, key: str, default: list | None = None) -> list[_Fields]:
        v = self.d.get(key, default) if default is not None else self.raw(key)
        if not isinstance(v, list):
            raise ValueError(f"{self.where}.{key} = {v!r}: expected a list")
        return [_Fields(x, f"{self.where}.{key}[{i}]") for i, x in enumerate(v)]

    def mapping(self, key: str, default: dict | None = None) -> dict[str, Any]:
        v = self.d.get(key, default) if default is not None else self.raw(key)
        if not isinstance(v, dict):
            raise ValueError(f"{self.where}.{key} = {v!r}: expected a JSON object")
        return v


def _is_number(v: Any) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool)


def _numbers(v: Any, n: int | None, where: str) -> tuple[float, ...]:
    if not (isinstance(v, list) and all(_is_number(x) for x in v)) or (n is not None and len(v) != n):
        raise ValueError(f"{where} = {v!r}: expected {n or 'a list of'} numbers")
    return tuple(float(x) for x in v)


def _object(o: _Fields) -> SceneObject:
    qpos = o.mapping("qpos")
    for joint, value in qpos.items():
        if not _is_number(value):
            raise ValueError(f"{o.where}.qpos[{joint!r}] = {value!r}: expected a number")
    return SceneObject(
        o.integer("instance"), o.integer("model_id"), o.text("category"), o.number("scale"),
        o.numbers("pose_room", 16), o.text("wall", optional=True), o.text("support", optional=True),
        o.box("box_room"), o.number("diagonal"), o.text("state_kind"),
        tuple((j, float(v)) for j, v in qpos.items()),
    )  # fmt: skip


def _distractor(d: _Fields) -> SceneDistractor:
    pieces = tuple(
        BoxPiece(p.text("name"), p.numbers("lo_obj", 3), p.numbers("hi_obj", 3), p.numbers("color_rgb", 3))
        for p in d.objects("pieces")
    )
    return SceneDistractor(
        d.integer("index"), d.text("kind"), d.integer("model_id", optional=True), d.number("scale"),
        d.numbers("pose_room", 16), d.text("place"), d.text("wall", optional=True), d.box("box_room"), pieces,
    )  # fmt: skip


def parse_scene_block(scene: Any, where: str) -> SceneBlock:
    """The typed block of one image's `opdsynth.scene` JSON; `where` (the image) starts every error."""
    s = _Fields(scene, f"{where}: opdsynth.scene")
    room = _Fields(s.raw("room"), f"{s.where}.room")
    walls = tuple(SceneWall(w.text("name"), w.numbers("normal", 2), w.box("box")) for w in room.objects("walls"))
    draws = _Fields(s.mapping("draws", default={}), f"{s.where}.draws")
    return SceneBlock(
        s.integer("scene_id"),
        s.text("split"),
        SceneRoom(room.text("layout"), room.numbers("size_m", 2), walls),
        tuple(SceneSupport(x.text("name"), x.box("box")) for x in s.objects("supports")),
        tuple(_object(o) for o in s.objects("objects")),
        tuple(_distractor(d) for d in s.objects("distractors", default=[])),  # data written before distractors
        tuple((k, draws.integer(k)) for k in draws.d),
    )
