"""Read one PartNet-Mobility object folder into typed, frozen records.

Frames: the object frame is the URDF root (`base`) frame, which is how SAPIEN loads the object with a
fixed root: z up, front towards -x, metres. Joint values are radians (revolute) or metres (prismatic).
Nothing here needs SAPIEN.
"""

from __future__ import annotations

import json
import math
import os
import re
import xml.etree.ElementTree as ET
from dataclasses import dataclass, field, replace
from functools import cached_property
from pathlib import Path

import numpy as np

URDF_NAME = "mobility.urdf"
SUPPORTED_JOINT_TYPES = ("revolute", "prismatic", "continuous", "fixed")
MOVING_JOINT_TYPES = ("revolute", "prismatic", "continuous")
ROTATING_JOINT_TYPES = ("revolute", "continuous")
_FORBIDDEN_XML = re.compile(rb"<!\s*(DOCTYPE|ENTITY)", re.IGNORECASE)


class AssetError(ValueError):
    """A PartNet-Mobility folder that cannot be used; the message names the object, the file and the problem."""

    def __init__(self, object_dir: Path | str, file: str, problem: str):
        self.object_dir = Path(object_dir)
        self.file = file
        self.problem = problem
        super().__init__(f"object {self.object_dir.name} ({self.object_dir}): {file}: {problem}")


@dataclass(frozen=True)
class Visual:
    mesh_path: Path  # absolute, inside the object folder
    mesh_relpath: str
    xyz_link: tuple[float, float, float]
    rpy_link: tuple[float, float, float]
    part_name: str  # PartNet part name from the visual name, e.g. "handle" of "handle-15"


@dataclass(frozen=True)
class Link:
    name: str
    visuals: tuple[Visual, ...]
    semantics_joint: str | None  # hinge | slider | heavy | static | free (semantics.txt)
    semantics_label: str | None  # e.g. rotation_door (semantics.txt)
    partnet_name: str | None  # mobility_v2.json `name`, e.g. cabinet_door
    part_names: tuple[str, ...]  # mobility_v2.json part names, e.g. (cabinet_door_surface, handle)

    @property
    def raw_labels(self) -> tuple[str, ...]:
        """Every raw label of the link, in the order the relabeller consults them."""
        labels = [self.partnet_name, self.semantics_label, *self.part_names]
        return tuple(dict.fromkeys(label for label in labels if label))

    @property
    def part_id(self) -> int | None:
        """N of `link_N`, the part id used in image names; None for other link names."""
        m = re.fullmatch(r"link_(\d+)", self.name)
        return int(m.group(1)) if m else None


@dataclass(frozen=True)
class Joint:
    name: str
    type: str  # revolute | prismatic | continuous | fixed
    parent: str
    child: str
    xyz_parent: tuple[float, float, float]
    rpy_parent: tuple[float, float, float]
    axis_joint: tuple[float, float, float]  # unit, in the joint (= child) frame
    lower: float  # rad or m; 0 for fixed; -inf for continuous (unbounded rotation)
    upper: float  # +inf for continuous
    axis_obj: tuple[float, float, float]  # unit, object frame, with every joint at 0
    origin_obj: tuple[float, float, float]  # a point on the axis, object frame, every joint at 0

    @property
    def is_moving(self) -> bool:
        return self.type in MOVING_JOINT_TYPES

    @property
    def is_continuous(self) -> bool:
        """An unlimited hinge (PartNet-Mobility `noLimit: true`): knobs, dials, wheels, turntables."""
        return self.type == "continuous"

    @property
    def rest_value(self) -> float:
        """Where a link that is not annotated is held: 0 on a continuous joint, else the lower limit."""
        return 0.0 if self.is_continuous else self.lower


