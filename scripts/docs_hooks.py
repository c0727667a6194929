"""The documentation site's generated pages (an mkdocs hook: mkdocs.yml `hooks:`), made at every build so they
cannot drift from the code:

- `reference/cli.md`: every command of `opdsynth` and every option, read from the click command that Typer builds
  of the CLI (`typer.main.get_command`), whose parameters come from the `Opt` tables (cli/options.py,
  cli/render_options.py, cli/*_cmds.py): flag, type, default, help, grouped by the help panel as in `--help`;
- `changelog.md`: the repository's CHANGELOG.md;
- `results/*.png`: the pictures of benchmarks/results/ that the pages show.

`python scripts/docs_hooks.py` prints the CLI reference.
"""

from __future__ import annotations

import os
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
CORES = len(os.sched_getaffinity(0))


def _default(param) -> str:
    if param.required:
        return "required"
    if getattr(param, "is_flag", False):
        if param.secondary_opts:
            return f"`{param.opts[0] if param.default else param.secondary_opts[0]}`"
        return "on" if param.default else "off"
    value = param.default
    if value is None or value == () or callable(value):
        return "none"
    if param.name == "workers" and value == CORES:
        return "the number of cores"  # os.sched_getaffinity at import: this machine's
    if isinstance(value, tuple):
        value = ",".join(str(v) for v in value)
    return f"`{value}`"


def _type(param) -> str:
    if getattr(param, "is_flag", False):
        return "switch"
    return f"`{param.bare_type()}`"  # the annotation the option was declared with (int, Path, tuple[...])


def _cell(text: str | None) -> str:
    return (text or "").replace("|", "\\|").replace("\n", " ").strip()


def _flags(param) -> str:
    if _is_argument(param):
        return f"`{(param.metavar or param.name).upper()}` (argument)"
    return ", ".join(f"`{o}`" for o in [*param.opts, *param.secondary_opts])


def _is_argument(param) -> bool:
    return type(param).__name__.endswith("Argument")  # typer's own click (typer._click) or click's


def cli_reference() -> str:
    """The Markdown of every command and option of the `opdsynth` app, in the order of `opdsynth --help`."""
    import typer

    from opdsynth_cli.main import app

    root = typer.main.get_command(app)
    lines = [
        "# Command reference",
        "",
        "Generated at each build from the CLI's own option tables (`scripts/docs_hooks.py`): what `--help` says,",
        "command by command. Defaults are the configs' (`RunConfig`, `RenderConfig`, `SceneConfig`, `TrainConfig`,",
        "...). Every command answers bad input with one `error:` line and exit 2.",
        "",
        "```",
        "opdsynth --version",
        "opdsynth COMMAND --help",
        "```",
        "",
    ]
    for name, command in root.commands.items():
        if command.hidden:
            continue
        lines += [f"## `opdsynth {name}`", "", _cell(command.help).split("\f")[0], ""]
        if not command.params:
            lines += ["No options.", ""]
        panels: dict[str, list] = {}
        for param in command.params:
            panel = getattr(param, "rich_help_panel", None) or ("Arguments" if _is_argument(param) else "Options")
            panels.setdefault(panel, []).append(param)
        for panel, params in panels.items():
            if len(panels) > 1:
                lines += [f"**{panel}**", ""]
            lines += ["| option | type | default | what it does |", "|---|---|---|---|"]
            for p in params:
                help_text = _cell(getattr(p, "help", None))
                lines.append(f"| {_flags(p)} | {_type(p)} | {_default(p)} | {help_text} |")
            lines.append("")
    return "\n".join(lines)


# ---- the mkdocs hook --------------------------------------------------------------------------------------------


def on_files(files, config):
    from mkdocs.structure.files import File

    files.append(File.generated(config, "reference/cli.md", content=cli_reference()))
    changelog = (REPO / "CHANGELOG.md").read_text().replace("](docs/", "](")  # links from the site root
    files.append(File.generated(config, "changelog.md", content=changelog))
    for png in sorted((REPO / "benchmarks" / "results").glob("*.png")):
        files.append(File.generated(config, f"results/{png.name}", abs_src_path=str(png)))
    return files


if __name__ == "__main__":
    sys.stdout.write(cli_reference() + "\n")
