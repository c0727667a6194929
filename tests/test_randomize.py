"""Randomised looks (render/randomize.py): pure seeded draws, the depth noise model, and labels that never move."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from opdsynth.dataset.writer import depth_to_mm
from opdsynth.render.depth_noise import (
    DepthNoise,
    RenderSensorDepth,
    background_sensor_depth,
    correlation_px,
    depth_edges,
    depth_geometry,
    nguyen_sigma_m,
    noise_fields,
    noisy_depth,
    object_box,
    sensor_depth,
)
from opdsynth.render.envmaps import KINDS
from opdsynth.render.hashing import run_hash
from opdsynth.render.plan import RenderConfig, intrinsic_K
from opdsynth.render.randomize import (
    LightRandomization,
    MaterialRandomization,
    draw_light,
    draw_materials,
    kelvin_to_rgb,
    preset,
    randomize_config,
)

SMALL = {"views": 1, "random_states": 1, "size": 64, "backgrounds_per_image": 1}


def test_presets_and_the_hash_of_none_is_todays():
    assert not preset("none").enabled and preset("light").light and preset("light").materials is None
    full = preset("full")
    assert full.light and full.materials and full.depth
    # the default config hashes as it did before randomisation existed: finished datasets stay complete
    assert run_hash(RenderConfig(), 0, []) == "6ec55f87a431aad7"  # the hash at commit 6f35087
    assert run_hash(RenderConfig(randomize=full), 0, []) != run_hash(RenderConfig(), 0, [])
    assert run_hash(RenderConfig(shader="rt"), 0, []) != run_hash(RenderConfig(), 0, [])
    with pytest.raises(ValueError, match="none, light, full"):
        preset("heavy")
    with pytest.raises(ValueError, match="default, rt"):
        RenderConfig(shader="path")


def test_randomize_file_overrides_and_errors(tmp_path):
    f = tmp_path / "r.json"
    f.write_text(json.dumps({"light": {"kelvin_range": [3000, 4000]}, "depth": None, "materials": {}}))
    cfg = randomize_config("light", f)
    assert cfg.light.kelvin_range == (3000.0, 4000.0) and cfg.light.key_range == LightRandomization().key_range
    assert cfg.materials == MaterialRandomization() and cfg.depth is None
    f.write_text(json.dumps({"light": {"kelvin": 1}}))
    with pytest.raises(ValueError, match="unknown fields.*kelvin_range"):
        randomize_config("full", f)
    f.write_text(json.dumps({"lights": {}}))
    with pytest.raises(ValueError, match="valid: light, materials, depth"):
        randomize_config("full", f)
    f.write_text(json.dumps({"depth": {"dropout": -1}}))
    with pytest.raises(ValueError, match="depth.dropout"):
        randomize_config("full", f)
    assert not randomize_config("full").depth.keep_exact  # depth_exact/ only on request
    assert randomize_config("full", keep_exact_depth=True).depth.keep_exact
    with pytest.raises(ValueError, match="--keep-exact-depth needs depth noise"):
        randomize_config("light", keep_exact_depth=True)


def test_kelvin_to_rgb():
    warm, day, cold = kelvin_to_rgb(2700), kelvin_to_rgb(6600), kelvin_to_rgb(10000)
    assert warm[0] == 1.0 and warm[2] < 0.6  # tungsten: red, little blue
    assert min(day) > 0.95  # about white near 6500 K
    assert cold[2] == 1.0 and cold[0] < 0.9


def test_draws_are_pure_and_order_free():
    cfg = LightRandomization()
    a, b = draw_light(cfg, 3, 7, "7-0-0", 2), draw_light(cfg, 3, 7, "7-0-0", 2)
    assert a == b and a != draw_light(cfg, 3, 7, "7-0-1", 2) and a != draw_light(cfg, 4, 7, "7-0-0", 2)
    assert len(a.directions) == 2 and all(d[2] < 0 for d in a.directions)  # shining down
    assert all(np.linalg.norm(d) == pytest.approx(1.0) for d in a.directions)
    m = MaterialRandomization()
    ab = draw_materials(m, 0, 7, "s", ["a", "b"])
    ba = draw_materials(m, 0, 7, "s", ["b", "a"])
    assert ab == ba[::-1]
    many = draw_materials(m, 0, 7, "s", [f"l{i}" for i in range(400)])
    recoloured = np.mean([d.base_color is not None for d in many])
    assert 0.22 < recoloured < 0.38
    assert all(abs(d.roughness_shift) <= m.roughness_jitter for d in many)


def test_depth_noise_on_a_plane():
    """A fronto-parallel plane at 2 m: unbiased, spread as Nguyen's sigma and the disparity step allow, on the
    Kinect's disparity grid; unknown pixels stay unknown; the image border of the plane is an edge."""
    K, cfg = intrinsic_K(128, 50.0), DepthNoise(dropout=0.0)
    z = np.full((128, 128), 2.0, np.float32)
    z[:, :10] = 0.0
    noisy = noisy_depth(z, K, cfg, np.random.default_rng(0))
    inner = noisy[5:-5, 15:-5]
    assert (noisy[:, :10] == 0).all()
    assert (inner > 0).all()  # no holes inside a frontal plane
    assert abs(float(inner.mean()) - 2.0) < 0.002
    step = 2.0**2 * cfg.disparity_step_px / (cfg.focal_px * cfg.baseline_m)  # ~11.5 mm
    assert 0.5 * nguyen_sigma_m(np.float32(2.0), np.float32(0.0)) < inner.std() < step
    disparity = cfg.focal_px * cfg.baseline_m / inner
    np.testing.assert_allclose(
        disparity / cfg.disparity_step_px, np.round(disparity / cfg.disparity_step_px), atol=1e-3
    )
    assert (noisy[:, 10] == 0).mean() > 0.3  # holes along the silhouette
    assert nguyen_sigma_m(np.float32(1.0), np.float32(0.0)) == pytest.approx(0.0012 + 0.0019 * 0.36)


