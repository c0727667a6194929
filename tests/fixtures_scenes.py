"""Scene runs for tests: the one batch runner on a list of object records (no manifest file needed)."""

from __future__ import annotations

from pathlib import Path


def render_scenes(config, seed, records, data_root, out, count, workers=0, executor="local", force=False):
    """`count` scenes of `records` into `out` through batch.runner.run_dataset; its RunReport."""
    from opdsynth.assets.manifest import Manifest
    from opdsynth.batch.runner import RunConfig, ScenesJob, run_dataset

    cfg = RunConfig(
        out=Path(out), job=ScenesJob(config, count), seed=seed, workers=workers, executor=executor,
        objects="all", data_root=Path(data_root), force=force,
    )  # fmt: skip
    return run_dataset(cfg, resolved=(Manifest(str(data_root), tuple(records)), Path(data_root)))
