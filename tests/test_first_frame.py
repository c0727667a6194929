"""The first frame of a renderer process: the flat BRDF table keeps every picture. What it saves is measured by
`make bench` (`first_frame` in out/bench_render.json), not here: a timed test depends on the machine's load and on
which run fills Mesa's shader cache first.

Each measurement runs in a fresh interpreter (`opdsynth.render.warmup`), because a process computes SAPIEN's table
once and keeps it.
"""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest

from opdsynth.render.warmup import PICTURES, first_frame_cost

pytestmark = [pytest.mark.render, pytest.mark.slow]  # every sample rendered several ways
SAMPLE = 7179  # textured: Color depends on more than flat material colours
VIEWS = 3


@pytest.fixture(scope="module")
def both(require_renderer, samples_root, tmp_path_factory):
    tmp = tmp_path_factory.mktemp("first_frame")
    urdf = samples_root / str(SAMPLE) / "mobility.urdf"
    runs = {}
    for computed in (False, True):
        pictures = tmp / f"computed_{computed}.npz"
        runs[computed] = (first_frame_cost(urdf, VIEWS, computed, pictures), np.load(pictures))
    return runs


def test_flat_brdf_lut_renders_the_same_pictures(both):
    (flat, flat_pics), (computed, computed_pics) = both[False], both[True]
    assert flat["flat_brdf_lut"] and not computed["flat_brdf_lut"]
    assert (
        sorted(flat_pics.files)
        == sorted(computed_pics.files)
        == sorted(f"{n}_{k}" for n in PICTURES for k in range(VIEWS))
    )
    for key in flat_pics.files:
        a, b = flat_pics[key], computed_pics[key]
        assert a.shape == b.shape and a.dtype == b.dtype, key
        assert np.array_equal(a, b), f"{key}: {np.count_nonzero(a != b)} values differ"
    on_object = flat_pics["Position_0"][..., 3] < 1.0
    assert 0.05 < on_object.mean() < 0.95  # the object is in view: the comparison covers shaded pixels


def test_environment_map_keeps_the_computed_table(require_renderer, tmp_path):
    import cv2
    import sapien

    from opdsynth.render.sapien_renderer import use_flat_brdf_lut

    faces = []
    for name in ("px", "nx", "py", "ny", "pz", "nz"):
        path = tmp_path / f"{name}.png"
        cv2.imwrite(str(path), np.full((4, 4, 3), 128, np.uint8))
        faces.append(str(path))
    scene = sapien.Scene()
    camera = scene.add_camera("c", 8, 8, 1.0, 0.01, 10.0)
    assert use_flat_brdf_lut(scene, camera)
    scene.render_system.cubemap = sapien.render.RenderCubemap(*faces)
    assert not use_flat_brdf_lut(scene, camera)


def test_warm_up_keeps_the_pictures(require_renderer, samples_root):
    from opdsynth.render.plan import LightSpec, RenderConfig
    from opdsynth.render.sapien_renderer import SapienRenderer
    from opdsynth.render.warmup import views_around

    urdf = samples_root / str(SAMPLE) / "mobility.urdf"
    light = LightSpec(0.45, ((0.3, 0.6, -1.0),), (0.9,))
    frames = {}
    for warm in (True, False):
        r = SapienRenderer(RenderConfig())
        if warm:
            steps = r.warm_up()
            assert set(steps) == {"import_urdf_loader_s", "empty_frame_s"}
        r.load(urdf, light)
        frames[warm] = [r.render(T) for T in views_around(2)]
        r.close()
    for a, b in zip(frames[True], frames[False], strict=True):
        assert np.array_equal(a.rgb, b.rgb) and np.array_equal(a.depth_m, b.depth_m)
        assert np.array_equal(a.link_ids, b.link_ids) and a.link_ids.max() > 0


