"""`--randomize` in scenes (issue 23): light, object materials, sensor depth and camera effects drawn per image
and recorded; labels (every annotation, and every image record but its looks) byte-identical to `none`."""

from __future__ import annotations

import json

import numpy as np
import pytest
from fixtures_scenes import render_scenes
from PIL import Image

from opdsynth.render.plan import RenderConfig
from opdsynth.render.randomize import randomize_config
from opdsynth.scenes.records import SceneConfig

pytestmark = [pytest.mark.render, pytest.mark.slow, pytest.mark.timeout(900)]  # rooms in each look
IDS = (7179, 45780, 20279)
LOOKS = ("randomization", "rgb_sha256")  # what differs between the two: the looks drawn, the pixels' hash


@pytest.fixture(scope="module")
def pair(require_renderer, samples_root, tmp_path_factory):
    from opdsynth.assets.relabel import relabel_parts

    records = [r for r in relabel_parts(samples_root, seed=0).objects if r.model_id in IDS]
    out = {}
    for name in ("none", "full"):
        render = RenderConfig(size=96, randomize=randomize_config(name))
        config = SceneConfig(render=render, objects=(2, 3), views=2, states=1, distractors=1)
        out[name] = tmp_path_factory.mktemp(name)
        report = render_scenes(config, 0, records, samples_root, out[name], 2)
        assert not report.failed, report.failed
    return out


def _split(root, split):
    path = root / "annotations" / f"MotionNet_{split}.json"
    return json.loads(path.read_text()) if path.is_file() else {"images": [], "annotations": []}


def test_labels_are_those_of_none(pair):
    images = 0
    for split in ("train", "valid", "test"):
        none, full = _split(pair["none"], split), _split(pair["full"], split)
        assert json.dumps(full["annotations"]) == json.dumps(none["annotations"]), split
        assert len(full["images"]) == len(none["images"]), split
        for a, b in zip(none["images"], full["images"], strict=True):
            assert "randomization" not in a["opdsynth"]
            looks = {k: b["opdsynth"].pop(k) for k in LOOKS}
            a["opdsynth"].pop("rgb_sha256")
            assert a == b
            drawn = looks["randomization"]
            assert drawn["preset"] == "full" and {"light", "materials", "depth_noise", "camera"} <= set(drawn)
            assert "environment_map" not in drawn  # a room hides it: scenes draw none
        images += len(none["images"])
    assert images > 0


def test_the_pictures_and_the_depth_change(pair):
    changed, depth_changed, n = [], 0, 0
    for png in sorted(pair["none"].glob("*/*.png")):
        if png.parent.name not in ("train", "valid", "test"):
            continue
        other = pair["full"] / png.parent.name / png.name
        a, b = (np.asarray(Image.open(p).convert("RGB"), np.int16) for p in (png, other))
        changed.append(float(np.abs(a - b).mean()))
        d = png.stem + "_d.png"
        depth = [np.asarray(Image.open(r / "depth" / d)) for r in (pair["none"], pair["full"])]
        depth_changed += bool((depth[0] != depth[1]).any())
        n += 1
    assert n > 0 and min(changed) > 1.0, changed  # every image looks different
    assert depth_changed == n  # sensor noise on every depth map