@dataclass(frozen=True)
class ObjectAsset:
    model_id: int
    category: str
    root: Path
    links: tuple[Link, ...]
    joints: tuple[Joint, ...]
    mobility_v2_limits: dict = field(default_factory=dict, compare=False, hash=False)  # joint -> (lo, hi)

    def link(self, name: str) -> Link:
        for link in self.links:
            if link.name == name:
                return link
        raise KeyError(f"object {self.model_id}: no link {name!r}; links: {[x.name for x in self.links]}")

    def joint_of_child(self, link_name: str) -> Joint | None:
        return next((j for j in self.joints if j.child == link_name), None)

    @property
    def moving_joints(self) -> tuple[Joint, ...]:
        return tuple(j for j in self.joints if j.is_moving)

    def subtree(self, link_name: str) -> tuple[str, ...]:
        """The link and every link below it: all that moves with it."""
        out, todo = [], [link_name]
        while todo:
            name = todo.pop(0)
            out.append(name)
            todo.extend(j.child for j in self.joints if j.parent == name)
        return tuple(out)

    def rigid_subtree(self, link_name: str) -> tuple[str, ...]:
        """The link and the links fixed to it (through fixed joints only): what a part's mask covers.

        A knob, dial or handle on its own joint below a door moves with the door but is not the door.
        """
        out, todo = [], [link_name]
        while todo:
            name = todo.pop(0)
            out.append(name)
            todo.extend(j.child for j in self.joints if j.parent == name and not j.is_moving)
        return tuple(out)

    def rest_qpos(self) -> dict[str, float]:
        """Every moving joint at its rest value (lower limit; 0 for continuous joints)."""
        return {j.name: j.rest_value for j in self.moving_joints}

    @cached_property
    def root_link(self) -> str:
        children = {j.child for j in self.joints}
        roots = [link.name for link in self.links if link.name not in children]
        return roots[0]

    def link_poses_obj(self, qpos: dict[str, float] | None = None) -> dict[str, np.ndarray]:
        """4x4 pose of every link in the object frame for joint values `qpos` (missing joints at 0)."""
        qpos = qpos or {}
        poses = {self.root_link: np.eye(4)}
        pending = list(self.joints)
        while pending:
            progressed = False
            for joint in list(pending):
                if joint.parent in poses:
                    T = poses[joint.parent] @ _pose_matrix(joint.xyz_parent, joint.rpy_parent)
                    T = T @ _joint_motion(joint, float(qpos.get(joint.name, 0.0)))
                    poses[joint.child] = T
                    pending.remove(joint)
                    progressed = True
            if not progressed:
                raise AssetError(self.root, URDF_NAME, f"joints {[j.name for j in pending]} are not connected")
        return poses

    def link_points_link(self) -> dict[str, np.ndarray]:
        """Mesh vertices of each link in its own link frame (N x 3, metres)."""
        return _link_points(self)

    def points_obj(self, qpos: dict[str, float] | None = None, links: tuple[str, ...] | None = None) -> np.ndarray:
        poses = self.link_poses_obj(qpos)
        pts = []
        for name, p in self.link_points_link().items():
            if (links is None or name in links) and len(p):
                T = poses[name]
                pts.append(p @ T[:3, :3].T + T[:3, 3])
        return np.concatenate(pts) if pts else np.zeros((0, 3))

    def bbox_obj(self, qpos: dict[str, float] | None = None) -> tuple[np.ndarray, np.ndarray]:
        pts = self.points_obj(qpos)
        if len(pts) == 0:
            raise AssetError(self.root, URDF_NAME, "no mesh vertices: the object has no visible geometry")
        return pts.min(0), pts.max(0)


# ----------------------------------------------------------------------------------------------------------
# Reading


def load_object(object_dir: Path | str) -> ObjectAsset:
    """Read a PartNet-Mobility folder; raises AssetError naming the object, the file and the problem."""
    given = Path(object_dir)
    root = given.resolve()  # symlinked folders are fine; mesh paths are checked against the real folder
    if not root.is_dir():
        raise AssetError(given, ".", "not a directory")
    try:
        model_id = int(given.name)  # the name the user gave it, not the symlink's target
    except ValueError:
        raise AssetError(given, ".", f"folder name {given.name!r} is not an integer model id") from None
    meta = _read_json(root, "meta.json")
    category = meta.get("model_cat") if isinstance(meta, dict) else None
    if not isinstance(category, str) or not category:
        raise AssetError(root, "meta.json", "no 'model_cat' string")
    semantics = _read_semantics(root)
    mv2 = _read_json(root, "mobility_v2.json")
    if not isinstance(mv2, list):
        raise AssetError(root, "mobility_v2.json", "expected a JSON list of parts")
    mv2_by_link = {f"link_{e['id']}": e for e in mv2 if isinstance(e, dict) and "id" in e}
    tree = _parse_urdf(root)
    links = tuple(_read_link(root, el, semantics, mv2_by_link) for el in tree.findall("link"))
    if not links:
        raise AssetError(root, URDF_NAME, "no <link> elements")
    link_names = {link.name for link in links}
    joints = _read_joints(root, tree, link_names)
    _check_textures(root, {v.mesh_path for link in links for v in link.visuals})
    limits = {}
    for e in mv2:
        lim = (e.get("jointData") or {}).get("limit") if isinstance(e, dict) else None
        if lim and not lim.get("noLimit", False):
            scale = math.pi / 180.0 if e.get("joint") == "hinge" else 1.0
            limits[f"link_{e['id']}"] = (float(lim["a"]) * scale, float(lim["b"]) * scale)
    asset = ObjectAsset(model_id, category, root, links, joints, limits)
    _fill_axes_obj(asset)
    return asset


