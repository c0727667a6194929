"""The in-memory description of one generated object, before it is written out.

Builders work in the raw PartNet mesh frame (y up, front +z), in metres, with the floor at y = 0,
and always describe the **closed** geometry. ``finalize`` then does what the real data has done to
its meshes: centres the object, scales it to a PartNet-like size (bounding-box diagonal about 2),
and, for parts whose closed joint value is a negative lower limit (like sample 20279), stores the
meshes at joint value 0, i.e. moved open by ``-lower``, so that the part is closed at ``lower``.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from opdsynth.assets.procedural.mesh import Material, Prim
from opdsynth.assets.procedural.textures import mean_rgb

# Joint types of semantics.txt (PartNet-Mobility) -> URDF joint types.
SEM_TO_URDF = {"hinge": "revolute", "slider": "prismatic", "heavy": "fixed", "static": "fixed"}


@dataclass
class PartSpec:
    """One PartNet part (a named leaf such as ``drawer_front``), drawn as one or more primitives."""

    name: str
    part_id: int
    prims: list[Prim]


@dataclass
class LinkSpec:
    """One URDF link and the joint to its parent; the body when ``parent`` is None."""

    sem_joint: str  # hinge | slider | heavy | static
    sem_label: str  # semantics.txt label, e.g. rotation_door
    name: str  # mobility_v2.json joint name, e.g. cabinet_door
    parts: list[PartSpec] = field(default_factory=list)
    parent: LinkSpec | None = None
    axis_mesh: np.ndarray = field(default_factory=lambda: np.zeros(3))
    origin_mesh_m: np.ndarray = field(default_factory=lambda: np.zeros(3))  # absolute, closed state
    lower: float = 0.0  # rad or m
    upper: float = 0.0
    openable: str | None = None  # ground truth: drawer | door | lid, None for distractors/body
    has_children: bool = False
    continuous: bool = False  # an unlimited hinge (knob, dial, wheel, turntable): `noLimit: true`, no <limit>

    @property
    def joint_type(self) -> str:
        return "continuous" if self.continuous else SEM_TO_URDF[self.sem_joint]


class ObjectBuilder:
    """Collects links, parts, materials and textures of one object; one per generated object."""

    def __init__(self, category: str, rng: np.random.Generator) -> None:
        self.category = category
        self.rng = rng
        self.body = LinkSpec("heavy", "furniture_body", "furniture_body")
        self.moving: list[LinkSpec] = []
        self.textures: dict[str, np.ndarray] = {}
        self._next_part_id = 1
        # PartNet-Mobility objects are normalised to about unit half-size: diagonal ~2.
        self.target_diagonal = float(rng.uniform(1.6, 2.4))
        # Some objects store their parts opened a little and close them at a negative lower limit.
        self.negative_closed = bool(rng.random() < 0.3)

    # --- materials -------------------------------------------------------------------------
    def textured(self, key: str, image: np.ndarray, ks: float = 0.07, ns: float = 30.0) -> Material:
        """Register a texture once per key; the material's Kd is the texture's mean colour."""
        self.textures.setdefault(key, image)
        return Material(key, mean_rgb(self.textures[key]), ks, ns, key)

    # --- parts and links -------------------------------------------------------------------
    def part(self, link: LinkSpec, name: str, prims: list[Prim]) -> PartSpec:
        p = PartSpec(name, self._next_part_id, list(prims))
        self._next_part_id += 1
        link.parts.append(p)
        return p

    def link(
        self,
        sem_joint: str,
        sem_label: str,
        name: str,
        axis_mesh,
        origin_mesh_m,
        lower: float,
        upper: float,
        openable: str | None = None,
        parent: LinkSpec | None = None,
        continuous: bool = False,
    ) -> LinkSpec:
        axis = np.asarray(axis_mesh, dtype=float)
        axis = axis / np.linalg.norm(axis)
        parent = parent or self.body
        parent.has_children = True
        ln = LinkSpec(
            sem_joint,
            sem_label,
            name,
            parent=parent,
            axis_mesh=axis,
            origin_mesh_m=np.asarray(origin_mesh_m, dtype=float),
            lower=float(lower),
            upper=float(upper),
            openable=openable,
            continuous=continuous,
        )
        self.moving.append(ln)
        return ln

    def limits(self, travel: float, leaf: bool = True) -> tuple[float, float]:
        """(lower, upper) of an openable part with range ``travel``, closed at ``lower``.

        In a ``negative_closed`` object, leaf parts close at a negative lower limit (as 20279's
        drawer, closed at -0.188). Parts with children keep lower = 0, so that the children's
        joint origins stay where the closed geometry puts them.
        """
        if self.negative_closed and leaf:
            lower = -float(self.rng.uniform(0.2, 0.5)) * travel
            return lower, lower + travel
        return 0.0, travel


def rotation(axis: np.ndarray, angle: float) -> np.ndarray:
    """Rodrigues rotation matrix about a unit axis."""
    x, y, z = axis
    k = np.array([[0, -z, y], [z, 0, -x], [-y, x, 0]])
    return np.eye(3) + np.sin(angle) * k + (1 - np.cos(angle)) * (k @ k)


def joint_motion(link: LinkSpec, q: float) -> tuple[np.ndarray, np.ndarray]:
    """(R, t) moving a point of the link's geometry in the parent frame by joint value q."""
    if link.joint_type == "prismatic":
        return np.eye(3), link.axis_mesh * q
    rot = rotation(link.axis_mesh, q)
    return rot, link.origin_mesh_m - rot @ link.origin_mesh_m


def _round(v, decimals: int = 6) -> np.ndarray:
    return np.round(np.asarray(v, dtype=float), decimals) + 0.0


def finalize(b: ObjectBuilder) -> ObjectBuilder:
    """Centre, scale, and move negative-closed parts to their stored (q = 0) pose, in place."""
    prims = [p for ln in [b.body, *b.moving] for part in ln.parts for p in part.prims]
    pts = np.concatenate([p.positions_m for p in prims])
    lo, hi = pts.min(axis=0), pts.max(axis=0)
    centre = (lo + hi) / 2
    scale = b.target_diagonal / float(np.linalg.norm(hi - lo))
    for ln in [b.body, *b.moving]:
        for part in ln.parts:
            part.prims = [p.scaled(centre, scale) for p in part.prims]
    for ln in b.moving:
        ln.origin_mesh_m = _round((ln.origin_mesh_m - centre) * scale)
        ln.axis_mesh = _round(ln.axis_mesh, 9)
        if ln.joint_type == "prismatic":  # metres scale with the object; radians do not
            ln.lower, ln.upper = ln.lower * scale, ln.upper * scale
        ln.lower, ln.upper = float(_round(ln.lower)), float(_round(ln.upper))
        if ln.lower != 0.0:
            if ln.has_children:
                raise AssertionError("a link with children must be closed at 0")
            rot, t = joint_motion(ln, -ln.lower)
            for part in ln.parts:
                part.prims = [p.moved(rot, t) for p in part.prims]
    return b
