"""Scene planning without SAPIEN: determinism, rest placement (no overlap, on the floor or a support, back to a
wall), openings that clear walls and neighbours, and the clamp that makes them clear."""

from __future__ import annotations

import math

import numpy as np
import pytest

from opdsynth.scenes.geometry import PartBoxes, box_room, boxes_overlap, object_geometry, size_prior_m
from opdsynth.scenes.plan import SceneConfig, clamp_openness, plan_scene, room_obstacles

SCENE_IDS = range(1_000_000, 1_000_040)


@pytest.fixture(scope="module")
def pool(samples_root):
    from opdsynth.assets.relabel import relabel_parts

    manifest = relabel_parts(samples_root, seed=0)
    records = [o for o in manifest.objects if o.parts]
    return records, {r.model_id: object_geometry(r, samples_root) for r in records}


@pytest.fixture(scope="module")
def plans(pool):
    records, geometry = pool
    return [plan_scene(SceneConfig(), 3, sid, records, geometry) for sid in SCENE_IDS]


def test_same_seed_same_plan(pool, plans):
    records, geometry = pool
    again = plan_scene(SceneConfig(), 3, SCENE_IDS[0], list(reversed(records)), dict(geometry))
    assert again == plans[0]
    assert plans[1] != plans[0]
    assert plan_scene(SceneConfig(), 4, SCENE_IDS[0], records, geometry) != plans[0]


def test_objects_come_from_one_split_and_fit_their_size_prior(plans):
    drawn = [len(p.objects) + len(p.notes) for p in plans]  # a note per object that found no free place
    assert min(drawn) >= 2 and max(drawn) <= 5
    assert sum(len(p.notes) for p in plans) <= 0.1 * sum(drawn), [p.notes for p in plans if p.notes]
    assert all("left out: no free place" in note for p in plans for note in p.notes)
    for p in plans:
        assert {o.record.split for o in p.objects} == {p.split}
        for o in p.objects:
            lo, hi = size_prior_m(o.record.category)
            height = o.box_room[1][2] - o.box_room[0][2]
            assert lo - 1e-9 <= o.height_prior_m <= hi + 1e-9 and height <= o.height_prior_m + 1e-9


def test_rest_boxes_do_not_overlap_and_stand_on_floor_or_support(plans):
    for p in plans:
        supports = {s.name: s.box_room for s in p.supports}
        boxes = [(f"object {o.instance}", o.box_room) for o in p.objects] + list(supports.items())
        boxes += room_obstacles(p.room)
        for i, (a, box_a) in enumerate(boxes):
            for b, box_b in boxes[i + 1 :]:
                if not (a.startswith(("x", "y", "floor")) and b.startswith(("x", "y", "floor"))):
                    assert not boxes_overlap(box_a, box_b, 1e-6), (p.scene_id, a, b)
        lx, ly = p.room.size_m
        for o in p.objects:
            lo, hi = np.array(o.box_room[0]), np.array(o.box_room[1])
            assert lo[0] >= 0 and lo[1] >= 0 and hi[0] <= lx and hi[1] <= ly, (p.scene_id, o.instance)
            floor_z = 0.0 if o.support == "floor" else supports[o.support][1][2]
            assert lo[2] == pytest.approx(floor_z, abs=1e-9)
            if o.support != "floor":  # the footprint lies on the support's top
                s_lo, s_hi = np.array(supports[o.support][0]), np.array(supports[o.support][1])
                assert np.all(lo[:2] >= s_lo[:2] - 1e-9) and np.all(hi[:2] <= s_hi[:2] + 1e-9)
            # the front (-x of the object) faces the room along its wall's inward normal
            wall = next(w for w in p.room.walls if w.name == o.wall)
            front = np.array(o.T_room_obj)[:3, :3] @ [-1.0, 0.0, 0.0]
            np.testing.assert_allclose(front[:2], wall.normal_room, atol=1e-9)


def test_openings_clear_walls_floor_supports_and_neighbours(pool, plans):
    _, geometry = pool
    opened = clamped = 0
    for p in plans:
        obstacles = room_obstacles(p.room) + [(s.name, s.box_room) for s in p.supports]
        objects = {o.instance: o for o in p.objects}
        for state in p.states[1:]:
            swept = []
            for os in state.objects:
                o = objects[os.instance]
                for ps in os.parts:
                    assert 0.0 <= ps.openness <= ps.target_openness + 1e-12
                    assert (ps.blocked_by is None) == (ps.openness == ps.target_openness)
                    clamped += ps.blocked_by is not None
                    if ps.openness > 0:
                        opened += 1
                        box = box_room(*geometry[o.model_id].part(ps.part_id).swept_obj(ps.openness), o.scale,
                                       np.array(o.T_room_obj))  # fmt: skip
                        swept.append((os.instance, box))
            for inst, box in swept:
                others = [b for i, b in swept if i != inst] + [q.box_room for q in p.objects if q.instance != inst]
                for other in [b for _, b in obstacles] + others:
                    assert not boxes_overlap(box, other), (p.scene_id, inst)
    assert opened >= 10 and clamped >= 1, (opened, clamped)


def _door(samples: int = 16) -> PartBoxes:
    """A 1 m door hinged at the origin about +z, closed along +y, opening towards -x over 90 degrees."""
    boxes = []
    for k in range(samples + 1):
        a = math.pi / 2 * k / samples
        end = (-math.sin(a), math.cos(a))
        boxes.append(((min(0.0, end[0]), 0.0, 0.0), (0.0, max(end[1], 0.0), 1.0)))
    return PartBoxes(0, tuple(boxes))


def test_clamp_openness_finds_the_largest_sampled_opening_that_clears():
    door, T = _door(), np.eye(4)
    assert clamp_openness(door, 0.8, 1.0, T, []) == (0.8, None)
    wall = ("x-wall", ((-5.0, -5.0, 0.0), (-0.5, 5.0, 2.0)))  # everything beyond x = -0.5
    openness, hit = clamp_openness(door, 1.0, 1.0, T, [wall])
    assert hit == "x-wall"
    k = round(openness * 16)
    assert openness == k / 16 and math.sin(math.pi / 2 * k / 16) <= 0.5 < math.sin(math.pi / 2 * (k + 1) / 16)
    # at twice the scale the door reaches the wall sooner
    assert clamp_openness(door, 1.0, 2.0, T, [wall])[0] < openness
    blocked = ("box", ((-1.0, 0.0, 0.0), (1.0, 2.0, 2.0)))  # overlaps the closed door itself
    assert clamp_openness(door, 0.6, 1.0, T, [blocked]) == (0.0, "box")