def _read_json(root: Path, name: str):
    path = root / name
    if not path.is_file():
        raise AssetError(root, name, "missing")
    try:
        return json.loads(path.read_text(encoding="utf-8"))
    except (json.JSONDecodeError, UnicodeDecodeError) as e:
        raise AssetError(root, name, f"malformed JSON: {e}") from None


def _read_semantics(root: Path) -> dict[str, tuple[str, str]]:
    path = root / "semantics.txt"
    if not path.is_file():
        raise AssetError(root, "semantics.txt", "missing")
    out = {}
    for n, line in enumerate(path.read_text(encoding="utf-8").splitlines(), 1):
        words = line.split()
        if not words:
            continue
        if len(words) != 3:
            raise AssetError(root, "semantics.txt", f"line {n}: expected 'link joint label', got {line!r}")
        out[words[0]] = (words[1], words[2])
    return out


def _parse_urdf(root: Path) -> ET.Element:
    path = root / URDF_NAME
    if not path.is_file():
        raise AssetError(root, URDF_NAME, "missing")
    data = path.read_bytes()
    if _FORBIDDEN_XML.search(data):
        raise AssetError(
            root, URDF_NAME, "DOCTYPE/ENTITY declarations are not allowed (entities are never expanded)"
        )
    try:
        tree = ET.fromstring(data)
    except ET.ParseError as e:
        raise AssetError(root, URDF_NAME, f"malformed XML: {e}") from None
    if tree.tag != "robot":
        raise AssetError(root, URDF_NAME, f"root element is <{tree.tag}>, expected <robot>")
    return tree


def _floats(root: Path, text: str | None, n: int, what: str, default: float = 0.0) -> tuple[float, ...]:
    if text is None:
        return (default,) * n
    try:
        vals = tuple(float(v) for v in text.split())
    except ValueError:
        raise AssetError(root, URDF_NAME, f"{what}: {text!r} is not {n} numbers") from None
    if len(vals) != n or not all(math.isfinite(v) for v in vals):
        raise AssetError(root, URDF_NAME, f"{what}: {text!r} is not {n} finite numbers")
    return vals


def _safe_mesh_path(root: Path, filename: str, where: str) -> Path:
    if filename.startswith(("/", "\\")) or re.match(r"^[A-Za-z]:", filename) or "://" in filename:
        raise AssetError(root, URDF_NAME, f"{where}: mesh path {filename!r} is absolute; it must be relative")
    path = (root / filename).resolve()
    if root not in path.parents:
        raise AssetError(root, URDF_NAME, f"{where}: mesh path {filename!r} escapes the object folder")
    if not path.is_file():
        raise AssetError(root, filename, f"mesh missing (referenced by {where})")
    return path


