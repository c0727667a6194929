"""The package layout is the pipeline: each stage imports only the stages below it, and no module cycle.

Every `import` and `from ... import` of an opdsynth module is read from the source (top-level and inside
functions alike), so a lazy import that reaches up a layer fails here too.
"""

from __future__ import annotations

import ast
from pathlib import Path

import opdsynth

ROOT = Path(opdsynth.__file__).parent
# What each part of the package may import, besides itself and BASE. Lower stages first.
ALLOWED = {
    "assets": set(),
    "dataset": {"assets"},
    "render": {"assets", "dataset"},
    "scenes": {"assets", "dataset", "render"},
    "batch": {"assets", "dataset", "render", "scenes", "doctor"},
    "learn": {"dataset"},
    "inspect": {"assets", "dataset", "render", "scenes"},
    "doctor": {"render", "learn"},  # learn: the pretrained weight file's check (torch-free)
    "children": set(),  # child-process helpers, below every stage
    "faults": set(),  # the fault-injection hook of the tests, below every stage
    "__init__": set(),
}


BASE = {"__init__", "children", "faults"}  # importable by every stage: the version, child-process helpers, faults


def _module_name(path: Path) -> str:
    parts = list(path.relative_to(ROOT.parent).with_suffix("").parts)
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def _imports(path: Path) -> set[str]:
    """Absolute opdsynth modules that `path` imports (relative imports resolved)."""
    me = _module_name(path) if path.is_relative_to(ROOT) else f"opdsynth.{path.stem}"
    package = me if path.name == "__init__.py" else me.rsplit(".", 1)[0]
    found = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            found |= {a.name for a in node.names if a.name.startswith("opdsynth")}
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")[: len(package.split(".")) - node.level + 1]
                mod = ".".join(base + ([node.module] if node.module else []))
            else:
                mod = node.module or ""
            if mod.startswith("opdsynth"):
                found.add(mod)
                # `from opdsynth.x import y` may name a submodule y
                found |= {f"{mod}.{a.name}" for a in node.names if _exists(f"{mod}.{a.name}")}
    return found


def _exists(module: str) -> bool:
    p = ROOT.parent.joinpath(*module.split("."))
    return p.with_suffix(".py").is_file() or (p / "__init__.py").is_file()


def _stage(module: str) -> str:
    parts = module.split(".")
    return parts[1] if len(parts) > 1 else "__init__"


def _graph() -> dict[str, set[str]]:
    return {_module_name(p): {m for m in _imports(p) if _exists(m)} for p in ROOT.rglob("*.py")}


def _upward(graph: dict[str, set[str]]) -> list[str]:
    return [
        f"{mod} imports {dep}"
        for mod, deps in sorted(graph.items())
        for dep in sorted(deps)
        if _stage(dep) != _stage(mod) and _stage(dep) not in BASE and _stage(dep) not in ALLOWED[_stage(mod)]
    ]


def test_every_stage_imports_only_the_stages_below_it():
    graph = _graph()
    assert len(graph) > 40 and any("opdsynth.dataset.records" in d for d in graph.values())
    assert set(map(_stage, graph)) <= set(ALLOWED), sorted(set(map(_stage, graph)) - set(ALLOWED))
    assert not _upward(graph)


def test_no_import_cycle_between_modules():
    graph = _graph()
    state: dict[str, int] = {}  # 1: on the stack, 2: done

    def visit(mod: str, stack: list[str]) -> list[str] | None:
        state[mod] = 1
        for dep in sorted(graph.get(mod, ())):
            if dep.startswith(mod + ".") or mod.startswith(dep + "."):
                continue  # a package and its own submodules
            if state.get(dep) == 1:
                return [*stack, mod, dep]
            if dep not in state and (cycle := visit(dep, [*stack, mod])):
                return cycle
        state[mod] = 2
        return None

    for mod in sorted(graph):
        if mod not in state:
            cycle = visit(mod, [])
            assert cycle is None, " -> ".join(cycle)


def test_the_checker_sees_an_upward_import(tmp_path):
    """The check above can fail: a learn module that imports the renderer is named, a downward one is not."""
    probe = tmp_path / "probe.py"
    probe.write_text("from opdsynth.render.plan import RenderConfig\nfrom opdsynth.dataset import reader\n")
    assert _imports(probe) == {"opdsynth.render.plan", "opdsynth.dataset", "opdsynth.dataset.reader"}
    graph = {"opdsynth.learn.probe": {"opdsynth.render.plan", "opdsynth.dataset.reader"}}
    assert _upward(graph) == ["opdsynth.learn.probe imports opdsynth.render.plan"]


REPO = ROOT.parent
TORCH_FREE = ("dataset", "inspect")  # the format and the tools that look at it load no torch


def _modules_of(stage: str) -> list[str]:
    return sorted(m for m in _graph() if _stage(m) == stage)


def _torch_loaded_after(modules: list[str]) -> bool:
    import subprocess
    import sys

    code = "import importlib, sys\n" + "".join(f"importlib.import_module({m!r})\n" for m in modules)
    code += "print('torch' in sys.modules)\n"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120, check=True)
    return out.stdout.strip().splitlines()[-1] == "True"


def test_the_format_and_the_inspection_tools_load_no_torch():
    """Every module of opdsynth.dataset and opdsynth.inspect, imported in a fresh interpreter, leaves torch out."""
    modules = [m for stage in TORCH_FREE for m in _modules_of(stage)]
    assert "opdsynth.dataset.reader" in modules and "opdsynth.inspect.preview" in modules, modules
    assert not _torch_loaded_after(modules)
    assert _torch_loaded_after(["opdsynth.learn.data"])  # the probe can see torch: the check above can fail


def test_every_path_the_docs_name_exists():
    """The stage table's packages (docs/architecture.md) and the files in brackets beside each, and every repo path
    in backticks in the README and the guide's pages."""
    import re

    text = (REPO / "docs" / "architecture.md").read_text()
    table = text[text.index("## The stages") : text.index("## The task protocol")]
    rows = [line for line in table.splitlines() if line.startswith("| ") and "`opdsynth/" in line]
    assert len(rows) >= 6, rows
    missing = []
    for row in rows:
        package = row.split("|")[3]
        top = re.search(r"`(opdsynth/[\w/]+/)`", package).group(1)
        for name in re.findall(r"`([\w./]+)`", package):
            path = REPO / name if name.startswith("opdsynth/") else REPO / top / name
            if not path.exists():
                missing.append(str(path.relative_to(REPO)))
    for doc in [REPO / "README.md", REPO / "CHANGELOG.md", *sorted((REPO / "docs").rglob("*.md"))]:
        for name in re.findall(
            r"`((?:opdsynth|benchmarks|tests|scripts|docs|cli|assets_manifest|backgrounds)/[^`*<{ ]*)`",
            doc.read_text(),
        ):
            if not (REPO / name).exists():
                missing.append(f"{doc.relative_to(REPO)}: {name}")
    assert not missing, missing
