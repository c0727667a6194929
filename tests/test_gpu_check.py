"""The GPU check (scripts/gpu_check.sh, scripts/gpu_check.py) and its bundle (scripts/gpu_bundle.py) kept from
rotting: the bundle is built here for this Python (the GPU machine's is 3.12: `make gpu-bundle`), and the check's
`--device cpu --tiny` dry run goes through every step from it, in a fresh venv on top of a Python that has only
what the GPU machine has (torch among them), with no package registry."""

from __future__ import annotations

import ast
import json
import lzma
import os
import subprocess
import sys
import tarfile
import time
from importlib import metadata
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "scripts"))
import gpu_bundle  # noqa: E402

NOWHERE = "http://127.0.0.1:9"  # the discard port: any request to a registry through it fails at once


def _env(**extra) -> dict:
    drop = ("MAKEFLAGS", "MAKELEVEL", "MFLAGS", "PYTHONPATH", "VIRTUAL_ENV")
    env = {k: v for k, v in os.environ.items() if k not in drop and not k.startswith("PIP_")}
    offline = {"PIP_INDEX_URL": NOWHERE + "/simple", "PIP_NO_INDEX": "1", "PIP_FIND_LINKS": ""}
    offline |= {"http_proxy": NOWHERE, "https_proxy": NOWHERE, "HTTP_PROXY": NOWHERE, "HTTPS_PROXY": NOWHERE}
    return {**env, **offline, **extra}


def machine_distributions(names: frozenset[str]) -> dict[str, metadata.Distribution]:
    """This interpreter's distributions of `names` and, as the GPU machine's image has theirs, what they
    require (no extras), recursively."""
    from packaging.requirements import Requirement

    installed = {}
    for dist in metadata.distributions():
        installed.setdefault(gpu_bundle.canon(dist.metadata["Name"]), dist)
    out, todo = {}, [n for n in names if n in installed]
    while todo:
        name = todo.pop()
        if name in out:
            continue
        out[name] = installed[name]
        for text in out[name].requires or ():
            req = Requirement(text)
            wanted = req.marker is None or req.marker.evaluate({"extra": ""})
            if wanted and gpu_bundle.canon(req.name) in installed:
                todo.append(gpu_bundle.canon(req.name))
    return out


def fake_gpu_machine(root: Path, hide: frozenset[str] = frozenset()) -> Path:
    """A Python like the GPU machine's: a venv whose .pth adds a site folder holding this interpreter's own copy
    of each distribution that scripts/gpu_machine_packages.txt names (torch, torchvision, numpy...), less
    `hide`, with what they require, and nothing else (no sapien, no trimesh). Returns its python."""
    site = root / "machine_site"
    site.mkdir(parents=True)
    dists = machine_distributions(gpu_bundle.read_machine_packages() - hide)
    for name in hide:
        dists.pop(name, None)
    for dist in dists.values():
        base = Path(dist.locate_file(""))
        tops = {Path(str(f)).parts[0] for f in dist.files or ()} - {"..", "__pycache__"}
        for top in sorted(tops):
            if (base / top).exists() and not (site / top).exists():
                (site / top).symlink_to(base / top)
    subprocess.run([sys._base_executable, "-m", "venv", "--without-pip", root / "py"], check=True)
    purelib = subprocess.check_output(
        [root / "py" / "bin" / "python", "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"]
    )
    (Path(purelib.decode().strip()) / "machine.pth").write_text(f"import site; site.addsitedir({str(site)!r})\n")
    return root / "py" / "bin" / "python"


