"""Dataset scale: same bytes whatever the parallelism, resume after SIGKILL, broken objects, shards, validate."""

from __future__ import annotations

import hashlib
import json
import os
import signal
import subprocess
import sys
from dataclasses import replace
from pathlib import Path

import pytest
from fixtures_objects import write_tiny_object

from opdsynth.batch.runner import ObjectsJob, RunConfig, run_dataset
from opdsynth.dataset.validate import validate_dataset
from opdsynth.render.plan import RenderConfig

pytestmark = [pytest.mark.render, pytest.mark.slow]  # pool, Ray, killed and resumed runs of a reference
SMALL = RenderConfig(views=2, random_states=1, backgrounds_per_image=2)
SMALL_ARGS = ["--views", "2", "--random-states", "1", "--backgrounds-per-image", "2"]


def tree_digest(root: Path) -> dict[str, str]:
    """sha256 of every dataset file (not the run report, which holds timings, nor the run's lock and staging)."""
    out = {}
    for p in sorted(root.rglob("*")):
        rel = p.relative_to(root).as_posix()
        if p.is_file() and not rel.startswith(("report", ".tmp", ".locks")):
            out[rel] = hashlib.sha256(p.read_bytes()).hexdigest()
    return out


@pytest.fixture(scope="module")
def small_root(samples_root, tmp_path_factory):
    root = tmp_path_factory.mktemp("small_root")
    for m in (20279, 7236, 47645):
        (root / str(m)).symlink_to(samples_root / str(m), target_is_directory=True)
    return root


@pytest.fixture(scope="module")
def reference(require_renderer, small_root, tmp_path_factory):
    out = tmp_path_factory.mktemp("ref")
    rep = run_dataset(RunConfig(out=out, job=ObjectsJob(SMALL), data_root=small_root, objects="all", workers=0))
    assert not rep.failed
    return out


