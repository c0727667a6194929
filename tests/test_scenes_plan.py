"""Scene planning without SAPIEN: determinism, rest placement (no overlap, on the floor or a support, back to a
wall), openings that clear walls and neighbours, and the clamp that makes them clear."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from opdsynth.assets.procedural.distractors import DISTRACTOR_KINDS, make_distractor, pieces_box
from opdsynth.scenes.geometry import PartBoxes, box_room, boxes_overlap, object_geometry, size_prior_m
from opdsynth.scenes.placement import opening_boxes, room_obstacles
from opdsynth.scenes.plan import draw_open_state, plan_scene
from opdsynth.scenes.records import SceneConfig
from opdsynth.scenes.states import clamp_openness, differs, opened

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
    notes = [[n for n in p.notes if n.startswith("object ")] for p in plans]  # one per object with no free place
    drawn = [len(p.objects) + len(n) for p, n in zip(plans, notes, strict=True)]
    assert min(drawn) >= 2 and max(drawn) <= 5
    assert sum(map(len, notes)) <= 0.1 * sum(drawn), [n for n in notes if n]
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
        obstacles += [(d.name, d.box_room) for d in p.distractors]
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


def test_drawn_states_open_a_part_by_the_minimum_differ_and_are_aimed_at(plans):
    config = SceneConfig()
    assert config.states >= 2
    for p in plans:
        assert [s.index for s in p.states] == [0] + [k for k in range(1, config.states + 1) if k not in p.states_left_out]  # fmt: skip
        for i, state in enumerate(p.states[1:], start=1):
            opens = opened(state, config.min_openness)
            assert opens, (p.scene_id, state.index)
            for os in state.objects:  # no sliver: a part is closed or open by the minimum
                assert all(ps.openness == 0.0 or ps.openness >= config.min_openness for ps in os.parts)
            assert all(differs(state, before, config.min_openness) for before in p.states[:i])
            assert 0 <= state.attempt < config.state_tries
            assert len(state.views) == config.views and p.views_of(state) == state.views
            opened_at = {inst for inst, _ in opens}
            assert all(v.intent == "objects" and opened_at & set(v.targets) for v in state.views)
        assert p.views_of(p.states[0]) == p.views
    assert sum(len(p.states) - 1 for p in plans) >= 0.9 * config.states * len(plans)


def test_a_redraw_starts_from_its_own_seeded_stream(pool, plans):
    records, geometry = pool
    p, config = plans[0], SceneConfig()
    args = (p.room, p.supports, p.objects, p.distractors, geometry, p.states[:1])
    first = draw_open_state(config, 3, p.scene_id, 1, 0, *args)
    assert first == p.states[1]
    again = draw_open_state(config, 3, p.scene_id, 1, first.attempt + 1, *args)
    assert again is not None and again.attempt > first.attempt and again != first
    assert again == draw_open_state(config, 3, p.scene_id, 1, first.attempt + 1, *args)
    assert draw_open_state(config, 3, p.scene_id, 1, config.state_tries, *args) is None


def test_distractors_stand_clear_of_everything_and_of_each_minimum_opening(pool, plans):
    _, geometry = pool
    config = SceneConfig()
    places = {"wall": 0, "interior": 0}
    for p in plans:
        notes = [n for n in p.notes if n.startswith("distractor ")]
        assert len(p.distractors) + len(notes) == config.distractors, p.notes
        lx, ly = p.room.size_m
        others = opening_boxes(p.objects, geometry, config.min_openness) + [
            (s.name, s.box_room) for s in p.supports
        ]
        for i, d in enumerate(p.distractors):
            places[d.place] += 1
            lo, hi = np.array(d.box_room[0]), np.array(d.box_room[1])
            assert (
                lo[2] == pytest.approx(0.0, abs=1e-9) and lo[0] >= 0 and lo[1] >= 0 and hi[0] <= lx and hi[1] <= ly
            )
            for name, box in others + [(e.name, e.box_room) for e in p.distractors[i + 1 :]]:
                assert not boxes_overlap(d.box_room, box, 1e-6), (p.scene_id, d.name, name)
            assert d.source == "procedural" and d.kind in DISTRACTOR_KINDS
            box_obj = pieces_box(d.pieces)
            np.testing.assert_allclose(box_room(*box_obj, d.scale, np.array(d.T_room_obj)), d.box_room, atol=1e-9)
            if d.place == "wall":
                wall = next(w for w in p.room.walls if w.name == d.wall)
                front = np.array(d.T_room_obj)[:3, :3] @ [-1.0, 0.0, 0.0]
                np.testing.assert_allclose(front[:2], wall.normal_room, atol=1e-9)
    assert places["wall"] >= 10 and places["interior"] >= 20, places


def test_no_distractors_when_off_and_partnet_ones_from_records_without_parts(pool, plans):
    records, geometry = pool
    off = plan_scene(SceneConfig(distractors=0), 3, SCENE_IDS[0], records, geometry)
    assert off.distractors == () and off.objects == plans[0].objects
    # the same objects without their parts, under other ids: PartNet-Mobility distractors of their split
    partless = [replace(r, model_id=r.model_id + 500_000, parts=()) for r in records]
    geo = {**geometry, **{r.model_id: replace(geometry[r.model_id - 500_000], model_id=r.model_id, parts=()) for r in partless}}  # fmt: skip
    config = SceneConfig(distractor_interior_share=0.0)
    mixed = [plan_scene(config, 3, sid, records + partless, geo) for sid in SCENE_IDS[:10]]
    ids = {r.model_id for r in partless}
    seen = [d for p in mixed for d in p.distractors if d.source == "partnet"]
    assert seen and all(d.record.model_id in ids and d.record.split == p.split for p in mixed for d in p.distractors if d.record)  # fmt: skip
    assert all(o.model_id not in ids for p in mixed for o in p.objects)


def test_procedural_distractors_are_seeded_boxes_standing_on_the_floor():
    for kind in DISTRACTOR_KINDS:
        pieces = make_distractor(kind, np.random.default_rng(7))
        assert pieces == make_distractor(kind, np.random.default_rng(7))
        assert pieces != make_distractor(kind, np.random.default_rng(8))
        lo, hi = np.array(pieces_box(pieces))
        assert lo[2] == pytest.approx(0.0) and np.allclose(lo[:2], -hi[:2])
        assert all(np.all(np.array(pc.hi_obj) > np.array(pc.lo_obj)) for pc in pieces)
    with pytest.raises(ValueError, match="'sofa'.*table, chair, shelf, box"):
        make_distractor("sofa", np.random.default_rng(0))


@pytest.mark.parametrize(
    ("field", "value", "message"),
    [("states", -1, "states = -1"), ("state_tries", 0, "state_tries = 0"), ("distractors", -2, "distractors = -2"),
     ("min_openness", 0.0, "min_openness = 0.0"), ("distractor_interior_share", 1.5, "= 1.5")],
)  # fmt: skip
def test_scene_config_names_the_bad_value(field, value, message):
    with pytest.raises(ValueError, match=message):
        SceneConfig(**{field: value})
