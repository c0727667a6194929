"""The GPU bundle: what a GPU machine without a package registry lacks to run opdsynth, in one folder.

    python scripts/gpu_bundle.py build                      # make gpu-bundle: .gpu_bundle/ for Python 3.12
    python scripts/gpu_bundle.py build --python running     # for this Python (the suite's dry run)
    python3 scripts/gpu_bundle.py install --venv .venv      # on the GPU machine (scripts/gpu_check.sh runs it)

`build` (where PyPI and Debian are reachable) follows opdsynth's run-time requirements (pyproject's dependencies
and, recursively, the Requires-Dist of every wheel it has to bring), keeps those the GPU machine lacks
(scripts/gpu_machine_packages.txt names what it has: torch, torchvision, numpy, opencv-python-headless...) and
downloads their wheels at the pins of requirements.lock for the target Python; with them the build-system
requirements of the editable install, the Vulkan loader's Debian packages and the PartNet-Mobility objects of
../shared packed without what rendering never reads. manifest.json lists each file (bytes, sha256), the target
Python and every requirement with where it is to come from. More than --max-mib (60) in all is an error.

`install` (on the GPU machine: stdlib only) checks the files against the manifest, makes a virtual environment
that takes the machine's own packages (torch among them) through a .pth, installs the wheels with --no-index and
opdsynth editable, unpacks the objects into <venv>/shared and the Vulkan libraries the machine lacks into
<venv>/gl, then `check`s every requirement: one that neither the machine nor the bundle meets fails with one
line naming it.
"""

from __future__ import annotations

import argparse
import email.parser
import hashlib
import json
import lzma
import os
import re
import shutil
import subprocess
import sys
import tarfile
import time
import zipfile
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
MACHINE_PACKAGES = REPO / "scripts" / "gpu_machine_packages.txt"
PLATFORMS = ("manylinux_2_28_x86_64", "manylinux_2_27_x86_64", "manylinux_2_17_x86_64", "manylinux2014_x86_64")
PLATFORMS += ("manylinux1_x86_64",)
# opencv-python-headless is opencv-python without its GUI: the same cv2, which is what sapien asks for.
SATISFIED_ALSO_BY = {"opencv-python": ("opencv-python-headless",)}
VULKAN_DEBS = ("libvulkan1", "libglvnd0", "libegl1", "libopengl0", "libgl1", "libglx0", "libgles2")
APT_AMD64 = ("-oAPT::Architecture=amd64", "-oAPT::Architectures=amd64")
OBJECT_SETS = ("partnet_mobility_samples", "partnet_mobility_more")  # the first is needed, the second optional
NOT_READ = ("point_sample", "parts_render", "parts_render_after_merging")  # folders of an object never rendered
SAMPLES_FILE = "objects.tar.xz"


class BundleError(Exception):
    """What is wrong, in one line."""


def canon(name: str) -> str:
    return re.sub(r"[-_.]+", "-", name).lower()


