"""The user guide builds (mkdocs --strict: a broken link or anchor, or a page left out of the nav, fails), its
command reference names every option of every command, and the version is one: `opdsynth --version`, the
installed package's metadata, report.json's `versions.opdsynth` and the changelog's newest entry."""

from __future__ import annotations

import importlib.metadata
import os
import re
import subprocess
import sys
from pathlib import Path

import pytest
import typer
from typer.testing import CliRunner

from opdsynth import __version__
from opdsynth_cli.main import app

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "scripts"))
from docs_hooks import cli_reference  # noqa: E402


@pytest.mark.timeout(300)
def test_make_docs_builds_the_site_with_warnings_as_errors(tmp_path):
    site = tmp_path / "site"
    env = {k: v for k, v in os.environ.items() if k not in ("MAKEFLAGS", "MAKELEVEL", "MFLAGS")}
    p = subprocess.run(
        ["make", "--no-print-directory", "-o", "setup", "docs", f"DOCS_OUT={site}"],
        cwd=REPO, capture_output=True, text=True, timeout=280, env=env,
    )  # fmt: skip
    assert p.returncode == 0, p.stdout + p.stderr
    assert "mkdocs build --strict" in p.stdout
    for page in ("index", "getting-started", "how-to/training", "reference/cli", "dataset_format", "changelog",
                 "architecture", "benchmarks/index", "benchmarks/learning_cpu"):  # fmt: skip
        assert (site / f"{page}.html").is_file(), page
    assert (site / "results" / "scenes_preview.png").is_file()
    reference = (site / "reference" / "cli.html").read_text()
    assert "--scene-states" in reference and "--preset" in reference


def test_the_reference_names_every_command_and_option():
    text = cli_reference()
    root = typer.main.get_command(app)
    for name, command in root.commands.items():
        assert f"## `opdsynth {name}`" in text, name
        for param in command.params:
            for flag in [*param.opts, *param.secondary_opts]:
                if flag.startswith("-"):
                    assert f"`{flag}`" in text, (name, flag)


def test_learning_cpu_page_is_in_the_nav():
    config = (REPO / "mkdocs.yml").read_text()
    assert "benchmarks/learning_cpu.md" in config
    assert (REPO / "docs" / "benchmarks" / "learning_cpu.md").read_text().startswith("# Learning on a CPU\n")


def test_readme_is_a_front_page():
    assert len((REPO / "README.md").read_text().splitlines()) <= 150


def test_one_version_everywhere():
    r = CliRunner().invoke(app, ["--version"])
    assert r.exit_code == 0 and r.output.strip() == f"opdsynth {__version__}", r.output
    assert importlib.metadata.version("opdsynth") == __version__  # pyproject reads opdsynth.__version__
    pyproject = (REPO / "pyproject.toml").read_text()
    assert 'dynamic = ["version"]' in pyproject and 'attr = "opdsynth.__version__"' in pyproject
    versions = re.findall(r"^## (\d+\.\d+\.\d+)", (REPO / "CHANGELOG.md").read_text(), re.M)
    assert versions and versions[0] == __version__, versions
    from opdsynth.batch.runner import versions

    assert versions()["opdsynth"] == __version__  # what report.json records as versions.opdsynth
