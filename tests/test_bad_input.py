"""Bad input to every command gives one `error:` line naming the culprit (file, field or path) and its reason,
exit 2 (1 where objects were rendered and some failed), and no traceback (issue 15)."""

from __future__ import annotations

import builtins
import errno
import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
from fixtures_dataset import write_fixture_dataset
from fixtures_objects import write_tiny_object
from typer.testing import CliRunner

from opdsynth_cli.main import app

NO_SPACE = os.strerror(errno.ENOSPC)  # "No space left on device"


def run_cli(*args) -> object:
    return CliRunner().invoke(app, [str(a) for a in args])


def assert_one_error(result, code: int, *culprits: str) -> str:
    """Exit `code`, exactly one `error:` line, naming every culprit, and no traceback; the line."""
    out = result.output
    assert result.exit_code == code, out + repr(result.exception)
    assert isinstance(result.exception, SystemExit), repr(result.exception)
    assert "Traceback" not in out, out
    errors = [line for line in out.splitlines() if line.startswith("error:")]
    assert len(errors) == 1, out
    for c in culprits:
        assert str(c) in errors[0], (c, errors[0])
    return errors[0]


@pytest.fixture(autouse=True)
def _no_debug(monkeypatch):
    monkeypatch.delenv("OPDSYNTH_DEBUG", raising=False)


@pytest.fixture(scope="module")
def places(tmp_path_factory) -> dict[str, Path]:
    """Inputs shared by the cases: a file (a folder cannot be made under it), an empty folder, a truncated JSON,
    a folder of one tiny object and its manifest, a fixture dataset and a prediction file without fields."""
    from opdsynth.assets.relabel import relabel_parts

    base = tmp_path_factory.mktemp("bad")
    (base / "a_file").write_text("not a folder\n")
    (base / "empty").mkdir()
    (base / "truncated.json").write_text('{"version": 2, "objects": [{"model_id": 11, "par')
    objects = base / "objects"
    write_tiny_object(objects, 11)
    manifest = base / "manifest.json"
    relabel_parts(objects).save(manifest)
    data = write_fixture_dataset(base / "data", size=32, views=1, models={"train": (101,), "test": (301,)})
    (base / "no_score.json").write_text(json.dumps([{"image_id": 1, "category_id": 1, "bbox": [0, 0, 4, 4]}]))
    return {
        "file": base / "a_file",
        "unmakeable": base / "a_file" / "sub",
        "empty": base / "empty",
        "missing": base / "missing",
        "truncated": base / "truncated.json",
        "objects": objects,
        "manifest": manifest,
        "data": data,
        "no_score": base / "no_score.json",
        "tmp": base,
    }