def test_axial_noise_is_correlated_between_neighbours_with_unit_variance():
    """A Gaussian of sigma s correlates neighbours by exp(-1 / (4 s^2)): 0.895 at 1.5 px. The default, 0.25
    degrees, is 1.2 px at 256 px and a 50-degree field of view."""
    assert correlation_px(intrinsic_K(256, 50.0), DepthNoise()) == pytest.approx(1.2, abs=0.01)
    for px, (lo, hi) in ((0.0, (-0.03, 0.03)), (1.5, (0.86, 0.93))):
        normal, uniform = noise_fields((256, 256), np.random.default_rng(2), px)
        assert abs(float(normal.std()) - 1.0) < 0.03 and abs(float(normal.mean())) < 0.08
        assert lo < float(np.corrcoef(normal[:, 1:].ravel(), normal[:, :-1].ravel())[0, 1]) < hi
        assert 0.0 <= uniform.min() and uniform.max() < 1.0


def test_depth_noise_holes_at_grazing_angles_and_edges():
    """A plane at 86 degrees to the optical axis: holes where the rays meet it beyond 80 degrees. A step from 1 m
    to 1.5 m: edges on both sides of it and nowhere else."""
    K, cfg = intrinsic_K(64, 50.0), DepthNoise(dropout=0.0)
    tilt = math.radians(4.0)
    xr = (np.arange(64, dtype=np.float32) - K[0, 2]) / K[0, 0]
    with np.errstate(divide="ignore"):
        z_row = 2.0 * math.sin(tilt) / (math.sin(tilt) - xr * math.cos(tilt))  # z = 2 m on the optical axis
    plane = np.tile(np.where(z_row > 0, z_row, 0.0), (64, 1)).astype(np.float32)
    assert (noisy_depth(plane, K, cfg, np.random.default_rng(1))[4:-4, 26:36] == 0).mean() > 0.9
    u = np.arange(64)
    step = np.where(u < 32, 1.0, 1.5).astype(np.float32) * np.ones((64, 1), np.float32)
    edges = depth_edges(step, cfg.edge_disparity_px, float(K[0, 0]) * cfg.baseline_m)
    assert edges[1:-1, 31:33].all() and not edges[1:-1, 5:25].any() and not edges[1:-1, 40:60].any()


