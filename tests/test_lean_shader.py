"""The lean shader (render/lean_shader.py): SAPIEN's default rasteriser without the passes and targets opdsynth never
reads. Its Color, Position and Segmentation must be byte-identical to SAPIEN's own, on real objects, plain, with
an environment map and with a shadowed light; and an installed SAPIEN whose shader differs must be named, not
half-edited. What it saves is measured by `make bench` (docs/scaling.md), not here."""

from __future__ import annotations

import math
import re
from pathlib import Path

import numpy as np
import pytest

from opdsynth.render import lean_shader
from opdsynth.render.plan import LightSpec, RenderConfig, look_at_T_world_cam

OBJECTS = (7179, 7236, 40147)  # textured; a drawer cabinet; a door and a drawer
LIGHT = LightSpec(0.45, ((0.3, 0.6, -1.0), (-0.5, -0.2, -1.0)), (0.9, 0.5))


def test_the_edits_apply_to_the_installed_sapien_and_leave_out_only_what_is_unread():
    root = lean_shader.sapien_shader_root()
    files = lean_shader.lean_sources(root / "default")
    default = {p.name for p in (root / "default").iterdir()}
    assert set(files) == default - set(lean_shader.LEFT_OUT)
    composite = files["composite0.frag"]
    for unread in ("outSegmentationView0", "outDepthLinear", "samplerLine", "samplerPoint", "colors[60]"):
        assert unread not in composite
    assert "outColor" in composite and "outPosition" in composite
    assert "outCustom" not in files["gbuffer.frag"] and "outSegmentation" in files["gbuffer.frag"]
    assert re.search(r"if \(depth == 1\) \{\n.*\n    return;", files["deferred.frag"])
    # what the edits do not name stays as SAPIEN wrote it
    edited = {e.file for e in lean_shader.EDITS}
    for name in set(files) - edited:
        assert files[name] == (root / "default" / name).read_text(), name


def test_a_sapien_whose_shader_differs_is_named_and_nothing_is_written(tmp_path):
    root = lean_shader.sapien_shader_root()
    copy = tmp_path / "vulkan_shader"
    (copy / "default").mkdir(parents=True)
    (copy / "common").mkdir()
    for p in (root / "default").iterdir():
        (copy / "default" / p.name).write_text(p.read_text())
    text = (copy / "default" / "composite0.frag").read_text()
    (copy / "default" / "composite0.frag").write_text(text.replace("outDepthLinear.x = position.z;", ""))
    with pytest.raises(lean_shader.LeanShaderUnavailable, match=r"composite0\.frag: the edit for linear depth"):
        lean_shader.lean_shader_dir(copy, tmp_path / "cache")
    assert not (tmp_path / "cache").exists() or not any((tmp_path / "cache").iterdir())


def test_the_folder_is_written_once_whole_and_found_again(tmp_path):
    first = lean_shader.lean_shader_dir(cache=tmp_path)
    again = lean_shader.lean_shader_dir(cache=tmp_path)
    assert first == again and (first.parent / "common" / "lights.glsl").is_file()
    assert sorted(p.name for p in tmp_path.iterdir()) == [first.parent.name]  # no temporary folder left
    assert not (first / "line.frag").exists()


def _T_world_cam(az_deg: float, el_deg: float, dist: float = 3.0) -> np.ndarray:
    az, el = math.radians(az_deg), math.radians(el_deg)
    eye = dist * np.array([math.cos(el) * math.cos(az), math.cos(el) * math.sin(az), math.sin(el)])
    return look_at_T_world_cam(eye, (0.0, 0.0, 0.0))


def _pictures(renderer, camera, T: np.ndarray) -> dict[str, np.ndarray]:
    from opdsynth.render.sapien_renderer import PICTURES, entity_pose_from_T_world_cam

    camera.set_entity_pose(renderer.sapien.Pose(entity_pose_from_T_world_cam(T)))
    renderer.scene.update_render()
    camera.take_picture()
    return {name: camera.get_picture(name) for name in PICTURES}