# (command args with {place} fields, culprits the error line must name). Every command of `opdsynth --help`
# that takes input is here; `doctor` takes none.
CASES = {
    "make-objects unmakeable --out": (
        ["make-objects", "-n", "1", "--out", "{unmakeable}"],
        ["--out", "{unmakeable}"],
    ),
    "make-objects unknown category": (
        ["make-objects", "-n", "1", "--out", "{tmp}/mo", "--categories", "Spaceship"],
        ["Spaceship"],
    ),
    "relabel-parts data root without objects": (
        ["relabel-parts", "--data-root", "{empty}", "--out", "{tmp}/m1.json"],
        ["{empty}", "no object folders"],
    ),
    "relabel-parts missing data root": (
        ["relabel-parts", "--data-root", "{missing}", "--out", "{tmp}/m2.json"],
        ["{missing}"],
    ),
    "relabel-parts unmakeable --out": (
        ["relabel-parts", "--data-root", "{objects}", "--out", "{unmakeable}/m.json"],
        ["--out", "{unmakeable}"],
    ),
    "render unmakeable --out": (["render", "--out", "{unmakeable}", "--workers", "0"], ["--out", "{unmakeable}"]),
    "render data root without objects": (
        ["render", "--data-root", "{empty}", "--objects", "all", "--out", "{tmp}/r1", "--workers", "0"],
        ["{empty}", "no object folders"],
    ),
    "render truncated manifest": (
        ["render", "--manifest", "{truncated}", "--objects", "all", "--out", "{tmp}/r2", "--workers", "0"],
        ["{truncated}"],
    ),
    "render bad option value": (["render", "--out", "{tmp}/r3", "--size", "0", "--workers", "0"], ["size"]),
    "merge a folder that is no dataset": (["merge", "{empty}"], ["{empty}", "shards/"]),
    "validate a folder that does not exist": (["validate", "{missing}"], ["{missing}"]),
    "validate a folder that is no dataset": (["validate", "{empty}"], ["{empty}", "annotations/"]),
    "make-backgrounds unmakeable --out": (
        ["make-backgrounds", "--out", "{unmakeable}", "--count", "1"],
        ["--out", "{unmakeable}"],
    ),
    "train a folder that is no dataset": (
        ["train", "--data", "{empty}", "--out", "{tmp}/run", "--steps", "2"],
        ["{empty}"],
    ),
    "train unmakeable --out": (["train", "--data", "{data}", "--out", "{unmakeable}"], ["--out", "{unmakeable}"]),
    "evaluate truncated predictions": (
        ["evaluate", "--data", "{data}", "--split", "train", "--predictions", "{truncated}"],
        ["{truncated}"],
    ),
    "evaluate predictions missing fields": (
        ["evaluate", "--data", "{data}", "--split", "train", "--predictions", "{no_score}"],
        ["score"],
    ),
    "evaluate a folder that is no dataset": (
        ["evaluate", "--data", "{empty}", "--baseline", "mostfreq"],
        ["{empty}"],
    ),
    "predict missing checkpoint": (
        ["predict", "--data", "{data}", "--checkpoint", "{missing}", "--out", "{tmp}/p.json"],
        ["{missing}"],
    ),
    "predict unmakeable --out": (
        ["predict", "--data", "{data}", "--checkpoint", "{missing}", "--out", "{unmakeable}/p.json"],
        ["--out", "{unmakeable}"],
    ),
    "preview a folder that is no dataset": (["preview", "{empty}", "--out", "{tmp}/p.png"], ["{empty}"]),
    "preview unmakeable --out": (["preview", "{data}", "--out", "{unmakeable}/p.png"], ["--out", "{unmakeable}"]),
    "stats a folder that is no dataset": (["stats", "{empty}"], ["{empty}"]),
    "stats unmakeable --out-dir": (
        ["stats", "{data}", "--out-dir", "{unmakeable}"],
        ["--out-dir", "{unmakeable}"],
    ),
    "review-serve a folder that does not exist": (["review-serve", "{missing}"], ["{missing}"]),
}


@pytest.mark.parametrize("case", list(CASES))
def test_bad_input_is_one_line_and_exit_2(case, places):
    args, culprits = CASES[case]
    fill = {k: str(v) for k, v in places.items()}
    assert_one_error(run_cli(*(a.format(**fill) for a in args)), 2, *(c.format(**fill) for c in culprits))


def test_every_command_has_a_bad_input_case_and_its_help_survives_the_wrapper():
    commands = {info.name for info in app.registered_commands}
    # doctor reads no user input; install-weights reads $TORCH_HOME only (its bad case: tests/test_pretrained_mobilenet.py)
    covered = {args[0] for args, _ in CASES.values()} | {"doctor", "install-weights"}
    assert commands == covered
    for name in commands:  # the error handler wraps each command: its options must still be there
        r = run_cli(name, "--help")
        assert r.exit_code == 0 and "--help" in r.output, r.output
    assert "--data-root" in run_cli("render", "--help").output


def _manifest_with(places, edit) -> Path:
    d = json.loads(places["manifest"].read_text())
    edit(d)
    path = places["tmp"] / f"edited_{abs(hash(json.dumps(d))) % 10**8}.json"
    path.write_text(json.dumps(d))
    return path


MANIFEST_EDITS = {
    "object without parts": (lambda d: d["objects"][0].pop("parts"), ["object 11", "'parts'", "missing"]),
    "part label mistyped": (
        lambda d: d["objects"][0]["parts"][0].update(label="handle"),
        ["object 11, part 0", "'label'", "'handle'", "drawer, door, lid"],
    ),
    "part limit not a number": (
        lambda d: d["objects"][0]["parts"][0].update(lower="0.x"),
        ["object 11, part 0", "'lower'", '"0.x"'],
    ),
    "model id not an integer": (lambda d: d["objects"][0].update(model_id="eleven"), ["'model_id'", '"eleven"']),
    "bbox of two numbers": (lambda d: d["objects"][0].update(bbox_min_obj=[0, 0]), ["'bbox_min_obj'", "[0, 0]"]),
    "split unknown": (lambda d: d["objects"][0].update(split="dev"), ["'split'", "'dev'", "train, valid, test"]),
    "held joint not a record": (lambda d: d["objects"][0]["held"].append(3), ["'held'", "3"]),
    "objects not a list": (lambda d: d.update(objects={}), ["'objects'", "must be a list"]),
}


