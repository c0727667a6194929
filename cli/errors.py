"""The one place that turns the library's expected errors into one `error: ...` line and an exit status.

Bad input (a manifest field that is missing or mistyped, a folder that is no dataset, an output folder that cannot
be made, a full disk) reaches the user as a ValueError (ManifestError included) or an OSError: one line that names
the file or field and the reason, exit 2. Anything else is a bug: one line with the exception, where it was raised
and how to see the traceback (`OPDSYNTH_DEBUG=1`), exit 3. With `OPDSYNTH_DEBUG=1` every error keeps its traceback.
"""

from __future__ import annotations

import functools
import os
import tempfile
import traceback
from collections.abc import Callable
from pathlib import Path

import typer
from rich.console import Console
from typer.exceptions import TyperException

from .output import error, say

console = Console(stderr=True)
DEBUG_ENV = "OPDSYNTH_DEBUG"
USER_ERRORS = (ValueError, OSError)  # what the library raises for bad input and unusable paths
BAD_INPUT, INTERNAL_ERROR, INTERRUPTED = 2, 3, 130


def describe(e: BaseException) -> str:
    """The error's line: an OSError as 'PATH: reason' (os.mkdir's FileNotFoundError, a write's ENOSPC ...)."""
    if isinstance(e, OSError) and e.strerror:
        paths = [str(p) for p in (e.filename, e.filename2) if p is not None]
        return ": ".join([" -> ".join(paths), e.strerror] if paths else [e.strerror])
    return str(e) or type(e).__name__


def exit_with(message: str, code: int = BAD_INPUT, label: str = "error") -> typer.Exit:
    """Say `label: message` on one line (stderr) and give the typer.Exit of `code` to raise: for an expected end
    that is not bad input (a run stopped by Ctrl-C or a dead loader, a loss that went non-finite)."""
    say(console, (label, "red"), ": ", message)
    return typer.Exit(code)


def _where(e: BaseException) -> str:
    frames = traceback.extract_tb(e.__traceback__)
    if not frames:
        return ""
    f = frames[-1]
    try:
        name = str(Path(f.filename).resolve().relative_to(Path(__file__).resolve().parents[1]))
    except ValueError:
        name = f.filename
    return f" at {name}:{f.lineno}"


def handle_errors(command: Callable) -> Callable:
    """Wrap a Typer command: expected errors become one line and exit 2, others one line and exit 3."""

    @functools.wraps(command)
    def wrapper(*args, **kwargs):
        try:
            return command(*args, **kwargs)
        except (typer.Exit, typer.Abort, TyperException):
            raise  # typer.Exit and usage errors: already said
        except KeyboardInterrupt:
            if os.environ.get(DEBUG_ENV):
                raise
            error(console, "interrupted (Ctrl-C)")  # render and train say first what was kept and how to go on
            raise typer.Exit(INTERRUPTED) from None
        except USER_ERRORS as e:
            if os.environ.get(DEBUG_ENV):
                raise
            error(console, describe(e))
            raise typer.Exit(BAD_INPUT) from None
        except Exception as e:
            if os.environ.get(DEBUG_ENV):
                raise
            error(
                console,
                f"internal error, {type(e).__name__}{_where(e)}: {describe(e)} "
                f"(a bug in opdsynth; rerun with {DEBUG_ENV}=1 for the traceback)",
            )
            raise typer.Exit(INTERNAL_ERROR) from None

    return wrapper


def handle_all(app: typer.Typer) -> None:
    """Wrap every command registered on `app` so far."""
    for info in app.registered_commands:
        info.callback = handle_errors(info.callback)


def _unusable(folder: Path) -> str | None:
    """Why `folder` cannot be made or written (the OS's reason); None once it exists and takes a file."""
    try:
        folder.mkdir(parents=True, exist_ok=True)
        with tempfile.TemporaryFile(dir=folder):
            pass
    except OSError as e:
        return e.strerror or str(e)
    return None


def output_folder(option: str, path: Path) -> Path:
    """Make an output folder before any work, so that one that cannot be made or written is one line naming the
    option and the OS's reason, not a traceback (or a lost render) later."""
    reason = _unusable(path)
    if reason:
        raise ValueError(f"{option} {path}: cannot make or write this folder ({reason})")
    return path


def output_file(option: str, path: Path) -> Path:
    """The folder of an output file, made now (see output_folder)."""
    reason = _unusable(path.parent)
    if reason:
        raise ValueError(f"{option} {path}: cannot make or write its folder {path.parent} ({reason})")
    return path


def dataset_folder(path: Path, need: str = "annotations") -> Path:
    """A dataset folder of `opdsynth render` that has `need` (annotations/ or shards/); else a ValueError."""
    if not path.is_dir():
        raise ValueError(f"{path}: no such folder (a dataset of `opdsynth render --out`)")
    if not (path / need).is_dir():
        raise ValueError(f"{path}: not a dataset of `opdsynth render`: it has no {need}/ folder")
    return path