@pytest.mark.slow  # a pool run and a Ray run of the reference
def test_same_bytes_with_two_workers_and_ray(reference, small_root, tmp_path):
    ref = tree_digest(reference)
    assert any(k.startswith("annotations/") for k in ref) and len(ref) > 50
    two = tmp_path / "two"
    run_dataset(RunConfig(out=two, job=ObjectsJob(SMALL), data_root=small_root, objects="all", workers=2))
    assert tree_digest(two) == ref
    per_object = json.loads((two / "report.json").read_text())["per_task"]
    assert len({r["pid"] for r in per_object}) == 2 and os.getpid() not in {r["pid"] for r in per_object}
    assert all(r["start_unix_s"] < r["end_unix_s"] for r in per_object)
    assert {r["lavapipe_threads"] for r in per_object} == {max(1, len(os.sched_getaffinity(0)) // 2)}
    import ray  # noqa: F401 - part of the test environment (requirements.lock): a missing ray fails, not skips

    ray_out = tmp_path / "ray"
    rep = run_dataset(
        RunConfig(
            out=ray_out, job=ObjectsJob(SMALL), data_root=small_root, objects="all", workers=2, executor="ray"
        )
    )
    assert not rep.failed, rep.failed
    assert tree_digest(ray_out) == ref
    # each Ray task holds one CPU, and its renderer is told so
    assert {r["lavapipe_threads"] for r in json.loads((ray_out / "report.json").read_text())["per_task"]} == {1}


def test_objects_start_longest_first(samples_root):
    """The executors get the objects with the most renders first, so that workers finish together."""
    from opdsynth.assets.relabel import relabel_parts
    from opdsynth.batch.jobs import longest_first
    from opdsynth.render.pipeline import ObjectTask
    from opdsynth.render.plan import plan_object, planned_renders

    records = relabel_parts(samples_root).objects
    tasks = [ObjectTask(r, "", SMALL, 0, "", None, "", 0) for r in records]
    ordered = [(-planned_renders(t.record, SMALL), t.record.model_id) for t in longest_first(tasks)]
    assert len({n for n, _ in ordered}) > 1, ordered  # the samples have one or two parts
    assert ordered == sorted(ordered)  # most renders first, ties by id
    assert [t.record.model_id for t in longest_first(tasks[::-1])] == [m for _, m in ordered]
    for r in records:
        assert planned_renders(r, SMALL) == len(plan_object(SMALL, 0, r, 1).items)


def test_killed_run_resumes_to_identical_output(reference, small_root, tmp_path):
    """The render (one process, --workers 0) SIGKILLs itself once the last object in line has written two images
    (the fault-injection hook, no race with a poll): the objects before it are complete, it left nothing in the
    dataset, and the rerun completes to the reference's bytes."""
    from opdsynth.assets.relabel import relabel_parts
    from opdsynth.batch.jobs import longest_first
    from opdsynth.render.pipeline import ObjectTask

    order = [
        t.task_id
        for t in longest_first(
            [ObjectTask(r, "", SMALL, 0, "", None, "", 0) for r in relabel_parts(small_root).objects]
        )
    ]
    out = tmp_path / "killed"
    cmd = [
        sys.executable,
        "-m",
        "opdsynth_cli.main",
        "render",
        "--data-root",
        str(small_root),
        "--objects",
        "all",
        "--out",
        str(out),
        "--workers",
        "0",
        *SMALL_ARGS,
    ]
    env = {**os.environ, "OPDSYNTH_FAULT_INJECT": f"crash-after-images:{order[-1]}:2"}
    killed = subprocess.run(cmd, env=env, capture_output=True, text=True)
    assert killed.returncode == -signal.SIGKILL, killed.stderr[-2000:]
    shards = sorted(int(s.stem) for s in (out / "shards").glob("*.json"))
    assert shards == sorted(order[:-1])
    for s in (out / "shards").glob("*.json"):
        json.loads(s.read_text())  # no corrupt JSON
    assert not list(out.glob(f"*/{order[-1]}-*")) and len(list((out / ".tmp").rglob("*.png"))) >= 2
    rerun = subprocess.run(cmd, capture_output=True, text=True)
    assert rerun.returncode == 0, rerun.stderr
    assert "already complete" in rerun.stderr
    assert tree_digest(out) == tree_digest(reference)
    assert not (out / ".tmp").exists()


def test_rerun_skips_complete_and_rerenders_other_config(reference, small_root, tmp_path):
    out = tmp_path / "again"
    run_dataset(RunConfig(out=out, job=ObjectsJob(SMALL), data_root=small_root, objects="all", workers=0))
    rep = run_dataset(RunConfig(out=out, job=ObjectsJob(SMALL), data_root=small_root, objects="all", workers=0))
    assert all(r.skipped for r in rep.results)
    other = RenderConfig(views=1, random_states=1, backgrounds_per_image=1)
    rep = run_dataset(RunConfig(out=out, job=ObjectsJob(other), data_root=small_root, objects="all", workers=0))
    assert not any(r.skipped for r in rep.results) and all(r.ok for r in rep.results)
    names = {p.name for p in (out / "depth").iterdir()}
    assert not any("+bg1" in n for n in names), "files of the old config are removed"
    assert validate_dataset(out)[0]


def test_rerun_rerenders_an_object_whose_manifest_record_changed(reference, small_root, tmp_path):
    from opdsynth.assets.manifest import load_manifest
    from opdsynth.assets.relabel import relabel_parts

    manifest_path = tmp_path / "m.json"
    relabel_parts(small_root).save(manifest_path)
    out = tmp_path / "relabelled"
    cfg = RunConfig(
        out=out, job=ObjectsJob(SMALL), data_root=small_root, manifest=manifest_path, objects="all", workers=0
    )
    run_dataset(cfg)
    # a reviewer moves the closed state of 20279's drawer: only that object is rendered again
    m = load_manifest(manifest_path)
    drawer = m.object(20279).parts[0]
    moved = replace(m.object(20279), parts=(replace(drawer, closed_value=drawer.closed_value + 0.05),))
    replace(m, objects=tuple(moved if o.model_id == 20279 else o for o in m.objects)).save(manifest_path)
    rep = run_dataset(cfg)
    assert {r.task_id for r in rep.results if not r.skipped} == {20279} and not rep.failed
    closed = json.loads((out / "shards" / "20279.json").read_text())["annotations"][0]["motion"]["closedValue"]
    assert closed == pytest.approx(drawer.closed_value + 0.05)


def test_shards_then_merge_equal_one_run(reference, small_root, tmp_path):
    out = tmp_path / "sharded"
    for i in range(2):
        run_dataset(
            RunConfig(
                out=out,
                job=ObjectsJob(SMALL),
                data_root=small_root,
                objects="all",
                workers=0,
                shard=(i, 2),
                merge=False,
            )
        )
    from opdsynth.dataset.writer import merge_shards

    merge_shards(out)
    ref = {k: v for k, v in tree_digest(reference).items()}
    assert tree_digest(out) == ref


def test_broken_objects_never_break_the_batch(require_renderer, samples_root, tmp_path):
    root = tmp_path / "root"
    root.mkdir()
    (root / "20279").symlink_to(samples_root / "20279", target_is_directory=True)
    write_tiny_object(root, 11, door_mesh="../../escape.obj")
    d = write_tiny_object(root, 12)
    (d / "mobility.urdf").write_text("<robot><link")
    write_tiny_object(root, 13, joint_type="fixed")  # no openable part
    d = write_tiny_object(root, 14)
    (d / "textured_objs" / "body.obj").write_text("v 0 0 0\nv 1 0 0\nf 1 2 9\n")  # face index out of range
    out = tmp_path / "out"
    from typer.testing import CliRunner

    from opdsynth_cli.main import app

    r = CliRunner().invoke(
        app,
        [
            "render",
            "--data-root",
            str(root),
            "--objects",
            "all",
            "--out",
            str(out),
            "--workers",
            "2",
            "--timeout",
            "120",
            *SMALL_ARGS,
        ],
    )
    assert r.exit_code == 1, r.output
    report = json.loads((out / "report.json").read_text())
    reasons = {f["task_id"]: f["error"] for f in report["failures"]}
    assert set(reasons) >= {11, 12, 13}, reasons
    assert "escapes the object folder" in reasons[11] and "malformed XML" in reasons[12]
    assert "no openable part" in reasons[13]
    assert (out / "shards" / "20279.json").is_file()
    assert validate_dataset(out)[0]


def test_crashed_and_hung_workers(require_renderer, small_root, tmp_path, monkeypatch):
    monkeypatch.setenv("OPDSYNTH_FAULT_INJECT", "crash:7236,hang:47645")
    out = tmp_path / "faults"
    rep = run_dataset(
        RunConfig(out=out, job=ObjectsJob(SMALL), data_root=small_root, objects="all", workers=2, timeout_s=20)
    )
    by_id = {r.task_id: r for r in rep.results}
    assert by_id[20279].ok
    assert not by_id[7236].ok and "died" in by_id[7236].error and "2 times" in by_id[7236].error
    assert not by_id[47645].ok and "timed out" in by_id[47645].error


def test_ray_missing_is_a_clear_error(monkeypatch):
    from opdsynth.batch.executors import run_ray

    monkeypatch.setitem(sys.modules, "ray", None)
    with pytest.raises(RuntimeError, match=r'pip install "opdsynth\[ray\]"'):
        next(run_ray([], None, 1))


def test_validate_finds_problems(reference, tmp_path):
    import shutil

    bad = tmp_path / "bad"
    shutil.copytree(reference, bad)
    victim = next((bad / "train").glob("*.png"))
    victim.unlink()
    ann = bad / "annotations" / "MotionNet_train.json"
    d = json.loads(ann.read_text())
    d["annotations"][0]["motion"]["current_axis"] = [2.0, 0.0, 0.0]
    d["annotations"][1]["id"] = d["annotations"][0]["id"]
    ann.write_text(json.dumps(d))
    ok, problems = validate_dataset(bad)
    assert not ok
    text = "\n".join(problems)
    assert victim.name in text and "not a unit vector" in text and "unique integer" in text


def test_too_large_meshes_are_skipped_with_the_reason(require_renderer, small_root, tmp_path):
    cfg = RenderConfig(views=1, random_states=0, backgrounds_per_image=0, max_mesh_mb=0.22)
    rep = run_dataset(
        RunConfig(out=tmp_path / "o", job=ObjectsJob(cfg), data_root=small_root, objects="all", workers=0)
    )
    failed = {r.task_id: r.error for r in rep.results if not r.ok}
    assert set(failed) == {20279}, failed
    assert "meshes total 0.24 MB, over the limit of 0.22 MB" in failed[20279]
    assert any(r.ok for r in rep.results)  # the small ones still render


def test_supersampled_render_and_h5_export(require_renderer, small_root, tmp_path):
    import h5py
    import numpy as np

    from opdsynth.dataset.h5export import export_h5

    cfg = RenderConfig(views=2, random_states=0, backgrounds_per_image=1, supersample=2)
    out = tmp_path / "ss"
    rep = run_dataset(RunConfig(out=out, job=ObjectsJob(cfg), data_root=small_root, objects="20279", workers=0))
    assert not rep.failed and validate_dataset(out)[0]
    written = export_h5(out)
    split = json.loads((out / "shards" / "20279.json").read_text())["split"]
    assert {p.name for p in written} == {f"{split}.h5", "depth.h5"}
    coco = json.loads((out / "annotations" / f"MotionNet_{split}.json").read_text())
    with h5py.File(out / f"{split}.h5") as f:
        imgs = f[f"{split}_images"]
        assert imgs.shape == (len(coco["images"]), 256, 256, 3) and imgs.dtype == np.uint8
        names = [n.decode() for n in f[f"{split}_filenames"][:]]
        assert names == [i["file_name"] for i in coco["images"]]
    with h5py.File(out / "depth.h5") as f:
        d = f["depth_images"]
        assert d.dtype == np.float32 and d.shape[1:] == (256, 256, 1)
        assert 1000 < float(d[0][d[0] > 0].mean()) < 10000  # millimetres


def test_prestarted_workers_warm_up_before_their_first_task(require_renderer, small_root, tmp_path):
    from opdsynth.assets.relabel import relabel_parts
    from opdsynth.batch.executors import WorkerPool, run_pool
    from opdsynth.render.pipeline import ObjectRendererSpec, ObjectTask

    pool = WorkerPool(1, warm=ObjectRendererSpec(SMALL, None))
    try:
        ((pid, seconds),) = pool.wait_ready(timeout=120)  # before any task was sent
        assert pid == pool.workers[0].proc.pid and isinstance(seconds, float), seconds
        rec = relabel_parts(small_root, ids=[7236]).object(7236)
        task = ObjectTask(
            rec,
            str((small_root / "7236").resolve()),
            SMALL,
            0,
            str(tmp_path),
            None,
            "h",
            SMALL.backgrounds_per_image,
        )
        (result,) = run_pool([task], 1, pool=pool)
        assert result.ok and result.pid == pid  # the warmed process rendered it
    finally:
        pool.close()
    assert not pool.workers[0].proc.is_alive()