def test_one_draw_per_render_matches_the_reference_and_is_shared_by_the_variants():
    """RenderSensorDepth computes the object's noise on its padded bounding box: the same as the whole-image
    reference with the same draws there. Every composite carries those object pixels; its background pixels are
    the background's own sensor depth (drawn once), moved back with the composite (within 1 mm: the shift is
    added in whole millimetres), with holes in the projector's shadow next to the object."""
    K, cfg = intrinsic_K(96, 50.0), DepthNoise()
    z = np.zeros((96, 96), np.float32)
    z[30:70, 20:60] = np.linspace(1.2, 1.6, 40, dtype=np.float32)[None, :]  # a slanted board
    z[45:55, 40:50] = 1.1  # a handle in front of it
    on = z > 0
    fast = RenderSensorDepth(z, on, K, cfg, np.random.default_rng(5))
    box = object_box(on)
    normal, uniform = np.zeros_like(z), np.ones_like(z)  # outside the box: no noise, no holes (nothing known)
    normal[box], uniform[box] = noise_fields(z[box].shape, np.random.default_rng(5), correlation_px(K, cfg))
    np.testing.assert_array_equal(fast.plain, sensor_depth(z, depth_geometry(z, K, cfg), cfg, normal, uniform))
    assert (fast.plain[~on] == 0).all() and (fast.plain[on] > 0).mean() > 0.7
    np.testing.assert_array_equal(fast.plain_mm, depth_to_mm(fast.plain))
    wall = np.full(z.shape, 3.0, np.float32)
    own = background_sensor_depth(wall, K, cfg, 0, "wall")
    assert background_sensor_depth(wall, K, cfg, 0, "wall") is own  # once per background
    bg_own = own.noisy_m[~on]
    assert 0.9 < (bg_own > 0).mean() < 1.0 and abs(float(bg_own[bg_own > 0].mean()) - 3.0) < 0.01
    for shift in (0.0, 0.5):
        noisy = fast.composite_mm(shift, own)
        assert noisy.dtype == np.uint16
        np.testing.assert_array_equal(noisy[on], fast.plain_mm[on])
        far = ~on & (own.noisy_m > 0)
        ring = np.zeros_like(on)  # around the board: a 1.2-1.6 m -> 3 m disparity drop of 7-10 px
        ring[29:71, 19:61] = True
        ring[30:70, 20:60] = False
        expected_mm = (own.noisy_m[far & ~ring] + shift) * 1000.0
        assert np.abs(noisy[far & ~ring].astype(np.float64) - expected_mm).max() <= 1.0 + 1e-3
        assert (noisy[~on & ~far] == 0).all()  # the background's own holes stay holes
        assert (noisy[ring] == 0).mean() > 0.4
    assert fast.composite_mm(0.5, None) is fast.plain_mm  # a background without depth: the object


def test_no_depth_beyond_the_sensors_range():
    """Measured depth beyond max_range_m (5 m by default, the Kinect's and the iPad LiDAR's) is a hole, in the
    object's own image and where a composite moves the background back past it; 0 switches the limit off."""
    K = intrinsic_K(64, 50.0)
    near_far = np.full((64, 64), 6.0, np.float32)
    near_far[:, :32] = 2.0
    for cfg, far_known in ((DepthNoise(dropout=0.0), False), (DepthNoise(dropout=0.0, max_range_m=0.0), True)):
        noisy = noisy_depth(near_far, K, cfg, np.random.default_rng(3))
        assert (noisy[4:-4, 4:28] > 0).all()  # within range: known
        assert (noisy[4:-4, 36:-4] > 0).all() == far_known
        wall = np.full((64, 64), 4.5, np.float32)
        own = background_sensor_depth(wall, K, cfg, 0, f"wall-{cfg.max_range_m}")
        assert (own.noisy_mm[8:-8, 8:-8] > 0).mean() > 0.95  # 4.5 m: in range
        on = np.zeros((64, 64), bool)
        on[20:40, 20:40] = True
        obj = np.where(on, np.float32(3.0), np.float32(0.0))
        fast = RenderSensorDepth(obj, on, K, cfg, np.random.default_rng(4))
        moved = fast.composite_mm(1.0, own)  # the wall at 5.5 m
        assert (moved[on] == fast.plain_mm[on]).all() and (fast.plain_mm[24:36, 24:36] > 0).all()
        assert ((moved[~on] > 0).mean() > 0.9) == far_known
        assert far_known or (moved[~on] == 0).all()


# ---- renders -------------------------------------------------------------------------------------------------


def _render(out, root, randomize: str, ids="all", keep_exact_depth=False):
    from opdsynth.batch.runner import ObjectsJob, RunConfig, run_dataset

    rcfg = RenderConfig(**SMALL, randomize=randomize_config(randomize, keep_exact_depth=keep_exact_depth))
    report = run_dataset(RunConfig(out=out, job=ObjectsJob(rcfg), data_root=root, objects=ids, workers=0, seed=0))
    assert not report.failed, report.failed


