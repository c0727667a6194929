"""The hashes of an object run: the run's hash (`run_hash`: the render config, the seed, the background images)
and each object's content hash (`object_hash`: the run's hash and the object's manifest record), which its shard
carries as `content_hash` and a rerun compares to skip it. Each covers exactly what changes a written byte.
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import asdict

from opdsynth.assets.manifest import ObjectRecord
from opdsynth.render.backgrounds import Background
from opdsynth.render.plan import RenderConfig

NOT_IN_OUTPUT = ("encode_threads", "max_mesh_mb")  # settings that cannot change a written byte


def run_hash(config: RenderConfig, seed: int, backgrounds: list[Background], extra: dict | None = None) -> str:
    """The hash of an object run: what of `config` reaches the output, the seed and every background's name and
    pixels (report.json's `run_hash`)."""
    h = hashlib.sha256()
    output_config = {k: v for k, v in asdict(config).items() if k not in NOT_IN_OUTPUT}
    # settings added after datasets were made, left out at their defaults so that those datasets stay complete
    if not config.randomize.enabled:
        del output_config["randomize"]
    if config.shader == "default":
        del output_config["shader"], output_config["spp"]
    h.update(json.dumps({"config": output_config, "seed": seed, "extra": extra or {}}, sort_keys=True).encode())
    for bg in backgrounds:
        h.update(bg.name.encode())
        h.update(hashlib.sha256(bg.rgb.tobytes()).digest())
    return h.hexdigest()[:16]


def object_hash(run: str, record: ObjectRecord) -> str:
    """An object's content hash: the run's hash and everything the manifest says of the object (parts, closed
    states, held joints, split, box): relabelling an object differently (an override, a new closed state) makes
    its shard stale."""
    h = hashlib.sha256(run.encode())
    h.update(json.dumps(asdict(record), sort_keys=True, default=str).encode())
    return h.hexdigest()[:16]
