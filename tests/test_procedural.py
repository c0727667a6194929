"""Tests of opdsynth.assets.procedural: the PartNet-Mobility folder format, labels and kinematics.

The kinematics are checked with a small forward-kinematics of our own (numpy, from the URDF text),
independent of the generator's code; one object is also loaded with SAPIEN's URDF loader (physics
only, no render device needed) to check that SAPIEN reads the same joints.
"""

from __future__ import annotations

import json
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest

from opdsynth.assets.procedural import (
    CATEGORIES,
    MODEL_ID_BASE,
    GeneratedObject,
    make_object,
    make_objects,
    read_truth,
)

REPO = Path(__file__).resolve().parents[1]
LABEL_TABLE = json.loads((REPO / "assets_manifest" / "label_table.json").read_text())
ROOT_RPY = "1.570796326794897 0 -1.570796326794897"
SEM_TO_URDF = {"hinge": "revolute", "slider": "prismatic", "heavy": "fixed", "static": "fixed"}
TOL_M = 2e-3  # allowed overlap of closed parts with the body


# --- a minimal URDF forward kinematics -------------------------------------------------------------
@dataclass
class Joint:
    name: str
    type: str
    parent: str
    child: str
    xyz: np.ndarray
    rpy: np.ndarray
    axis: np.ndarray
    lower: float
    upper: float


def _vec(text: str | None, default=(0.0, 0.0, 0.0)) -> np.ndarray:
    return np.array([float(x) for x in text.split()]) if text else np.array(default, dtype=float)


def parse_urdf(path: Path) -> tuple[dict[str, list[tuple[np.ndarray, str]]], dict[str, Joint]]:
    """{link: [(visual origin xyz, mesh file)]}, {joint name: Joint}."""
    root = ET.parse(path).getroot()
    links = {}
    for ln in root.findall("link"):
        links[ln.get("name")] = [
            (_vec(v.find("origin").get("xyz")), v.find("geometry/mesh").get("filename"))
            for v in ln.findall("visual")
        ]
    joints = {}
    for j in root.findall("joint"):
        o = j.find("origin")
        lim = j.find("limit")
        ax = j.find("axis")
        joints[j.get("name")] = Joint(
            j.get("name"),
            j.get("type"),
            j.find("parent").get("link"),
            j.find("child").get("link"),
            _vec(o.get("xyz")),
            _vec(o.get("rpy")),
            _vec(ax.get("xyz")) if ax is not None else np.zeros(3),
            float(lim.get("lower")) if lim is not None else 0.0,
            float(lim.get("upper")) if lim is not None else 0.0,
        )
    return links, joints


def _urdf_type(sem_joint: str, urdf_type: str) -> str:
    """The URDF type semantics.txt implies: a hinge is revolute, or continuous when it is a knob/wheel/dial."""
    if sem_joint == "hinge" and urdf_type == "continuous":
        return "continuous"
    return SEM_TO_URDF[sem_joint]


def rot_rpy(rpy) -> np.ndarray:
    r, p, y = rpy
    rx = np.array([[1, 0, 0], [0, np.cos(r), -np.sin(r)], [0, np.sin(r), np.cos(r)]])
    ry = np.array([[np.cos(p), 0, np.sin(p)], [0, 1, 0], [-np.sin(p), 0, np.cos(p)]])
    rz = np.array([[np.cos(y), -np.sin(y), 0], [np.sin(y), np.cos(y), 0], [0, 0, 1]])
    return rz @ ry @ rx


def rot_axis(axis, angle: float) -> np.ndarray:
    x, y, z = np.asarray(axis, dtype=float) / np.linalg.norm(axis)
    k = np.array([[0, -z, y], [z, 0, -x], [-y, x, 0]])
    return np.eye(3) + np.sin(angle) * k + (1 - np.cos(angle)) * (k @ k)


def _tf(rot=None, t=None) -> np.ndarray:
    m = np.eye(4)
    if rot is not None:
        m[:3, :3] = rot
    if t is not None:
        m[:3, 3] = t
    return m