@pytest.mark.render
def test_labels_never_move_under_full_randomisation(require_renderer, samples_root, tmp_path):
    root = tmp_path / "root"
    root.mkdir()
    for mid in (40147, 7179):  # a door and a drawer; a many-part textured cabinet
        (root / str(mid)).symlink_to(samples_root / str(mid), target_is_directory=True)
    _render(tmp_path / "none", root, "none")
    _render(tmp_path / "full", root, "full", keep_exact_depth=True)
    none, full = tmp_path / "none", tmp_path / "full"
    maps = set()
    for split_file in sorted((none / "annotations").glob("*.json")):
        a, b = json.loads(split_file.read_text()), json.loads((full / "annotations" / split_file.name).read_text())
        assert a["annotations"] == b["annotations"]  # masks, boxes, areas, motion: every field
        assert len(a["images"]) == len(b["images"])
        for x, y in zip(a["images"], b["images"], strict=True):
            rz = y["opdsynth"].pop("randomization")
            assert x == y
            assert rz["preset"] == "full" and len(rz["light"]["directions_obj"]) == 2
            assert {m["link"] for m in rz["materials"]} and rz["depth_noise"]["exact_file_name"]
            maps.add(rz["environment_map"])
    assert len(maps - {None}) >= 2 and all(m is None or m.split("-")[0] in KINDS for m in maps)
    images = sorted(p.relative_to(none) for p in none.glob("[tv]*/*.png"))
    assert images
    changed_rgb = changed_depth = 0
    for rel in images:
        changed_rgb += (none / rel).read_bytes() != (full / rel).read_bytes()
        stem = rel.stem
        exact = (full / "depth_exact" / f"{stem}_d.png").read_bytes()
        assert exact == (none / "depth" / f"{stem}_d.png").read_bytes()  # the exact depth is today's
        changed_depth += (none / "depth" / f"{stem}_d.png").read_bytes() != (
            full / "depth" / f"{stem}_d.png"
        ).read_bytes()
    assert changed_rgb == len(images) and changed_depth == len(images)


@pytest.mark.render
def test_render_order_changes_no_byte(require_renderer, samples_root, tmp_path, monkeypatch):
    """Renders run grouped by environment map (render/looks.render_order); every look is set in full before each
    render, so any order gives the same files, byte for byte, and the records stay in plan order."""
    import opdsynth.render.pipeline as pipeline
    from opdsynth.render.looks import Looks

    root = tmp_path / "root"
    root.mkdir()
    (root / "7179").symlink_to(samples_root / "7179", target_is_directory=True)  # textured, many parts
    looks = [Looks(environment=e) for e in ("b", None, "a", "b", None)]
    assert pipeline.render_order(looks) == [1, 4, 2, 0, 3]  # no map first, then by name, plan order within
    assert pipeline.render_order(looks, first="b") == [0, 3, 1, 4, 2]  # the map set now first
    _render(tmp_path / "grouped", root, "full")
    monkeypatch.setattr(pipeline, "render_order", lambda looks, first=None: list(range(len(looks)))[::-1])
    _render(tmp_path / "reversed", root, "full")
    a, b = tmp_path / "grouped", tmp_path / "reversed"
    files = sorted(p.relative_to(a) for p in a.rglob("*") if p.is_file() and p.suffix in (".png", ".json"))
    files = [f for f in files if f.name != "report.json"]  # timings
    assert len([f for f in files if f.suffix == ".png"]) > 10
    for rel in files:
        assert (a / rel).read_bytes() == (b / rel).read_bytes(), rel


@pytest.mark.render
def test_exact_depth_only_on_request(require_renderer, samples_root, tmp_path):
    root = tmp_path / "root"
    root.mkdir()
    (root / "40147").symlink_to(samples_root / "40147", target_is_directory=True)
    _render(tmp_path / "full", root, "full")
    assert not (tmp_path / "full" / "depth_exact").exists() and any((tmp_path / "full" / "depth").iterdir())
    files = (tmp_path / "full" / "annotations").glob("*.json")
    images = [i for f in files for i in json.loads(f.read_text())["images"]]
    assert images and all(i["opdsynth"]["randomization"]["depth_noise"]["exact_file_name"] is None for i in images)