@pytest.mark.render
def test_lean_and_sapien_shaders_give_the_same_pictures(require_renderer, samples_root, monkeypatch):
    from opdsynth.render import sapien_renderer as sr
    from opdsynth.render.envmaps import environment_maps

    monkeypatch.delenv(lean_shader.ENV_SWITCH, raising=False)
    monkeypatch.setattr(sr, "_LEAN", [])
    renderer = sr.SapienRenderer(RenderConfig())
    assert sr._LEAN[0] is not None, "the lean shader was not used"
    lean_camera = renderer.camera
    monkeypatch.setattr(sr, "_LEAN", [None])  # SAPIEN's own shader for the next camera
    sapien_camera = renderer.add_camera("sapien")
    compared, on_object, first_color = 0, [], {}
    for condition in ("plain", "environment map", "shadowed light"):
        if condition == "environment map":
            renderer.set_environment_map(environment_maps()[1])
            sr.install_brdf_lut(sapien_camera)  # set_environment_map gives the renderer's own camera the table
        if condition == "shadowed light":
            renderer.scene.add_directional_light([0.4, -0.3, -1.0], [1.5, 1.4, 1.2], shadow=True)
        for model_id in OBJECTS:
            renderer.load(samples_root / str(model_id) / "mobility.urdf", LIGHT)
            limits = renderer.qlimits()
            renderer.set_qpos({j: lo + 0.6 * (hi - lo) for j, (lo, hi) in limits.items() if np.isfinite(hi)})
            for az, el in ((160.0, 25.0), (205.0, 40.0)):
                T = _T_world_cam(az, el)
                lean, own = _pictures(renderer, lean_camera, T), _pictures(renderer, sapien_camera, T)
                for name in lean:
                    a, b = lean[name], own[name]
                    key = f"{condition}, {model_id}, az {az}: {name}"
                    assert a.dtype == b.dtype and a.shape == b.shape, key
                    assert np.array_equal(a, b), f"{key}: {np.count_nonzero(a != b)} values differ"
                    compared += 1
                on_object.append((lean["Position"][..., 3] < 1.0).mean())
                first_color.setdefault(condition, lean["Color"])
    assert compared == 3 * len(OBJECTS) * 2 * 3
    assert 0.05 < min(on_object) and max(on_object) < 0.95  # objects in view: shaded pixels were compared
    plain, env, shadow = first_color.values()  # each condition changed the light, so it was tested
    assert not np.array_equal(plain, env) and not np.array_equal(env, shadow)
    renderer.close()


def test_switched_off_the_renderer_uses_sapiens_own_shader(monkeypatch):
    from opdsynth.render import sapien_renderer as sr

    monkeypatch.setenv(lean_shader.ENV_SWITCH, "0")
    monkeypatch.setattr(sr, "_LEAN", [])
    assert sr._lean_shader_dir() is None


def test_a_shader_that_cannot_be_made_warns_once_and_uses_sapiens(monkeypatch, tmp_path):
    from opdsynth.render import sapien_renderer as sr

    def unavailable(*args, **kwargs) -> Path:
        raise lean_shader.LeanShaderUnavailable("composite0.frag: the edit for the outputs matched 0 times")

    monkeypatch.delenv(lean_shader.ENV_SWITCH, raising=False)
    monkeypatch.setattr(sr, "_LEAN", [])
    monkeypatch.setattr(lean_shader, "lean_shader_dir", unavailable)
    with pytest.warns(UserWarning, match="SAPIEN's own shader is used .*matched 0 times"):
        assert sr._lean_shader_dir() is None
    assert sr._lean_shader_dir() is None  # looked for once per process