def joint_frames(
    joints: dict[str, Joint], q: dict[str, float]
) -> tuple[dict[str, np.ndarray], dict[str, np.ndarray]]:
    """World (object-frame) poses of every link, and of every joint frame (before its motion)."""
    by_child = {j.child: j for j in joints.values()}
    link_pose: dict[str, np.ndarray] = {"base": np.eye(4)}
    joint_pose: dict[str, np.ndarray] = {}

    def pose(link: str) -> np.ndarray:
        if link not in link_pose:
            j = by_child[link]
            frame = pose(j.parent) @ _tf(rot_rpy(j.rpy), j.xyz)
            joint_pose[j.name] = frame
            v = q.get(j.name, 0.0)
            if j.type in ("revolute", "continuous"):
                motion = _tf(rot_axis(j.axis, v))
            elif j.type == "prismatic":
                motion = _tf(t=j.axis / np.linalg.norm(j.axis) * v)
            else:
                motion = np.eye(4)
            link_pose[link] = frame @ motion
        return link_pose[link]

    for j in joints.values():
        pose(j.child)
    return link_pose, joint_pose


def obj_vertices(path: Path) -> np.ndarray:
    return np.array(
        [[float(x) for x in ln.split()[1:4]] for ln in path.read_text().splitlines() if ln.startswith("v ")]
    )


class Obj:
    """A generated object read back from disk: URDF, truth, and meshes per link."""

    def __init__(self, g: GeneratedObject) -> None:
        self.g = g
        self.links, self.joints = parse_urdf(g.path / "mobility.urdf")
        self.meshes = {ln: [(xyz, obj_vertices(g.path / f)) for xyz, f in vis] for ln, vis in self.links.items()}
        self.body = next(j.child for j in self.joints.values() if j.parent == "base")
        self.moving = [j for j in self.joints.values() if j.type != "fixed"]

    def closed_q(self) -> dict[str, float]:
        return {j.name: j.lower for j in self.moving}

    def world(self, q: dict[str, float]) -> dict[str, list[np.ndarray]]:
        poses, _ = joint_frames(self.joints, q)
        out = {}
        for ln, meshes in self.meshes.items():
            m = poses[ln]
            out[ln] = [(v + xyz) @ m[:3, :3].T + m[:3, 3] for xyz, v in meshes]
        return out

    def ancestors(self, link: str) -> set[str]:
        by_child = {j.child: j for j in self.joints.values()}
        out = set()
        while link in by_child:
            link = by_child[link].parent
            out.add(link)
        return out


# --- fixtures ------------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def generated(tmp_path_factory) -> tuple[Path, list[GeneratedObject]]:
    out = tmp_path_factory.mktemp("procedural")
    return out, make_objects(22, seed=7, out_dir=out)  # two of each category


@pytest.fixture(scope="module")
def loaded(generated) -> list[Obj]:
    return [Obj(g) for g in generated[1]]


def _files(folder: Path) -> dict[str, bytes]:
    return {str(p.relative_to(folder)): p.read_bytes() for p in sorted(folder.rglob("*")) if p.is_file()}


# --- API -------------------------------------------------------------------------------------------------
def test_ids_and_categories_cycle(generated):
    out, objs = generated
    assert [o.model_id for o in objs] == [MODEL_ID_BASE + i for i in range(22)]
    assert [o.category for o in objs] == list(CATEGORIES) * 2
    assert len(CATEGORIES) == 11
    for o in objs:
        assert o.parts, f"{o.category} {o.model_id} has no openable part"
        assert o.path == out / str(o.model_id)
    assert read_truth(out) == objs


