"""Objects load with visual shapes only (`load_visual_articulation`): rendering reads no collision shape, and
cooking their convex hulls was most of a load. The same links, joints, limits and poses as SAPIEN's own loader
(to float32's rounding: PhysX keeps a link's pose at its centre of mass, which moves without the hulls)."""

from __future__ import annotations

import numpy as np
import pytest

pytestmark = pytest.mark.render
OBJECTS = (7179, 7236, 40147)


def _state(art) -> tuple:
    links = [link.name for link in art.get_links()]
    joints = [j.name for j in art.get_active_joints()]
    limits = np.array(art.get_qlimits())
    q = np.array([lo + 0.4 * (hi - lo) if np.isfinite(hi) else 0.3 for lo, hi in limits], np.float32)
    art.set_qpos(q)
    poses = np.array([link.entity.pose.to_transformation_matrix() for link in art.get_links()])
    axes = np.array([j.get_global_pose().to_transformation_matrix() for j in art.get_active_joints()])
    return links, joints, limits, poses, axes


def test_visual_only_load_has_the_same_kinematics_and_no_collision_shapes(require_renderer, samples_root):
    import sapien

    from opdsynth.render.sapien_renderer import load_visual_articulation

    scene = sapien.Scene()
    for model_id in OBJECTS:
        urdf = samples_root / str(model_id) / "mobility.urdf"
        ours = load_visual_articulation(scene, urdf)
        assert all(not link.get_collision_shapes() for link in ours.get_links())
        assert any(
            link.entity.find_component_by_type(sapien.render.RenderBodyComponent) for link in ours.get_links()
        )
        a = _state(ours)
        scene.remove_articulation(ours)
        loader = scene.create_urdf_loader()
        loader.fix_root_link = True
        theirs = loader.load(str(urdf))
        assert any(link.get_collision_shapes() for link in theirs.get_links())  # what was dropped
        b = _state(theirs)
        scene.remove_articulation(theirs)
        assert a[0] == b[0] and a[1] == b[1], model_id
        assert np.array_equal(a[2], b[2]), model_id
        assert np.abs(a[3] - b[3]).max() < 1e-5 and np.abs(a[4] - b[4]).max() < 1e-5, model_id


def test_a_urdf_that_is_not_one_articulation_is_named(require_renderer, tmp_path):
    import sapien

    from opdsynth.render.sapien_renderer import load_visual_articulation

    urdf = tmp_path / "one_link.urdf"  # no joint: SAPIEN reads it as a loose body, not an articulation
    urdf.write_text(
        '<robot name="one"><link name="a"><visual><geometry><box size="1 1 1"/></geometry></visual></link></robot>'
    )
    with pytest.raises(RuntimeError, match=r"one_link\.urdf: SAPIEN reads 0 articulations and 1 loose bodies"):
        load_visual_articulation(sapien.Scene(), urdf)