def sha256(path: Path) -> str:
    h = hashlib.sha256()
    with path.open("rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def _packaging():
    """`packaging` (the machine has it) or pip's own copy of it."""
    try:
        from packaging import markers, requirements, specifiers, version
    except ImportError:
        from pip._vendor.packaging import markers, requirements, specifiers, version
    return markers, requirements, specifiers, version


# ---- build ----------------------------------------------------------------------------------------------------


def read_pins(lock: Path) -> dict[str, str]:
    pins = {}
    for line in lock.read_text().splitlines():
        if "==" in line and not line.lstrip().startswith("#"):
            name, ver = line.split("==", 1)
            pins[canon(name.strip())] = ver.strip()
    return pins


def read_machine_packages(path: Path = MACHINE_PACKAGES) -> frozenset[str]:
    lines = (line.split("#")[0].strip() for line in path.read_text().splitlines())
    return frozenset(canon(line) for line in lines if line)


def wheel_requires(wheel: Path) -> list[str]:
    with zipfile.ZipFile(wheel) as z:
        meta = next(n for n in z.namelist() if n.count("/") == 1 and n.endswith(".dist-info/METADATA"))
        msg = email.parser.Parser().parsestr(z.read(meta).decode())
    return msg.get_all("Requires-Dist") or []


def wheel_name_version(wheel: Path) -> tuple[str, str]:
    name, ver = wheel.name.split("-")[:2]
    return canon(name), ver


def _download(reqs: list[str], dest: Path, python: str | None) -> dict[str, Path]:
    """pip download of exactly these requirements (no dependencies), binary wheels for the target Python."""
    before = set(dest.glob("*.whl"))
    cmd = [sys.executable, "-m", "pip", "download", "-q", "--no-deps", "--only-binary=:all:", "-d", str(dest)]
    if python is not None:
        cmd += ["--python-version", python, "--implementation", "cp"]
        cmd += [arg for p in PLATFORMS for arg in ("--platform", p)]
    p = subprocess.run(cmd + reqs, capture_output=True, text=True)
    if p.returncode != 0:
        raise BundleError(f"pip download {' '.join(reqs)} failed: {p.stderr.strip().splitlines()[-1:]}")
    got = {wheel_name_version(w)[0]: w for w in dest.glob("*.whl")}
    missing = [r for r in reqs if canon(re.split(r"[<>=!~ ]", r)[0]) not in got]
    if missing:
        raise BundleError(
            f"pip download gave no wheel for {missing} (new files: {set(dest.glob('*.whl')) - before})"
        )
    return got


def follow_requirements(
    deps: list[str], machine: frozenset[str], pins: dict[str, str], wheels: Path, python: str | None
) -> tuple[list[dict], list[str]]:
    """Every run-time requirement reached from `deps`, each with where it comes from; the wheels of those the
    machine lacks are downloaded into `wheels` at their pins. The machine's own packages are not followed
    further: their requirements are the machine's business."""
    markers, requirements, specifiers, version = _packaging()
    env = markers.default_environment()
    if python is not None:
        env |= {"python_version": python, "python_full_version": python + ".0", "sys_platform": "linux"}
        env |= {"platform_system": "Linux", "platform_machine": "x86_64", "implementation_name": "cpython"}
    records: list[dict] = []
    extras_left: list[str] = []
    fetched: set[str] = set()
    pending = [(d, "opdsynth") for d in deps]
    while pending:
        batch: dict[str, str] = {}
        for text, needed_by in pending:
            req = requirements.Requirement(text)
            if req.marker is not None and not req.marker.evaluate({**env, "extra": ""}):
                continue
            name = canon(req.name)
            also = SATISFIED_ALSO_BY.get(name, ())
            source = "machine" if any(n in machine for n in (name, *also)) else "bundle"
            records.append(
                {
                    "requirement": f"{name}{req.specifier}",
                    "specifier": str(req.specifier),
                    "satisfied_by": [name, *also],
                    "needed_by": needed_by,
                    "from": source,
                }
            )
            if req.extras:
                extras_left.append(f"{req.name}[{','.join(sorted(req.extras))}] (wanted by {needed_by})")
            if source == "machine" or name in fetched or name in batch:
                continue
            if name not in pins:
                raise BundleError(f"{name} (needed by {needed_by}) has no pin in requirements.lock")
            if not req.specifier.contains(version.Version(pins[name]), prereleases=True):
                raise BundleError(f"{name}=={pins[name]} of requirements.lock does not meet {text} of {needed_by}")
            batch[name] = pins[name]
        if not batch:
            break
        got = _download([f"{n}=={v}" for n, v in sorted(batch.items())], wheels, python)
        fetched |= set(batch)
        pending = [(r, n) for n in sorted(batch) for r in wheel_requires(got[n])]
    return records, extras_left


def _apt_download(names: tuple[str, ...], dest: Path) -> None:
    """Debian's amd64 packages through an APT state of its own (kept in ~/.cache between builds)."""
    state = Path(os.environ.get("XDG_CACHE_HOME", Path.home() / ".cache")) / "opdsynth" / "apt-amd64"
    (state / "partial").mkdir(parents=True, exist_ok=True)
    opts = [*APT_AMD64, f"-oDir::State::Lists={state}"]
    if not any(state.glob("*Packages*")):
        p = subprocess.run(["apt-get", *opts, "update"], capture_output=True, text=True)
        if p.returncode != 0:
            raise BundleError(f"apt-get update for amd64 failed: {p.stderr.strip()[-300:]}")
    p = subprocess.run(["apt-get", *opts, "download", *names], cwd=dest, capture_output=True, text=True)
    if p.returncode != 0:
        raise BundleError(f"apt-get download {' '.join(names)} failed: {p.stderr.strip()[-300:]}")


def pack_objects(shared: Path, dest: Path, preset: int = 6) -> list[str]:
    """The object folders of ../shared as one .tar.xz, less the folders rendering never reads."""
    if not (shared / OBJECT_SETS[0]).is_dir():
        raise BundleError(f"no {OBJECT_SETS[0]} in {shared} (give --shared, the folder that holds it)")
    sets = [s for s in OBJECT_SETS if (shared / s).is_dir()]

    def keep(info: tarfile.TarInfo) -> tarfile.TarInfo | None:
        parts = Path(info.name).parts
        return None if any(p in NOT_READ for p in parts) or info.name.endswith(".html") else info

    with lzma.open(dest, "wb", preset=preset) as xz, tarfile.open(fileobj=xz, mode="w") as tar:
        for s in sets:
            tar.add(shared / s, arcname=s, filter=keep)
    return sets


def build(out: Path, python: str | None, shared: Path, max_mib: float) -> dict:
    import tomllib

    project = tomllib.loads((REPO / "pyproject.toml").read_text())
    machine = read_machine_packages()
    pins = read_pins(REPO / "requirements.lock")
    shutil.rmtree(out, ignore_errors=True)
    (out / "wheels").mkdir(parents=True)
    (out / "debs").mkdir()
    records, extras_left = follow_requirements(
        project["project"]["dependencies"], machine, pins, out / "wheels", python
    )
    # The editable install builds with --no-build-isolation: its build requirements come along whatever the
    # machine has, since their versions there are not known here (setuptools>=77 reads pyproject's licence).
    build_reqs = project["build-system"]["requires"]
    _download(build_reqs, out / "wheels", python)
    for r in build_reqs:
        req = _packaging()[1].Requirement(r)
        records.append({"requirement": r, "specifier": str(req.specifier), "satisfied_by": [canon(req.name)]})
        records[-1] |= {"needed_by": "build-system", "from": "bundle"}
    _apt_download(VULKAN_DEBS, out / "debs")
    object_sets = pack_objects(shared, out / SAMPLES_FILE)
    files = []
    for path in sorted(p for p in out.rglob("*") if p.is_file()):
        kind = {"wheels": "wheel", "debs": "deb"}.get(path.parent.name, "objects")
        files.append({"path": path.relative_to(out).as_posix(), "kind": kind, "bytes": path.stat().st_size})
        files[-1]["sha256"] = sha256(path)
    total = sum(f["bytes"] for f in files)
    target = python or f"{sys.version_info.major}.{sys.version_info.minor}"
    manifest = {
        "target_python": target,
        "platforms": list(PLATFORMS) if python else "the building interpreter's",
        "built_unix_s": time.time(),
        "built_with_python": sys.version.split()[0],
        "machine_packages": MACHINE_PACKAGES.relative_to(REPO).as_posix(),
        "files": files,
        "total_bytes": total,
        "requires": records,
        "extras_not_bundled": extras_left,
        "object_sets": object_sets,
        "install": "python3 scripts/gpu_bundle.py install --bundle .gpu_bundle --venv .venv",
    }
    (out / "manifest.json").write_text(json.dumps(manifest, indent=1) + "\n")
    total += (out / "manifest.json").stat().st_size
    if total > max_mib * 2**20:
        raise BundleError(f"the bundle {out} holds {total / 2**20:.1f} MiB, over --max-mib {max_mib}")
    return manifest


# ---- install and check ----------------------------------------------------------------------------------------


def load_manifest(bundle: Path) -> dict:
    path = bundle / "manifest.json"
    if not path.is_file():
        raise BundleError(
            f"no {path}: run `make gpu-bundle` where a package registry is reachable, bring the folder"
        )
    return json.loads(path.read_text())


def verify_files(bundle: Path, manifest: dict) -> None:
    here = f"{sys.version_info.major}.{sys.version_info.minor}"
    if manifest["target_python"] != here:
        raise BundleError(f"{bundle} is for Python {manifest['target_python']}, this is {here}: rebuild it")
    for f in manifest["files"]:
        path = bundle / f["path"]
        if not path.is_file() or sha256(path) != f["sha256"]:
            raise BundleError(f"{path} is missing or differs from manifest.json: rebuild or recopy the bundle")


def site_paths(python: str) -> list[str]:
    """The folders that `site` adds to the interpreter's path (its site-packages and those their .pth add)."""
    code = "import json, sys; print(json.dumps(sys.path))"
    bare, full = (json.loads(subprocess.check_output([python, *f, "-c", code])) for f in (["-S"], []))
    return [p for p in full if p and p not in bare and Path(p).is_dir()]


def missing_libraries(debs: list[Path]) -> list[Path]:
    """The packages with a shared library (by its soname, `libX.so.N`) that the dynamic linker does not know."""
    if not (shutil.which("ldconfig") and shutil.which("dpkg-deb")):
        raise BundleError("no ldconfig or dpkg-deb here: cannot tell whether the Vulkan loader is missing")
    known = {
        line.split()[0]
        for line in subprocess.run(["ldconfig", "-p"], capture_output=True, text=True).stdout.splitlines()[1:]
        if line.strip()
    }
    out = []
    for deb in debs:
        listing = subprocess.run(["dpkg-deb", "-c", str(deb)], capture_output=True, text=True).stdout
        paths = (line.split()[5] for line in listing.splitlines() if len(line.split()) > 5)
        sonames = {Path(p).name for p in paths if re.fullmatch(r"lib.+\.so\.\d+", Path(p).name)}
        if sonames - known:
            out.append(deb)
    return out


def _run_or_fail(cmd: list[str]) -> None:
    """pip (no index, no configuration) or dpkg-deb; a failure is one line: the command's last words."""
    p = subprocess.run(cmd, capture_output=True, text=True, env=_pip_env())
    if p.returncode != 0:
        last = (p.stderr.strip() or p.stdout.strip() or "no output").splitlines()[-1]
        raise BundleError(f"`{' '.join(cmd[:4])} ...` exited {p.returncode}: {last}")


def _pip_env() -> dict:
    """No index, no configuration files (whose find-links or index would be a registry), whatever is set."""
    env = {k: v for k, v in os.environ.items() if not k.startswith("PIP_")}
    return env | {"PIP_CONFIG_FILE": os.devnull, "PIP_NO_INDEX": "1", "PIP_DISABLE_PIP_VERSION_CHECK": "1"}


def install(bundle: Path, venv: Path, repo: Path = REPO) -> dict:
    t0 = time.perf_counter()
    manifest = load_manifest(bundle)
    verify_files(bundle, manifest)
    subprocess.run([sys.executable, "-m", "venv", "--without-pip", "--clear", str(venv)], check=True)
    vpy = venv / "bin" / "python"
    purelib = subprocess.check_output([vpy, "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"])
    outer = site_paths(sys.executable)
    line = "import site; " + "; ".join(f"site.addsitedir({p!r})" for p in outer)
    (Path(purelib.decode().strip()) / "_gpu_machine_site.pth").write_text(line + "\n")
    _check(vpy, bundle, "machine")  # a machine without what the list says it has fails before any install
    pip = [str(vpy), "-m", "pip", "install", "-q", "--no-index", "--no-deps"]
    wheels = sorted(str(bundle / f["path"]) for f in manifest["files"] if f["kind"] == "wheel")
    _run_or_fail([*pip, "--ignore-installed", *wheels])
    _run_or_fail([*pip, "--no-build-isolation", "-e", str(repo)])
    with lzma.open(bundle / SAMPLES_FILE) as xz, tarfile.open(fileobj=xz) as tar:
        tar.extractall(venv / "shared", **({"filter": "data"} if hasattr(tarfile, "data_filter") else {}))
    debs = missing_libraries(sorted(bundle.glob("debs/*.deb")))
    for deb in debs:  # into the venv, not /: LD_LIBRARY_PATH (gpu_check.sh) finds them there
        _run_or_fail(["dpkg-deb", "-x", str(deb), str(venv / "gl")])
    _check(vpy, bundle, None)
    return {"seconds": time.perf_counter() - t0, "machine_site": outer, "vulkan_debs": [d.name for d in debs]}


def _check(python: Path, bundle: Path, source: str | None) -> None:
    """`check` run by the venv's interpreter (what the venv sees is what counts)."""
    cmd = [str(python), __file__, "check", "--bundle", str(bundle), *(["--from", source] if source else [])]
    p = subprocess.run(cmd, capture_output=True, text=True)
    if p.returncode != 0:
        lines = p.stderr.strip().splitlines() or [f"`{' '.join(cmd)}` exited {p.returncode}"]
        raise BundleError(lines[-1].removeprefix("gpu_bundle: "))


def unmet(records: list[dict]) -> list[str]:
    """One line for each requirement that this interpreter's installed distributions do not meet."""
    from importlib import metadata

    _, _, specifiers, version = _packaging()
    out = []
    for r in records:
        spec = specifiers.SpecifierSet(r["specifier"])
        have = {}
        for name in r["satisfied_by"]:
            try:
                have[name] = metadata.version(name)
            except metadata.PackageNotFoundError:
                pass
        if any(spec.contains(version.Version(v), prereleases=True) for v in have.values()):
            continue
        found = ", ".join(f"{n} {v}" for n, v in have.items()) or "none"
        where = "this machine" if r["from"] == "machine" else "the bundle"
        out.append(
            f"{r['requirement']} (needed by {r['needed_by']}, expected from {where}) is not met: found {found}"
        )
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    sub = ap.add_subparsers(dest="command", required=True)
    b = sub.add_parser("build", help="download what the GPU machine lacks into --out")
    b.add_argument("--out", type=Path, default=REPO / ".gpu_bundle")
    b.add_argument("--python", default="3.12", help="target Python X.Y, or `running` for this interpreter")
    b.add_argument("--shared", type=Path, default=None, help="the folder holding partnet_mobility_samples")
    b.add_argument("--max-mib", type=float, default=60.0)
    for name, text in (("install", "make --venv from the bundle"), ("check", "check the requirements here")):
        s = sub.add_parser(name, help=text)
        s.add_argument("--bundle", type=Path, default=REPO / ".gpu_bundle")
        if name == "install":
            s.add_argument("--venv", type=Path, default=REPO / ".venv")
        else:
            s.add_argument("--from", dest="source", choices=("machine", "bundle"), help="only these")
    a = ap.parse_args(argv)
    try:
        if a.command == "build":
            python = None if a.python == "running" else a.python
            if python is not None and not re.fullmatch(r"3\.\d+", python):
                ap.error(f"--python {a.python}: give X.Y (e.g. 3.12) or `running`")
            shared = a.shared or _default_shared()
            m = build(a.out.resolve(), python, shared, a.max_mib)
            print(
                f"gpu_bundle: {len(m['files'])} files, {m['total_bytes'] / 2**20:.1f} MiB, Python "
                f"{m['target_python']}, in {a.out}; install there with: {m['install']}"
            )
        elif a.command == "install":
            res = install(a.bundle.resolve(), a.venv.resolve())
            print(f"gpu_bundle: installed {a.venv} in {res['seconds']:.0f} s", file=sys.stderr)
        else:
            records = load_manifest(a.bundle.resolve())["requires"]
            problems = unmet([r for r in records if a.source in (None, r["from"])])
            if problems:
                more = f" (and {len(problems) - 1} more)" if len(problems) > 1 else ""
                raise BundleError(problems[0] + more)
    except BundleError as e:
        print(f"gpu_bundle: {e}", file=sys.stderr)
        return 1
    return 0


def _default_shared() -> Path:
    """../shared beside the repo, else the folder above OPDSYNTH_SAMPLES (as tests/conftest.py finds them)."""
    beside = REPO.parent / "shared"
    if (beside / OBJECT_SETS[0]).is_dir():
        return beside
    return Path(os.environ.get("OPDSYNTH_SAMPLES", "/work/shared/partnet_mobility_samples")).parent


if __name__ == "__main__":
    sys.exit(main())