def test_same_seed_same_bytes_other_seed_other_bytes(tmp_path):
    a = make_objects(11, seed=3, out_dir=tmp_path / "a")
    make_objects(11, seed=3, out_dir=tmp_path / "b")
    make_objects(11, seed=4, out_dir=tmp_path / "c")
    fa, fb, fc = (_files(tmp_path / k) for k in "abc")
    assert fa == fb
    assert fa.keys() != fc.keys() or any(fa[k] != fc[k] for k in fa)
    for o in a:  # objects differ from each other too
        assert fa[f"{o.model_id}/mobility.urdf"] != fc[f"{o.model_id}/mobility.urdf"]
    # regenerating into the same folder replaces it cleanly
    make_objects(11, seed=3, out_dir=tmp_path / "a")
    assert _files(tmp_path / "a") == fb


def test_category_subset_and_make_object(tmp_path):
    objs = make_objects(3, seed=1, out_dir=tmp_path, categories=["Oven", "Box"])
    assert [o.category for o in objs] == ["Oven", "Box", "Oven"]
    one = make_object("Safe", 42, np.random.default_rng(5), tmp_path / "single")
    assert one.path == tmp_path / "single" / "42"
    assert json.loads((one.path / "meta.json").read_text())["model_cat"] == "Safe"


@pytest.mark.parametrize(
    "kwargs, words",
    [
        ({"count": 0, "seed": 0}, ["count", "0"]),
        ({"count": 2, "seed": -1}, ["seed", "-1"]),
        ({"count": 2, "seed": 0, "categories": ["Chair"]}, ["Chair", "StorageFurniture", "Suitcase"]),
    ],
)
def test_bad_arguments(tmp_path, kwargs, words):
    with pytest.raises(ValueError) as err:
        make_objects(out_dir=tmp_path, **kwargs)
    for w in words:
        assert w in str(err.value)


def test_make_object_unknown_category(tmp_path):
    with pytest.raises(ValueError, match="Lamp.*Refrigerator"):
        make_object("Lamp", 1, np.random.default_rng(0), tmp_path)


# --- folder format ---------------------------------------------------------------------------------------
def test_folder_format(loaded):
    for o in loaded:
        folder = o.g.path
        root = ET.parse(folder / "mobility.urdf").getroot()
        assert root.tag == "robot" and root.find("link").get("name") == "base"
        (root_joint,) = [j for j in root.findall("joint") if j.find("parent").get("link") == "base"]
        assert root_joint.get("type") == "fixed" and root_joint.find("origin").get("rpy") == ROOT_RPY
        # meshes: relative, inside the folder, existing, with their MTL and textures
        for vis in o.links.values():
            for _, f in vis:
                assert not Path(f).is_absolute() and ".." not in Path(f).parts and f.startswith("textured_objs/")
                obj = folder / f
                assert obj.is_file()
                mtl = next(ln.split()[1] for ln in obj.read_text().splitlines() if ln.startswith("mtllib"))
                mtl_path = obj.parent / mtl
                for ln in mtl_path.read_text().splitlines():
                    if ln.startswith("map_Kd"):
                        tex = (mtl_path.parent / ln.split()[1]).resolve()
                        assert tex.is_file() and folder.resolve() in tex.parents
        # the visual offset is minus the link's cumulative joint origin (meshes in the common frame)
        by_child = {j.child: j for j in o.joints.values()}
        cumulative = {}
        for j in o.moving:
            cum, link = np.zeros(3), j.child
            while by_child[link].parent != "base":
                cum += by_child[link].xyz
                link = by_child[link].parent
            cumulative[j.child] = cum
            for xyz, _ in o.links[j.child]:
                np.testing.assert_allclose(xyz, -cum, atol=1e-6)
        # semantics.txt agrees with the URDF joint types, link by link
        sem = [ln.split() for ln in (folder / "semantics.txt").read_text().splitlines()]
        assert sorted(s[0] for s in sem) == sorted(k for k in o.links if k != "base")
        for name, joint, _label in sem:
            assert _urdf_type(joint, by_child[name].type) == by_child[name].type
        # mobility_v2.json: ids = link indices, limits in degrees for hinges, absolute origins
        mob = json.loads((folder / "mobility_v2.json").read_text())
        assert len(mob) == len(sem)
        for e in mob:
            j = by_child[f"link_{e['id']}"]
            assert _urdf_type(e["joint"], j.type) == j.type
            # knobs, dials, wheels and turntables are unlimited hinges, as in PartNet-Mobility
            assert e["jointData"].get("limit", {}).get("noLimit", False) == (j.type == "continuous")
            if j.type == "fixed":
                assert e["parent"] == -1 and e["jointData"] == {}
                continue
            assert f"link_{e['parent']}" == j.parent
            unit = 180 / np.pi if e["joint"] == "hinge" else 1.0
            assert e["jointData"]["limit"]["a"] == pytest.approx(j.lower * unit, abs=1e-6)
            assert e["jointData"]["limit"]["b"] == pytest.approx(j.upper * unit, abs=1e-6)
            np.testing.assert_allclose(e["jointData"]["axis"]["direction"], j.axis, atol=1e-9)
            np.testing.assert_allclose(e["jointData"]["axis"]["origin"], cumulative[j.child], atol=1e-6)
            # visuals are named '<part name>-<part id>' after the entry's parts
            urdf_link = next(x for x in root.findall("link") if x.get("name") == j.child)
            visual_names = {v.get("name") for v in urdf_link.findall("visual")}
            assert visual_names == {f"{p['name']}-{p['id']}" for p in e["parts"]}
            assert all(p["children"] == [] for p in e["parts"])
        meta = json.loads((folder / "meta.json").read_text())
        assert meta["model_cat"] == o.g.category and meta["anno_id"] == str(o.g.model_id)
        assert meta["version"] == "3" and meta["opdsynth_generated"] is True and len(meta["model_id"]) == 32