@pytest.mark.render
def test_material_and_light_edits_restore(require_renderer, samples_root):
    """Setting the plan's own light through the in-place path gives the same picture; a material draw changes
    colour but not the segmentation; restoring gives the loaded picture back, byte for byte."""
    from opdsynth.render.plan import LightSpec, look_at_T_world_cam
    from opdsynth.render.randomize import LightDraw
    from opdsynth.render.sapien_renderer import SapienRenderer

    r = SapienRenderer(RenderConfig(size=64))
    light = LightSpec(0.5, ((0.3, 0.2, -0.93), (-0.5, 0.4, -0.77)), (0.9, 0.45))
    r.load(samples_root / "40147" / "mobility.urdf", light)
    T = look_at_T_world_cam([-2.5, -0.8, 1.0], [0.0, 0.0, 0.0])
    first = r.render(T)
    same = LightDraw((0.5, 0.5, 0.5), light.directions, ((0.9,) * 3, (0.45,) * 3), (6500.0,) * 3)
    r.set_light_draw(same)
    np.testing.assert_array_equal(r.render(T).rgb, first.rgb)
    draws = draw_materials(MaterialRandomization(recolor_fraction=1.0), 0, 40147, "x", r.link_names)
    r.set_material_draws(draws)
    recoloured = r.render(T)
    assert (recoloured.rgb != first.rgb).any()
    np.testing.assert_array_equal(recoloured.link_ids, first.link_ids)
    np.testing.assert_array_equal(recoloured.depth_m, first.depth_m)
    plain = MaterialRandomization(roughness_jitter=0, metallic_jitter=0, specular_jitter=0, recolor_fraction=0)
    r.set_material_draws(draw_materials(plain, 0, 40147, "y", r.link_names))  # a draw that recolours nothing
    np.testing.assert_array_equal(r.render(T).rgb, first.rgb)
    r.set_material_draws(draws)
    r.restore_materials()
    np.testing.assert_array_equal(r.render(T).rgb, first.rgb)
    r.close()


@pytest.mark.render
def test_ray_traced_tiny_render(require_renderer, samples_root):
    """--shader rt on the CPU (lavapipe ray tracing), 32 x 32 at 1 sample: the same segmentation away from
    boundaries and the same depth as the rasteriser, a picture that is not empty; the process goes back to the rasteriser for later cameras."""
    from opdsynth.render.plan import LightSpec, look_at_T_world_cam
    from opdsynth.render.sapien_renderer import SapienRenderer

    light = LightSpec(0.5, ((0.3, 0.2, -0.93), (-0.5, 0.4, -0.77)), (0.9, 0.45))
    T = look_at_T_world_cam([-2.0, -0.5, 1.0], [0.0, 0.0, 0.0])
    frames = {}
    for shader in ("rt", "default"):
        r = SapienRenderer(RenderConfig(size=32, shader=shader, spp=1))
        r.load(samples_root / "11700" / "mobility.urdf", light)
        frames[shader] = r.render(T)
        r.close()
    rt, raster = frames["rt"], frames["default"]
    on = raster.link_ids > 0
    assert on.sum() > 50
    # the path tracer jitters each sample within its pixel: the two differ only on boundaries
    pad = np.pad(raster.link_ids, 1, mode="edge")
    interior = np.all(
        [pad[1 + dy : 33 + dy, 1 + dx : 33 + dx] == raster.link_ids for dy in (-1, 0, 1) for dx in (-1, 0, 1)],
        axis=0,
    )
    assert (rt.link_ids[interior] == raster.link_ids[interior]).all() and interior.sum() > 0.6 * 32 * 32
    both = interior & on
    assert float(np.median(np.abs(rt.depth_m[both] - raster.depth_m[both]))) < 0.02  # jittered within the pixel
    assert (rt.rgb[~(rt.link_ids > 0)] == 255).all() and rt.rgb[rt.link_ids > 0].std() > 1.0
    assert math.isfinite(float(rt.depth_m.sum()))


# ---- environment maps --------------------------------------------------------------------------------------


def test_brdf_table_and_own_maps(tmp_path):
    """The split-sum table's limits: a mirror seen head-on reflects everything (A + B = 1); at grazing view
    Fresnel moves the weight to B. The own maps are deterministic (their cache names never change)."""
    from opdsynth.render.envmaps import KINDS, brdf_lut, latlong

    t = brdf_lut()
    assert t.shape == (64, 64, 4) and t.dtype == np.float32
    assert t[-1, 0, :2].sum() == pytest.approx(1.0, abs=0.01)  # N.V ~ 1, roughness ~ 0
    assert t[0, 0, 1] > t[0, 0, 0]  # grazing
    assert (t[..., :2] >= 0).all() and (t[..., :2].sum(-1) <= 1.001).all()
    for kind in KINDS:
        a = latlong(kind, 64)
        assert a.shape == (32, 64, 3) and a.dtype == np.uint8 and np.array_equal(a, latlong(kind, 64))
    with pytest.raises(ValueError, match="overcast, sunset, studio, window_room"):
        latlong("beach")
    assert randomize_config("full").environment.none_probability == 0.2
    assert randomize_config("full", envmaps=tmp_path).environment.folder == str(tmp_path.resolve())
    with pytest.raises(ValueError, match="--envmaps needs environment maps"):
        randomize_config("light", envmaps=tmp_path)
    with pytest.raises(ValueError, match="not a folder"):
        randomize_config("full", envmaps=tmp_path / "missing")