def _read_link(root: Path, el: ET.Element, semantics: dict, mv2_by_link: dict) -> Link:
    name = el.get("name")
    if not name:
        raise AssetError(root, URDF_NAME, "a <link> without a name")
    visuals = []
    for i, vis in enumerate(el.findall("visual")):
        mesh = vis.find("geometry/mesh")
        if mesh is None or not mesh.get("filename"):
            continue
        where = f"link {name!r} visual {i}"
        origin = vis.find("origin")
        xyz = _floats(root, origin.get("xyz") if origin is not None else None, 3, f"{where} origin xyz")
        rpy = _floats(root, origin.get("rpy") if origin is not None else None, 3, f"{where} origin rpy")
        part = (vis.get("name") or "").rsplit("-", 1)[0]
        relpath = mesh.get("filename")
        visuals.append(Visual(_safe_mesh_path(root, relpath, where), relpath, xyz, rpy, part))
    sem_joint, sem_label = semantics.get(name, (None, None))
    entry = mv2_by_link.get(name, {})
    parts = tuple(p.get("name", "") for p in entry.get("parts", []) if isinstance(p, dict))
    return Link(name, tuple(visuals), sem_joint, sem_label, entry.get("name"), parts)


_MTLLIB = re.compile(rb"^\s*mtllib\s+(.+?)\s*$", re.MULTILINE)
_TEXTURE_MAPS = re.compile(r"^\s*(map_\w+|bump|disp|decal|norm)\s+(.+?)\s*$", re.MULTILINE)


def _check_textures(root: Path, mesh_paths: set[Path]) -> None:
    """Every texture an OBJ's materials name must exist inside the folder: SAPIEN stops on a missing one."""
    checked: set[Path] = set()
    for mesh in sorted(mesh_paths):
        if mesh.suffix.lower() != ".obj":
            continue
        with mesh.open("rb") as f:
            head = f.read(1 << 16)  # mtllib comes before the geometry in every exporter we know
        for m in _MTLLIB.finditer(head):
            mtl = (mesh.parent / m.group(1).decode("utf-8", "replace")).resolve()
            if mtl in checked or not mtl.is_file():
                continue  # a missing MTL only loses colours; the renderer carries on
            checked.add(mtl)
            for t in _TEXTURE_MAPS.finditer(mtl.read_text(encoding="utf-8", errors="replace")):
                name = t.group(2).split()[-1]  # options such as -s 1 1 come before the file name
                tex = (mtl.parent / name).resolve()
                rel = os.path.relpath(mtl, root)
                if root not in tex.parents:
                    raise AssetError(root, rel, f"{t.group(1)} texture {name!r} escapes the object folder")
                if not tex.is_file():
                    raise AssetError(root, rel, f"{t.group(1)} texture {name!r} is missing ({tex})")


def _read_joints(root: Path, tree: ET.Element, link_names: set[str]) -> tuple[Joint, ...]:
    joints = []
    for el in tree.findall("joint"):
        name, jtype = el.get("name"), el.get("type")
        where = f"joint {name!r}"
        if jtype not in SUPPORTED_JOINT_TYPES:
            raise AssetError(
                root, URDF_NAME, f"{where}: unknown joint type {jtype!r}; valid: {SUPPORTED_JOINT_TYPES}"
            )
        parent, child = el.find("parent"), el.find("child")
        if parent is None or child is None:
            raise AssetError(root, URDF_NAME, f"{where}: needs <parent> and <child>")
        p, c = parent.get("link"), child.get("link")
        for link in (p, c):
            if link not in link_names:
                raise AssetError(root, URDF_NAME, f"{where}: link {link!r} does not exist")
        origin = el.find("origin")
        xyz = _floats(root, origin.get("xyz") if origin is not None else None, 3, f"{where} origin xyz")
        rpy = _floats(root, origin.get("rpy") if origin is not None else None, 3, f"{where} origin rpy")
        axis_el = el.find("axis")
        axis = np.array(_floats(root, axis_el.get("xyz") if axis_el is not None else "1 0 0", 3, f"{where} axis"))
        lower = upper = 0.0
        if jtype in MOVING_JOINT_TYPES:
            norm = float(np.linalg.norm(axis))
            if norm < 1e-9:
                raise AssetError(root, URDF_NAME, f"{where}: zero-length axis")
            axis = axis / norm
        if jtype == "continuous":  # unbounded: a <limit> may give effort/velocity, never a range
            lower, upper = -math.inf, math.inf
        elif jtype in MOVING_JOINT_TYPES:
            limit = el.find("limit")
            if limit is None or limit.get("lower") is None or limit.get("upper") is None:
                raise AssetError(root, URDF_NAME, f"{where}: a {jtype} joint needs <limit lower upper>")
            try:
                lower, upper = float(limit.get("lower")), float(limit.get("upper"))
            except ValueError:
                raise AssetError(root, URDF_NAME, f"{where}: limits {limit.attrib} are not numbers") from None
            if not (math.isfinite(lower) and math.isfinite(upper)):
                raise AssetError(root, URDF_NAME, f"{where}: limits lower={lower} upper={upper} are not finite")
            if lower > upper:
                raise AssetError(root, URDF_NAME, f"{where}: inverted limits lower={lower} > upper={upper}")
        joints.append(
            Joint(name, jtype, p, c, xyz, rpy, tuple(axis.tolist()), lower, upper, (0.0,) * 3, (0.0,) * 3)
        )
    return tuple(joints)