def test_size_and_scale(loaded):
    for o in loaded:
        size = sum(p.stat().st_size for p in o.g.path.rglob("*") if p.is_file())
        assert size < 600_000, f"{o.g.model_id}: {size} bytes"
        pts = np.concatenate([v for vs in o.world(o.closed_q()).values() for v in vs])
        diag = float(np.linalg.norm(pts.max(0) - pts.min(0)))
        assert 1.5 <= diag <= 2.5


def test_triangles_wind_counter_clockwise(generated):
    _, objs = generated
    for o in objs[:11]:
        for path in sorted((o.path / "textured_objs").glob("*.obj")):
            v, vn, faces = [], [], []
            for ln in path.read_text().splitlines():
                if ln.startswith("v "):
                    v.append([float(x) for x in ln.split()[1:]])
                elif ln.startswith("vn "):
                    vn.append([float(x) for x in ln.split()[1:]])
                elif ln.startswith("f "):
                    faces.append([[int(i) - 1 for i in c.split("/")] for c in ln.split()[1:]])
            v, vn, f = np.array(v), np.array(vn), np.array(faces)
            geo = np.cross(v[f[:, 1, 0]] - v[f[:, 0, 0]], v[f[:, 2, 0]] - v[f[:, 0, 0]])
            shading = vn[f[:, 0, 2]] + vn[f[:, 1, 2]] + vn[f[:, 2, 2]]
            assert np.all(np.einsum("ij,ij->i", geo, shading) > 0), path


# --- labels ------------------------------------------------------------------------------------------------
def relabel(category: str, entry: dict, joint_type: str) -> str | None:
    """The relabeller's rule: joint name, then semantics label, then part names hit the table."""
    table = LABEL_TABLE["categories"][category]
    for raw in [entry["name"], entry["sem_label"], *(p["name"] for p in entry["parts"])]:
        if raw in table:
            label = table[raw]
            if label == "by_motion":
                rev = LABEL_TABLE["revolute_label"]
                label = rev.get(category, rev["default"]) if joint_type == "revolute" else "drawer"
            return label
    return None


