"""Procedural textures (render/textures.py), textured links, and the room's look (scenes/room_look.py)."""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from opdsynth.render.randomize import LINK_TEXTURES, MaterialRandomization, draw_materials
from opdsynth.render.textures import KINDS, PALETTES, PATTERNS, TextureSpec, texture_file, texture_image
from opdsynth.scenes.room_look import FLOORS, SUPPORTS, WALLS, draw_room_look, room_look_record
from opdsynth.scenes.sapien_scene import box_mesh


def test_textures_are_pure_seamless_and_valid():
    for kind in KINDS:
        spec = TextureSpec(kind, sorted(PALETTES[kind])[0], 1, 128)
        img = texture_image(spec)
        assert img.shape == (128, 128, 3) and img.dtype == np.uint8
        assert np.array_equal(img, texture_image(spec))
        assert not np.array_equal(img, texture_image(replace(spec, pattern=2)))
        f = img.astype(float)
        for axis in (0, 1):
            inner = np.abs(np.diff(f, axis=axis)).mean(axis=(1 - axis, 2))  # per column (row) boundary
            wrap = np.abs(np.take(f, 0, axis=axis) - np.take(f, -1, axis=axis)).mean()  # where repeats meet
            assert wrap <= inner.max() + 1.0, (kind, axis, wrap, inner.max())  # no seam beyond the pattern's own
        assert 5 < f.mean() < 250
    with pytest.raises(ValueError, match="expected one of wood, tiles, paint, carpet, metal"):
        TextureSpec("marble", "white", 0)
    with pytest.raises(ValueError, match="wood colour 'pine': expected one of ash_grey, birch"):
        TextureSpec("wood", "pine", 0)
    with pytest.raises(ValueError, match=f"pattern {PATTERNS}"):
        TextureSpec("wood", "oak", PATTERNS)


def test_texture_files_are_cached(tmp_path):
    import cv2

    spec = TextureSpec("tiles", "grey", 0, 64)
    path = texture_file(spec, tmp_path)
    assert path.name == "tiles-grey-0-64.png"
    stamp = path.stat().st_mtime_ns
    assert texture_file(spec, tmp_path) == path and path.stat().st_mtime_ns == stamp  # made once
    assert np.array_equal(cv2.imread(str(path))[..., ::-1], texture_image(spec))
    assert [p.name for p in tmp_path.iterdir()] == [path.name]  # no temporary left behind


def test_textured_links_are_drawn_last_so_other_draws_stay():
    links = [f"link_{i}" for i in range(60)]
    plain = draw_materials(MaterialRandomization(texture_fraction=0.0), 0, 7, "s", links)
    textured = draw_materials(MaterialRandomization(), 0, 7, "s", links)
    assert all(d.texture is None for d in plain)
    for a, b in zip(plain, textured, strict=True):
        assert replace(b, texture=None) == a  # shifts and colours as before textures existed
        assert b.texture is None or (b.base_color is not None and b.texture.kind in LINK_TEXTURES)
    n_colour = sum(d.base_color is not None for d in textured)
    n_tex = sum(d.texture is not None for d in textured)
    assert n_colour > 5 and 0.2 * n_colour < n_tex < 0.8 * n_colour


def _room():
    from opdsynth.scenes.placement import draw_room
    from opdsynth.scenes.records import SceneConfig, scene_rng

    return draw_room(SceneConfig(), scene_rng(0, 1_000_000, "room"))


def test_room_look_is_a_pure_draw_with_a_plain_record():
    room = _room()
    looks = [draw_room_look(room, 0, sid) for sid in range(1_000_000, 1_000_080)]
    assert looks[0] == draw_room_look(room, 0, 1_000_000) and looks[0] != looks[1]
    assert {lk.floor.texture.kind for lk in looks} == set(FLOORS)
    assert {lk.wall.texture.kind for lk in looks} == set(WALLS)
    assert {lk.support.texture.kind for lk in looks} == set(SUPPORTS)
    assert {lk.light.kind for lk in looks} == {"ceiling", "window"}
    for lk in looks:
        rec = room_look_record(lk)
        assert json.loads(json.dumps(rec)) == rec
        assert abs(np.linalg.norm(lk.light.direction_room) - 1.0) < 1e-9
        assert lk.light.direction_room[2] < 0  # shines down
        (lx, ly), h = room.size_m, room.wall_height_m
        p = np.array(lk.light.position_room)
        assert -1e-9 <= p[0] <= lx and -1e-9 <= p[1] <= ly and 0 < p[2] < h
        if lk.window is not None:
            wall = next(w for w in room.walls if w.name == lk.window.wall)
            axis = 0 if wall.normal_room[0] != 0 else 1
            face = wall.box_room[1][axis] if wall.normal_room[axis] > 0 else wall.box_room[0][axis]
            assert lk.window.centre_room[axis] == pytest.approx(face)  # on the wall's inner face
            assert lk.window.centre_room[2] + lk.window.size_m[1] / 2 < h
            assert rec["window"]["wall"] == wall.name