def test_the_segmentation_edits_apply_and_keep_what_decides_coverage():
    root = lean_shader.sapien_shader_root()
    files = lean_shader.segmentation_sources(root / "minimal")
    assert set(files) == {p.name for p in (root / "minimal").iterdir() if p.is_file()}
    gbuffer, original = files["gbuffer.frag"], (root / "minimal" / "gbuffer.frag").read_text()
    assert "computeDirectionalLight" not in gbuffer and "computeDirectionalLight" in original
    for kept in ("discard;", "outPositionSegmentation = ivec4(ivec3(inPosition * 1000), inSegmentation[1]);"):
        assert kept in gbuffer, kept
    assert files["gbuffer.vert"] == (root / "minimal" / "gbuffer.vert").read_text()  # the same triangles
    assert "lightBuffer.projectionMatrix" not in files["shadow.vert"]


@pytest.mark.slow
@pytest.mark.render
def test_the_segmentation_shader_gives_minimals_ids_in_scenes(require_renderer, samples_root, monkeypatch):
    """Scenes of real objects (a textured room, shadowed lights, supports): the link-id camera of the solo
    renders, with the segmentation shader, gives the ids of a camera with SAPIEN's minimal shader, for the whole
    scene and for each object drawn alone, and the ids of the scene's own (lean default) render."""
    from opdsynth.assets.relabel import relabel_parts
    from opdsynth.render import sapien_renderer as sr
    from opdsynth.scenes.geometry import object_geometry
    from opdsynth.scenes.plan import plan_scene
    from opdsynth.scenes.records import FIRST_SCENE_ID, SceneConfig
    from opdsynth.scenes.sapien_scene import SceneRenderer

    monkeypatch.delenv(lean_shader.ENV_SWITCH, raising=False)
    monkeypatch.setattr(sr, "_SEGMENTATION", [])
    records = [r for r in relabel_parts(samples_root, seed=0).objects if r.parts]
    geometry = {r.model_id: object_geometry(r, samples_root) for r in records}
    config = SceneConfig(render=RenderConfig(size=128), views=2)
    renderer = SceneRenderer(config.render, config.camera_spec)
    renderer.link_ids(np.eye(4))
    assert sr._SEGMENTATION[0] is not None, "the segmentation shader was not used"
    minimal = renderer.add_id_camera("minimal", "minimal")

    def minimal_ids(T):
        return renderer.ids_of(minimal, T)

    compared, covered = 0, []
    for k in range(2):
        plan = plan_scene(config, 0, FIRST_SCENE_ID + k, records, geometry)
        renderer.build(plan, samples_root)
        for state in plan.states[:2]:
            renderer.set_state(state)
            for view in plan.views_of(state):
                T = np.array(view.T_world_cam)
                ids = renderer.link_ids(T)
                assert np.array_equal(ids, minimal_ids(T)), (k, "whole scene")
                assert np.array_equal(ids, renderer.render(T).link_ids), (k, "the scene's render")
                for inst in list(renderer.articulations)[:2]:
                    with renderer.only([inst]):
                        alone = renderer.link_ids(T)
                        assert np.array_equal(alone, minimal_ids(T)), (k, inst)
                    covered.append((alone > 0).mean())
                compared += 1
    renderer.close()
    assert compared >= 4 and max(covered) > 0.01, (compared, covered)  # objects were in view


def test_switched_off_or_unavailable_the_solo_renders_use_minimal(monkeypatch):
    from opdsynth.render import sapien_renderer as sr

    monkeypatch.setenv(lean_shader.ENV_SWITCH, "0")
    monkeypatch.setattr(sr, "_SEGMENTATION", [])
    assert sr.segmentation_shader_dir() == "minimal"

    def unavailable(*args, **kwargs) -> Path:
        raise lean_shader.LeanShaderUnavailable("gbuffer.frag: the edit for the lighting matched 0 times")

    monkeypatch.delenv(lean_shader.ENV_SWITCH)
    monkeypatch.setattr(sr, "_SEGMENTATION", [])
    monkeypatch.setattr(lean_shader, "segmentation_shader_dir", unavailable)
    with pytest.warns(UserWarning, match="SAPIEN's minimal shader is used .*the lighting matched 0 times"):
        assert sr.segmentation_shader_dir() == "minimal"
    assert sr.segmentation_shader_dir() == "minimal"  # looked for once per process