def test_openable_parts_follow_the_label_table(loaded):
    fallbacks, renamed = 0, 0
    for o in loaded:
        folder = o.g.path
        sem = {s.split()[0]: s.split()[2] for s in (folder / "semantics.txt").read_text().splitlines()}
        mob = json.loads((folder / "mobility_v2.json").read_text())
        by_child = {j.child: j for j in o.joints.values()}
        truth = {p.link_name: p for p in o.g.parts}
        found = {}
        for e in mob:
            link = f"link_{e['id']}"
            if by_child[link].type == "fixed":
                continue
            label = relabel(o.g.category, {**e, "sem_label": sem[link]}, by_child[link].type)
            if label is not None:
                found[link] = label
                table = LABEL_TABLE["categories"][o.g.category]
                fallbacks += e["name"] not in table
                renamed += sem[link] != label
        assert found == {k: p.label for k, p in truth.items()}, (o.g.category, o.g.model_id)
        assert set(o.g.distractor_links) == {j.child for j in o.moving} - set(truth)
        if o.g.category != "Table":  # tables have casters only sometimes
            assert o.g.distractor_links, f"{o.g.category} {o.g.model_id} has no distractor"
    assert fallbacks > 0 and renamed > 0  # the relabeller has real work to do


def test_truth_matches_urdf(loaded):
    negative = 0
    for o in loaded:
        _, jpose = joint_frames(o.joints, o.closed_q())
        for p in o.g.parts:
            j = o.joints[p.joint_name]
            assert j.child == p.link_name and j.type == p.joint_type
            m = jpose[p.joint_name]
            np.testing.assert_allclose(m[:3, 3], p.origin_obj, atol=1e-6)
            np.testing.assert_allclose(m[:3, :3] @ j.axis, p.axis_obj, atol=1e-6)
            assert np.linalg.norm(p.axis_obj) == pytest.approx(1.0)
            assert (p.lower, p.upper) == (j.lower, j.upper) and p.closed_value == p.lower < p.upper
            negative += p.lower < 0
    assert negative > 0  # some parts close at a negative lower limit, like sample 20279


# --- kinematics and geometry ---------------------------------------------------------------------------------
def _centroid(vs: list[np.ndarray]) -> np.ndarray:
    return np.concatenate(vs).mean(axis=0)


def test_parts_open_outward(loaded):
    for o in loaded:
        closed = o.closed_q()
        extent = np.ptp(np.concatenate([v for vs in o.world(closed).values() for v in vs]), axis=0)
        before = o.world(closed)
        for p in o.g.parts:
            q = {**closed, p.joint_name: p.closed_value + 0.5 * (p.upper - p.lower)}
            after = o.world(q)
            moved = [p.link_name] + [ln for ln in o.links if p.link_name in o.ancestors(ln)]
            delta = _centroid([v for ln in moved for v in after[ln]]) - _centroid(
                [v for ln in moved for v in before[ln]]
            )
            what = (o.g.category, o.g.model_id, p.link_name, p.label, delta)
            if p.label == "lid":
                assert delta[2] > 0.02 * extent[2], what
            elif p.label == "door" and p.joint_type == "prismatic":  # sliding doors move sideways
                assert abs(delta[1]) > 0.05 * extent[1] and abs(delta[0]) < 1e-6, what
            else:  # drawers slide out of the front (-x), doors swing out of it
                assert delta[0] < -0.02 * extent[0], what
            # the other parts did not move
            for ln in o.links:
                if ln not in moved:
                    for a, b in zip(before[ln], after[ln], strict=True):
                        np.testing.assert_allclose(a, b, atol=1e-9)


def _overlap(a: np.ndarray, b: np.ndarray) -> float:
    """Penetration depth of two vertex sets' bounding boxes (0 when apart or touching)."""
    lo = np.maximum(a.min(0), b.min(0))
    hi = np.minimum(a.max(0), b.max(0))
    return float(max(0.0, np.min(hi - lo)))