def _metallic_renderer(samples_root, size=64):
    from opdsynth.render.plan import LightSpec
    from opdsynth.render.sapien_renderer import SapienRenderer

    r = SapienRenderer(RenderConfig(size=size))
    r.load(samples_root / "40147" / "mobility.urdf", LightSpec(0.3, ((0.3, 0.2, -0.93),), (0.6,)))
    for _, m, _ in r._material_parts():
        m.metallic, m.roughness = 1.0, 0.25
    return r


@pytest.mark.render
def test_a_map_set_after_the_camera_gets_the_brdf_table(require_renderer, samples_root, tmp_path, monkeypatch):
    """SAPIEN picks a camera's BRDF table when the camera is made; opdsynth's cameras are made without a map
    (and so with the flat zero table). A map set later must bring the real table: the picture is the same as
    with a camera made after the map, and not the dark one that the zero table gives a metallic object."""
    import cv2
    import sapien

    from opdsynth.render.envmaps import environment_maps, latlong
    from opdsynth.render.plan import look_at_T_world_cam

    monkeypatch.setenv("OPDSYNTH_CACHE", str(tmp_path / "cache"))
    folder = tmp_path / "maps"
    folder.mkdir()
    cv2.imwrite(str(folder / "studio.png"), cv2.cvtColor(latlong("studio", 128), cv2.COLOR_RGB2BGR))
    (env,) = environment_maps(folder)
    assert (
        env.ktx.is_file() and env.ktx.parent == tmp_path / "cache" / "envmaps" and env.name.startswith("studio-")
    )
    assert environment_maps(folder) == (env,)  # converted once
    T = look_at_T_world_cam([-2.5, -0.8, 1.0], [0.0, 0.0, 0.0])
    pictures = {}
    for case in ("set_after", "made_after", "zero_table", "none"):
        r = _metallic_renderer(samples_root)
        if case == "set_after":
            r.render(T)
            r.set_environment_map(env)
        elif case == "made_after":
            r.scene.render_system.cubemap = sapien.render.RenderCubemap(str(env.ktx))
            r.camera = r.add_camera("made_after_the_map")
        elif case == "zero_table":  # the pitfall: the map, but the table of a camera made before it
            r.scene.render_system.cubemap = sapien.render.RenderCubemap(str(env.ktx))
        else:  # a map, then none again: as if none had been set
            r.set_environment_map(env)
            r.set_environment_map(None)
        f = r.render(T)
        pictures[case] = f.rgb[f.link_ids > 0].astype(float)
        r.close()
    np.testing.assert_array_equal(pictures["set_after"], pictures["made_after"])
    assert pictures["set_after"].mean() > pictures["zero_table"].mean() + 5  # reflections are back
    r = _metallic_renderer(samples_root)
    plain = r.render(T)
    r.close()
    np.testing.assert_array_equal(pictures["none"], plain.rgb[plain.link_ids > 0])


@pytest.mark.render
@pytest.mark.slow
def test_the_numpy_brdf_table_matches_sapiens(require_renderer, samples_root, tmp_path, monkeypatch):
    """Against SAPIEN's own 512 x 512 table (seconds of CPU on lavapipe): within a level on average."""
    import sapien

    from opdsynth.render.envmaps import ktx_for, latlong
    from opdsynth.render.plan import look_at_T_world_cam

    monkeypatch.setenv("OPDSYNTH_CACHE", str(tmp_path))
    env = ktx_for(latlong("window_room", 128), "window_room")
    T = look_at_T_world_cam([-2.5, -0.8, 1.0], [0.0, 0.0, 0.0])
    pictures = []
    for computed in (False, True):
        r = _metallic_renderer(samples_root, 96)
        r._computed_brdf_lut = computed
        r.scene.render_system.cubemap = sapien.render.RenderCubemap(str(env.ktx))
        r.camera = r.add_camera("c")
        pictures.append(r.render(T).rgb.astype(float))
        r.close()
    diff = np.abs(pictures[0] - pictures[1])
    assert diff.mean() < 1.0 and diff.max() < 16