@pytest.mark.parametrize("case", list(MANIFEST_EDITS))
def test_a_manifest_field_missing_or_mistyped_names_file_object_field_and_value(case, places):
    edit, culprits = MANIFEST_EDITS[case]
    path = _manifest_with(places, edit)
    r = run_cli("render", "--manifest", path, "--objects", "all", "--out", places["tmp"] / "rm", "--workers", "0")
    assert_one_error(r, 2, str(path), *culprits)


def test_the_manifest_of_relabel_parts_loads_back_unchanged(places):
    from opdsynth.assets.manifest import load_manifest
    from opdsynth.assets.relabel import relabel_parts

    assert load_manifest(places["manifest"]) == relabel_parts(places["objects"])


def _disk_full_for(suffix: str, monkeypatch, module) -> None:
    """Writes of files ending in `suffix` through `module`'s `open` fail as on a full disk."""

    class FullFile:
        def __init__(self, f):
            self._f = f

        def write(self, data):
            raise OSError(errno.ENOSPC, NO_SPACE)

        def __enter__(self):
            return self

        def __exit__(self, *exc):
            self._f.close()

        def __getattr__(self, name):
            return getattr(self._f, name)

    def full_open(path, mode="r", *args, **kwargs):
        f = builtins.open(path, mode, *args, **kwargs)
        return FullFile(f) if "w" in mode and str(path).endswith(suffix) else f

    monkeypatch.setattr(module, "open", full_open, raising=False)


def test_a_full_disk_while_writing_the_manifest_says_so(places, monkeypatch):
    import opdsynth.assets.manifest as manifest_module

    _disk_full_for(".tmp", monkeypatch, manifest_module)
    out = places["tmp"] / "full" / "m.json"
    r = run_cli("relabel-parts", "--data-root", places["objects"], "--out", out)
    assert_one_error(r, 2, str(out), NO_SPACE)
    assert not list(out.parent.glob(".*.tmp"))


@pytest.mark.render
def test_a_full_disk_while_rendering_reports_every_object_with_the_reason(require_renderer, tmp_path, monkeypatch):
    import opdsynth.dataset.writer as writer

    _disk_full_for(".png", monkeypatch, writer)
    out = tmp_path / "out"
    args = ["render", "--objects", "demo", "--demo-count", "2", "--out", out, "--workers", "0", "--size", "48"]
    r = run_cli(
        *args, "--views", "1", "--random-states", "0", "--backgrounds-per-image", "0", "--min-part-pixels", "1"
    )
    assert r.exit_code == 1, r.output + repr(r.exception)
    assert "Traceback" not in r.output
    report = json.loads((out / "report.json").read_text())
    assert report["tasks"]["failed"] == 2 and len(report["failures"]) == 2
    for f in report["failures"]:
        assert NO_SPACE in f["error"] and "could not write" in f["error"] and ".png" in f["error"], f
        assert f"{f['task_id']}" in r.output
    assert r.output.count(NO_SPACE) >= 2
    images = [p for d in ("train", "valid", "test", "depth") for p in (out / d).glob("*.png")]
    assert not images and not list(out.rglob("*.tmp"))  # no truncated file is left


def test_an_unexpected_error_is_one_line_pointing_at_the_debug_variable(places, monkeypatch):
    import opdsynth.inspect.stats as stats

    def broken(*args, **kwargs):
        raise TypeError("a bug")

    monkeypatch.setattr(stats, "write_stats", broken)
    r = run_cli("stats", places["data"])
    line = assert_one_error(r, 3, "internal error", "TypeError", "a bug", "OPDSYNTH_DEBUG=1")
    assert "tests/test_bad_input.py" in line  # where it was raised
    monkeypatch.setenv("OPDSYNTH_DEBUG", "1")
    r = run_cli("stats", places["data"])
    assert isinstance(r.exception, TypeError)  # the traceback, for whoever debugs


def test_the_installed_command_answers_an_output_folder_that_cannot_be_made(tmp_path):
    """Through the real entry point (sys.exit codes, stderr): the issue's `opdsynth render --out /proc/nope`."""
    nope = "/proc/nope" if Path("/proc").is_dir() else str(tmp_path / "f" / "nope")
    if not Path("/proc").is_dir():
        (tmp_path / "f").write_text("")
    p = subprocess.run(
        [sys.executable, "-m", "opdsynth_cli.main", "render", "--out", nope, "--workers", "0"],
        capture_output=True,
        text=True,
        timeout=120,
        env={k: v for k, v in os.environ.items() if k != "OPDSYNTH_DEBUG"},
    )
    assert p.returncode == 2, p.stdout + p.stderr
    assert "Traceback" not in p.stderr
    (line,) = [line for line in p.stderr.splitlines() if line.startswith("error:")]
    assert "--out" in line and nope in line and "No such file or directory" in line