def test_closed_parts_do_not_penetrate(loaded):
    for o in loaded:
        world = o.world(o.closed_q())
        body = world[o.body]
        moving = [j.child for j in o.moving]
        for i, ln in enumerate(moving):
            for m in world[ln]:
                for k, bm in enumerate(body):
                    assert _overlap(m, bm) < TOL_M, (o.g.category, o.g.model_id, ln, k)
                for other in moving[i + 1 :]:
                    if other in o.ancestors(ln) or ln in o.ancestors(other):
                        continue
                    for om in world[other]:
                        assert _overlap(m, om) < TOL_M, (o.g.category, o.g.model_id, ln, other)


def test_closed_parts_sit_in_front_or_on_top(loaded):
    for o in loaded:
        world = o.world(o.closed_q())
        body = np.concatenate(world[o.body])
        extent = np.ptp(body, axis=0)
        for p in o.g.parts:
            pts = np.concatenate(world[p.link_name])
            if p.label == "lid":  # a lid closes the top
                assert pts.max(0)[2] >= body.max(0)[2] - 1e-6
            else:  # a door or drawer is at the front plane of the body
                assert pts.min(0)[0] <= body.min(0)[0] + 0.1 * extent[0], (o.g.category, p.link_name)


# --- SAPIEN reads the same kinematics ------------------------------------------------------------------------
def test_sapien_loads_the_same_joints(loaded):
    import sapien

    picks = [
        next(x for x in loaded if x.g.category == "Safe"),  # a door with children: a nested chain
        next(x for x in loaded if any(p.lower < 0 for p in x.g.parts)),  # parts closed at lower < 0
    ]
    scene = sapien.Scene([sapien.physx.PhysxCpuSystem()])  # physics only: no render device needed
    loader = scene.create_urdf_loader()
    loader.fix_root_link = True
    for o in picks:
        builders, _, _ = loader.parse(str(o.g.path / "mobility.urdf"))
        for lb in builders[0].link_builders:
            lb.visual_records = []  # there is no render system; the collision meshes still load
        art = builders[0].build()
        joints = art.get_active_joints()
        ours = [o.joints[j.name] for j in joints]
        limits = [[-np.inf, np.inf] if j.type == "continuous" else [j.lower, j.upper] for j in ours]
        np.testing.assert_allclose(art.get_qlimits(), limits, atol=1e-5)
        for frac in (0.0, 0.7):
            q = np.array([j.lower + frac * (j.upper - j.lower) for j in ours])
            art.set_qpos(q)
            lpose, jpose = joint_frames(o.joints, {j.name: v for j, v in zip(ours, q, strict=True)})
            for sj, j, v in zip(joints, ours, q, strict=True):
                pose = sj.get_global_pose().to_transformation_matrix()
                axis = jpose[j.name][:3, :3] @ (j.axis / np.linalg.norm(j.axis))
                np.testing.assert_allclose(pose[:3, 0], axis, atol=1e-4)  # the joint axis is the frame's x
                # SAPIEN reports the child side of the joint: a prismatic frame travels with q
                shift = v * axis if j.type == "prismatic" else 0.0
                np.testing.assert_allclose(pose[:3, 3], jpose[j.name][:3, 3] + shift, atol=1e-4)
            for link in art.get_links():
                np.testing.assert_allclose(
                    link.entity_pose.to_transformation_matrix(), lpose[link.name], atol=1e-4
                )
            if frac == 0.0:  # all closed: SAPIEN's joint frames give the truth's axes and origins
                for p in o.g.parts:
                    sj = next(j for j in joints if j.name == p.joint_name)
                    pose = sj.get_global_pose().to_transformation_matrix()
                    shift = p.closed_value * np.array(p.axis_obj) if p.joint_type == "prismatic" else 0.0
                    np.testing.assert_allclose(pose[:3, 3] - shift, p.origin_obj, atol=1e-4)
                    np.testing.assert_allclose(pose[:3, 0], p.axis_obj, atol=1e-4)