@pytest.fixture(scope="module")
def bundle(tmp_path_factory, samples_root) -> tuple[Path, dict, float]:
    out = tmp_path_factory.mktemp("gpu_bundle") / "bundle"
    t0 = time.perf_counter()
    cmd = [sys.executable, "scripts/gpu_bundle.py", "build", "--out", out, "--python", "running"]
    p = subprocess.run(
        [str(c) for c in (*cmd, "--shared", samples_root.parent)],
        cwd=REPO,
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert p.returncode == 0, p.stderr[-3000:]
    return out, json.loads((out / "manifest.json").read_text()), time.perf_counter() - t0


@pytest.mark.slow
@pytest.mark.timeout(660)
def test_gpu_bundle_holds_what_the_gpu_machine_lacks_and_no_torch(bundle):
    out, manifest, build_s = bundle
    files = {f["path"]: f for f in manifest["files"]}
    on_disk = {p.relative_to(out).as_posix() for p in out.rglob("*") if p.is_file()} - {"manifest.json"}
    assert set(files) == on_disk
    for path, f in files.items():
        assert (out / path).stat().st_size == f["bytes"] and gpu_bundle.sha256(out / path) == f["sha256"], path
    total = sum(p.stat().st_size for p in out.rglob("*") if p.is_file())
    assert total <= 60 * 2**20 and manifest["total_bytes"] <= total
    here = f"{sys.version_info.major}.{sys.version_info.minor}"
    assert manifest["target_python"] == here
    wheels = {gpu_bundle.wheel_name_version(out / p)[0] for p, f in files.items() if f["kind"] == "wheel"}
    assert {"sapien", "trimesh", "yourdfpy", "pycocotools", "transforms3d", "pyperclip"} <= wheels
    machine = gpu_bundle.read_machine_packages()
    build_system = {"setuptools", "wheel"}  # versions on the machine unknown: the editable install's come along
    assert not (wheels - build_system) & machine, (wheels - build_system) & machine
    assert not {w for w in wheels if w.startswith(("torch", "nvidia", "triton"))}, wheels
    bundled = {r["satisfied_by"][0] for r in manifest["requires"] if r["from"] == "bundle"}
    assert bundled == wheels  # every requirement expected from the bundle has its wheel, and nothing else
    assert {r["satisfied_by"][0] for r in manifest["requires"] if r["from"] == "machine"} <= machine | {
        "opencv-python"
    }
    debs = {Path(p).name.split("_")[0] for p, f in files.items() if f["kind"] == "deb"}
    assert debs == set(gpu_bundle.VULKAN_DEBS)
    with lzma.open(out / gpu_bundle.SAMPLES_FILE) as xz, tarfile.open(fileobj=xz) as tar:
        names = tar.getnames()
    urdfs = {Path(n).parts[1] for n in names if n.endswith("mobility.urdf")}
    assert {"7179", "40147", "11700"} <= urdfs and not any("point_sample" in n for n in names)
    print(f"bundle for Python {here}: {total / 2**20:.1f} MiB, {len(files)} files, built in {build_s:.0f} s")


@pytest.mark.render
@pytest.mark.slow
@pytest.mark.timeout(900)
def test_gpu_check_dry_run_from_the_bundle_on_the_cpu(bundle, require_renderer, tmp_path):
    out_dir, _, _ = bundle
    python = fake_gpu_machine(tmp_path / "machine")
    venv, out = tmp_path / "venv", tmp_path / "gpu_check.json"
    t0 = time.perf_counter()
    p = subprocess.run(
        ["bash", "scripts/gpu_check.sh", "--device", "cpu", "--tiny", "--workers", "0", "--out", str(out)],
        cwd=REPO,
        capture_output=True,
        text=True,
        timeout=880,
        env=_env(PY=str(python), OPDSYNTH_BUNDLE=str(out_dir), OPDSYNTH_VENV=str(venv), GPU_CHECK_LIMIT_S="870"),
    )
    assert out.is_file(), p.stderr[-3000:]
    result = json.loads(out.read_text())
    failed = {k: v.get("error") for k, v in result["steps"].items() if not v["ok"]}
    assert not failed and p.returncode == 0, (failed, p.stderr[-3000:])
    assert "gpu_bundle: installed" in p.stderr
    steps, summary = result["steps"], result["summary"]
    assert len(steps) == 9 and json.loads(p.stdout) == summary  # every step ran; stdout is the summary
    assert Path(result["args"]["samples"]) == venv / "shared" / "partnet_mobility_samples"  # the bundle's objects
    assert summary["render_device"] and summary["first_frame_s"] > 0
    assert summary["render_images_per_s_none"] > 0 and summary["render_images_per_s_full"] > 0
    assert summary["train_s_per_step_fp32"] > 0 and summary["train_s_per_step_amp"] > 0
    assert steps["train_amp"]["output"].count("mixed precision on") == 1
    pdet = summary["transfer_pdet"]  # trained on each set, evaluated on each test split
    assert set(pdet) == {"real", "own", "both"} and all(v is not None for d in pdet.values() for v in d.values())
    assert steps["render_rt"]["renders"] >= 1
    where = subprocess.check_output(
        [venv / "bin" / "python", "-c", "import sapien, torch; print(sapien.__file__); print(torch.__file__)"],
        env=_env(),
        text=True,
    ).split()
    assert Path(where[0]).is_relative_to(venv) and not Path(where[1]).is_relative_to(venv), where
    print(f"dry run from the bundle, install included: {time.perf_counter() - t0:.0f} s")


@pytest.mark.slow
def test_gpu_check_names_the_one_package_that_neither_machine_nor_bundle_has(bundle, tmp_path):
    out_dir, _, _ = bundle
    python = fake_gpu_machine(tmp_path / "machine", hide=frozenset({"rich"}))  # the list says it has rich
    p = subprocess.run(
        ["bash", "scripts/gpu_check.sh", "--tiny"],
        cwd=REPO,
        capture_output=True,
        text=True,
        timeout=300,
        env=_env(PY=str(python), OPDSYNTH_BUNDLE=str(out_dir), OPDSYNTH_VENV=str(tmp_path / "venv")),
    )
    lines = p.stderr.strip().splitlines()
    assert p.returncode != 0 and "Traceback" not in p.stderr, p.stderr
    assert lines[-1].startswith("gpu_bundle: rich>=13.0 (needed by opdsynth, expected from this machine)"), lines
    assert "found none" in lines[-1] and sum("rich" in line for line in lines) == 1, lines


def test_gpu_check_without_venv_or_bundle_says_what_to_do(tmp_path):
    p = subprocess.run(
        ["bash", "scripts/gpu_check.sh", "--tiny"],
        cwd=REPO,
        capture_output=True,
        text=True,
        timeout=60,
        env=_env(OPDSYNTH_VENV=str(tmp_path / "no-venv"), OPDSYNTH_BUNDLE=str(tmp_path / "no-bundle")),
    )
    assert p.returncode == 2 and "make gpu-bundle" in p.stderr, p.stderr
    assert not (tmp_path / "no-venv").exists()


def test_gpu_check_rejects_unknown_steps(samples_root):
    p = subprocess.run(
        [sys.executable, "scripts/gpu_check.py", "--only", "render_none,bogus", "--samples", str(samples_root)],
        cwd=REPO,
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert p.returncode == 2 and "bogus" in p.stderr and "render_none" in p.stderr


# ---- the oldest torchvision of pyproject's range (the GPU machine's 0.26), checked from its wheel's source ----

SOURCES = ("opdsynth", "cli", "benchmarks", "scripts")


def _oldest(dist: str) -> str:
    import tomllib

    deps = tomllib.loads((REPO / "pyproject.toml").read_text())["project"]["dependencies"]
    spec = next(d for d in deps if gpu_bundle.canon(d.split(">")[0].split("=")[0].strip()) == dist)
    return spec.split(">=")[1].split(",")[0].strip()


def _top_names(body: list) -> set[str]:
    """Names a module or class body defines, looking into its if/try/with blocks."""
    out: set[str] = set()
    for node in body:
        if isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef | ast.ClassDef):
            out.add(node.name)
            continue
        if isinstance(node, ast.Assign | ast.AnnAssign):
            for t in node.targets if isinstance(node, ast.Assign) else [node.target]:
                out |= {n.id for n in ast.walk(t) if isinstance(n, ast.Name)}
        elif isinstance(node, ast.Import | ast.ImportFrom):
            out |= {(a.asname or a.name).split(".")[0] for a in node.names}
        for field in ("body", "orelse", "finalbody", "handlers"):
            out |= _top_names(getattr(node, field, None) or [])
    return out


def _self_assigned(node: ast.AST) -> set[str]:
    """The X of every `self.X = ...` under node."""
    return {
        t.attr
        for n in ast.walk(node)
        if isinstance(n, ast.Assign | ast.AnnAssign)
        for t in (n.targets if isinstance(n, ast.Assign) else [n.target])
        if isinstance(t, ast.Attribute) and isinstance(t.value, ast.Name) and t.value.id == "self"
    }


class OldTorchvision:
    """The Python source of a torchvision wheel, read without installing it."""

    def __init__(self, wheel: Path):
        import zipfile

        with zipfile.ZipFile(wheel) as z:
            src = {n: z.read(n).decode() for n in z.namelist() if n.endswith(".py")}
        self.modules = {n[:-3].replace("/", ".").removesuffix(".__init__"): ast.parse(t) for n, t in src.items()}
        self.packages = {n[: -len("/__init__.py")].replace("/", ".") for n in src if n.endswith("/__init__.py")}
        self.classes = {
            node.name: node
            for tree in self.modules.values()
            for node in ast.walk(tree)
            if isinstance(node, ast.ClassDef)
        }

    def names(self, module: str) -> set[str]:
        """What `module` defines, with what its `from X import *` bring."""
        tree = self.modules.get(module)
        if tree is None:
            return set()
        out = _top_names(tree.body)
        for node in ast.walk(tree):
            if isinstance(node, ast.ImportFrom) and any(a.name == "*" for a in node.names):
                base = module if module in self.packages else module.rpartition(".")[0]
                for _ in range(node.level - 1):
                    base = base.rpartition(".")[0]
                target = f"{base}.{node.module}" if node.level and node.module else (node.module or base)
                if target != module:
                    out |= self.names(target)
        return out

    def has(self, module: str, name: str) -> bool:
        return f"{module}.{name}" in self.modules or name in self.names(module)

    def class_names(self, cls: str) -> set[str]:
        """Methods, class attributes and `self.X =` of `cls` and of its bases found in torchvision."""
        node = self.classes.get(cls)
        if node is None:
            return set()
        out = _top_names(node.body) | _self_assigned(node)
        for base in node.bases:
            out |= self.class_names(base.attr if isinstance(base, ast.Attribute) else getattr(base, "id", ""))
        return out


def torchvision_uses_missing_in(old: OldTorchvision, sources: dict[str, str]) -> list[str]:
    """What our code takes from torchvision that the old version lacks: imported names, and in our subclasses
    of its classes the `self.X` and `super().X` that neither our class nor torch's nn.Module defines."""
    import torch

    module_names = set(dir(torch.nn.Module)) | {"training"}
    problems = []
    for where, text in sources.items():
        tree = ast.parse(text)
        imported = {}
        for node in ast.walk(tree):
            if isinstance(node, ast.ImportFrom) and (node.module or "").startswith("torchvision"):
                for a in node.names:
                    imported[a.asname or a.name] = a.name
                    if not old.has(node.module, a.name):
                        problems.append(f"{where}: from {node.module} import {a.name}")
        for cls in (n for n in ast.walk(tree) if isinstance(n, ast.ClassDef)):
            bases = [imported[b.id] for b in cls.bases if isinstance(b, ast.Name) and b.id in imported]
            if not bases:
                continue
            known = _top_names(cls.body) | _self_assigned(cls) | module_names
            known |= set().union(*(old.class_names(b) for b in bases))
            for n in ast.walk(cls):
                if not isinstance(n, ast.Attribute) or n.attr in known:
                    continue
                on_self = isinstance(n.value, ast.Name) and n.value.id == "self"
                on_super = isinstance(n.value, ast.Call) and getattr(n.value.func, "id", "") == "super"
                if on_self or on_super:
                    problems.append(f"{where}: {cls.name} uses {n.attr} of {'/'.join(bases)}")
    return sorted(set(problems))


@pytest.fixture(scope="module")
def oldest_torchvision(tmp_path_factory) -> OldTorchvision:
    dest = tmp_path_factory.mktemp("torchvision_old")
    version = _oldest("torchvision")
    cmd = [sys.executable, "-m", "pip", "download", "-q", "--no-deps", "--only-binary=:all:", "-d", str(dest)]
    p = subprocess.run([*cmd, f"torchvision=={version}"], capture_output=True, text=True, timeout=300)
    assert p.returncode == 0, p.stderr[-2000:]
    return OldTorchvision(next(dest.glob("torchvision-*.whl")))


def test_our_torchvision_uses_exist_in_the_oldest_supported(oldest_torchvision):
    sources = {str(p.relative_to(REPO)): p.read_text() for s in SOURCES for p in sorted((REPO / s).rglob("*.py"))}
    assert torchvision_uses_missing_in(oldest_torchvision, sources) == []
    planted = {  # the check sees a name the old version lacks, and a method our subclass relies on
        "planted.py": "from torchvision.ops import no_such_op\nfrom torchvision.models.detection.roi_heads import "
        "RoIHeads\nclass H(RoIHeads):\n    def f(self):\n        return self.no_such_method(), self.box_head\n"
    }
    assert torchvision_uses_missing_in(oldest_torchvision, planted) == [
        "planted.py: H uses no_such_method of RoIHeads",
        "planted.py: from torchvision.ops import no_such_op",
    ]