def test_box_mesh_faces_outward_with_uvs_in_metres():
    lo, hi = np.array([1.0, 2.0, -0.1]), np.array([3.0, 2.5, 0.0])
    v, t, n, uv = box_mesh(lo, hi, 0.5)
    assert v.shape == (24, 3) and t.shape == (12, 3) and n.shape == (24, 3) and uv.shape == (24, 2)
    assert np.allclose(v.min(0), (lo - hi) / 2) and np.allclose(v.max(0), (hi - lo) / 2)
    a, b, c = (v[t[:, k]] for k in range(3))
    face_n = np.cross(b - a, c - a)
    assert np.all(np.einsum("ij,ij->i", face_n, n[t[:, 0]]) > 0)  # counter-clockwise seen from outside
    centre = (a + b + c) / 3
    assert np.all(np.einsum("ij,ij->i", centre, n[t[:, 0]]) > 0)  # normals point away from the centre
    top = n[:, 2] > 0.5
    world = v[top] + (lo + hi) / 2
    assert np.allclose(uv[top], world[:, :2] / 0.5)  # the floor: x and y over the tile size


@pytest.mark.slow
@pytest.mark.render
def test_room_geometry_never_maps_to_a_link_and_is_textured(require_renderer, samples_root, tmp_path):
    """A built scene: floor, walls, skirting and window have link id 0; the object's pixels map to its links."""
    from opdsynth.assets.relabel import relabel_parts
    from opdsynth.render.plan import RenderConfig
    from opdsynth.scenes.geometry import object_geometry
    from opdsynth.scenes.plan import plan_scene
    from opdsynth.scenes.records import SceneConfig
    from opdsynth.scenes.sapien_scene import SceneRenderer

    root = tmp_path / "root"
    root.mkdir()
    (root / "40147").symlink_to(samples_root / "40147", target_is_directory=True)
    records = [o for o in relabel_parts(root, seed=0).objects if o.parts]
    geometry = {r.model_id: object_geometry(r, root) for r in records}
    config = SceneConfig(render=RenderConfig(size=96), objects=(1, 1), views=2)
    renderer = SceneRenderer(config.render)
    try:
        seen_room = 0
        for sid in (1_000_000, 1_000_001):
            plan = plan_scene(config, 0, sid, records, geometry)
            renderer.build(plan, root)
            assert renderer.room_look == draw_room_look(plan.room, plan.seed, plan.scene_id)
            names = {n for n, _ in renderer._statics}
            assert "floor" in names and (renderer.room_look.window is None) == ("window" not in names)
            for view in plan.views:
                frame = renderer.render(np.array(view.T_world_cam))
                assert set(np.unique(frame.link_ids)) <= set(range(len(renderer.links) + 1))
                room_px = (frame.link_ids == 0) & (frame.depth_m > 0)  # geometry hit that is no link
                seen_room += int(room_px.sum())
                alone = renderer.render_alone(1, np.array(view.T_world_cam))
                assert np.all(alone[frame.link_ids > 0] > 0)  # hiding the room keeps every object pixel
                floor = frame.rgb[room_px].astype(float)
                assert floor.std(axis=0).max() > 2.0  # textured and lit, not one flat colour
        assert seen_room > 0
    finally:
        renderer.close()


@pytest.mark.render
def test_a_textured_link_renders_and_restores(require_renderer, samples_root):
    from opdsynth.render.plan import LightSpec, RenderConfig
    from opdsynth.render.sapien_renderer import SapienRenderer

    renderer = SapienRenderer(RenderConfig(size=96))
    try:
        renderer.load(Path(samples_root) / "7179" / "mobility.urdf", LightSpec(0.4, ((0.3, 0.2, -0.9),), (1.0,)))
        T = np.eye(4)
        T[:3, :3] = [[0, 0, -1], [-1, 0, 0], [0, 1, 0]]  # looking along +x at the object's front (-x)
        T[:3, 3] = (-3.0, 0.0, 0.3)
        before = renderer.render(T).rgb
        cfg = MaterialRandomization(recolor_fraction=1.0, texture_fraction=1.0)
        draws = draw_materials(cfg, 0, 7179, "s", renderer.link_names)
        assert all(d.texture is not None for d in draws)
        renderer.set_material_draws(draws)
        textured = renderer.render(T).rgb
        assert np.abs(textured.astype(int) - before).mean() > 1.0
        flat = tuple(replace(d, texture=None) for d in draws)
        renderer.set_material_draws(flat)
        assert not np.array_equal(renderer.render(T).rgb, textured)  # the texture, not the colour, showed
        renderer.restore_materials()
        assert np.array_equal(renderer.render(T).rgb, before)
    finally:
        renderer.close()