def _fill_axes_obj(asset: ObjectAsset) -> None:
    poses = asset.link_poses_obj()
    filled = []
    for j in asset.joints:
        T = poses[j.child]  # the child frame is the joint frame (URDF)
        axis = T[:3, :3] @ np.array(j.axis_joint)
        filled.append(replace(j, axis_obj=_tuple3(axis / np.linalg.norm(axis)), origin_obj=_tuple3(T[:3, 3])))
    object.__setattr__(asset, "joints", tuple(filled))


def _tuple3(v) -> tuple[float, float, float]:
    return (float(v[0]), float(v[1]), float(v[2]))


# ----------------------------------------------------------------------------------------------------------
# Kinematics and geometry


def rotation_rpy(rpy) -> np.ndarray:
    r, p, y = rpy
    cr, sr, cp, sp, cy, sy = math.cos(r), math.sin(r), math.cos(p), math.sin(p), math.cos(y), math.sin(y)
    Rx = np.array([[1, 0, 0], [0, cr, -sr], [0, sr, cr]])
    Ry = np.array([[cp, 0, sp], [0, 1, 0], [-sp, 0, cp]])
    Rz = np.array([[cy, -sy, 0], [sy, cy, 0], [0, 0, 1]])
    return Rz @ Ry @ Rx


def rotation_axis_angle(axis, angle_rad: float) -> np.ndarray:
    a = np.asarray(axis, float)
    a = a / np.linalg.norm(a)
    K = np.array([[0, -a[2], a[1]], [a[2], 0, -a[0]], [-a[1], a[0], 0]])
    return np.eye(3) + math.sin(angle_rad) * K + (1 - math.cos(angle_rad)) * (K @ K)


def _pose_matrix(xyz, rpy) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = rotation_rpy(rpy)
    T[:3, 3] = xyz
    return T


def _joint_motion(joint: Joint, q: float) -> np.ndarray:
    T = np.eye(4)
    if joint.type in ROTATING_JOINT_TYPES:
        T[:3, :3] = rotation_axis_angle(joint.axis_joint, q)
    elif joint.type == "prismatic":
        T[:3, 3] = np.array(joint.axis_joint) * q
    return T


def read_obj_vertices(path: Path) -> np.ndarray:
    """The `v` lines of a Wavefront OBJ as an N x 3 array (faces and materials are the renderer's business)."""
    rows = [line[2:].split()[:3] for line in path.read_bytes().splitlines() if line.startswith(b"v ")]
    if not rows:
        return np.zeros((0, 3))
    try:
        return np.array(rows, dtype=np.float64)
    except ValueError:
        raise AssetError(path.parent.parent, str(path.name), "unreadable vertex line in OBJ") from None


_POINT_CACHE: dict[tuple[str, float], dict[str, np.ndarray]] = {}


def _link_points(asset: ObjectAsset) -> dict[str, np.ndarray]:
    key = (str(asset.root), (asset.root / URDF_NAME).stat().st_mtime)
    if key not in _POINT_CACHE:
        out = {}
        for link in asset.links:
            pts = []
            for vis in link.visuals:
                v = read_obj_vertices(vis.mesh_path)
                pts.append(v @ rotation_rpy(vis.rpy_link).T + np.array(vis.xyz_link))
            out[link.name] = np.concatenate(pts) if pts else np.zeros((0, 3))
        if len(_POINT_CACHE) > 64:
            _POINT_CACHE.clear()
        _POINT_CACHE[key] = out
    return _POINT_CACHE[key]