def test_warm_up_takes_the_urdf_loader_import_off_the_first_object(require_renderer):
    # What it saves in CPU seconds depends on the machine: `make bench` (first_frame section) measures it.
    # This checks, in a fresh interpreter, that the parser's imports happen in warm_up, before any object.
    probe = (
        "import sys, json\n"
        "from opdsynth.render.sapien_renderer import SapienRenderer\n"
        "from opdsynth.render.plan import RenderConfig\n"
        "r = SapienRenderer(RenderConfig())\n"
        "names = ('sapien.wrapper.urdf_loader', 'trimesh')\n"
        "before = [n in sys.modules for n in names]\n"
        "steps = r.warm_up()\n"
        "print(json.dumps({'before': before, 'after': [n in sys.modules for n in names], 'steps': sorted(steps)}))\n"
    )
    p = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, timeout=300)
    assert p.returncode == 0, p.stderr[-2000:]
    out = json.loads(p.stdout.strip().splitlines()[-1])
    assert out["before"] == [False, False] and out["after"] == [True, True], out
    assert out["steps"] == ["empty_frame_s", "import_urdf_loader_s"]


def test_8_bit_color_gives_the_same_frames_on_every_sample(require_renderer, samples_root):
    """The renderer reads Color back as 8-bit; the frames are those of rounding the float picture, and cameras
    made afterwards still get float Color."""
    from opdsynth.assets.relabel import relabel_parts
    from opdsynth.render.plan import RenderConfig, plan_object
    from opdsynth.render.sapien_renderer import SapienRenderer

    manifest = relabel_parts(samples_root)
    cfg = RenderConfig()
    u8, f32 = SapienRenderer(cfg), SapienRenderer(cfg, float_color=True)
    assert u8.color_u8 and not f32.color_u8
    checked = 0
    for rec in manifest.objects:
        plan = plan_object(cfg, 0, rec, 1)
        urdf = samples_root / str(rec.model_id) / "mobility.urdf"
        for r in (u8, f32):
            r.load(urdf, plan.light)
        for item in plan.items[::4]:
            frames = []
            for r in (u8, f32):
                r.set_qpos(dict(item.state.qpos))
                frames.append(r.render(np.array(item.view.T_world_cam)))
            a, b = frames
            assert a.rgb.dtype == b.rgb.dtype == np.uint8 and a.rgb.shape == b.rgb.shape
            assert np.array_equal(a.rgb, b.rgb), (
                f"{rec.model_id}: {np.count_nonzero(a.rgb != b.rgb)} values differ"
            )
            assert np.array_equal(a.depth_m, b.depth_m) and a.depth_m.dtype == b.depth_m.dtype == np.float32
            assert np.array_equal(a.link_ids, b.link_ids) and a.link_ids.dtype == b.link_ids.dtype == np.int32
            checked += int((a.link_ids > 0).sum())
    assert checked > 100_000  # object pixels compared
    assert u8.camera.get_picture("Color").dtype == np.uint8
    assert f32.camera.get_picture("Color").dtype == np.float32  # made after u8: SAPIEN's default is back


def test_reuse_freed_memory_is_applied_and_leaves_pictures_unchanged(require_renderer, samples_root, tmp_path):
    # The page faults it saves depend on the machine (glibc, kernel, core count): 63,707 -> 26,307 on the
    # later objects here, 50,339 -> 44,995 on a CI machine. `make bench` measures them (first_frame section);
    # this test checks what cannot vary: the setting is taken, and no picture changes.
    first, *more = (
        samples_root / str(i) / "mobility.urdf" for i in (7179, 45780, 40147, 47645, 7236, 20279, 11700)
    )
    runs = {}
    for reuse in (False, True):
        pictures = tmp_path / f"reuse_{reuse}.npz"
        runs[reuse] = first_frame_cost(first, 2, pictures=pictures, more=tuple(more), reuse_memory=reuse)
        runs[reuse]["pictures"] = np.load(pictures)
    assert runs[True]["reuse_freed_memory"] and not runs[False]["reuse_freed_memory"]
    later = [f"first_frame_{i}" for i in range(2, 2 + len(more))]
    assert all(k in runs[r]["steps"] for k in later for r in runs)  # every object was loaded and rendered
    a, b = runs[True]["pictures"], runs[False]["pictures"]
    assert all(np.array_equal(a[k], b[k]) for k in a.files) and len(a.files) == 2 * len(PICTURES)
