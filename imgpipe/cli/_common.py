"""Shared CLI plumbing: the workspace option, the console, exit codes, errors."""

from __future__ import annotations

import json
import sys
from contextlib import contextmanager
from pathlib import Path
from typing import Any, Iterator, Optional

import typer
from rich.console import Console
from rich.markup import escape

from imgpipe.errors import ConfigError  # not imgpipe.config: its schema loads the core (OpenCV); `imgpipe plan` needs neither
from imgpipe.extras import MissingExtraError
from imgpipe.imageio import ImageError, OutputError
from imgpipe.workspace import MAX_PART_ID, Workspace

EXIT_OK, EXIT_PROBLEM, EXIT_BAD_INPUT = 0, 1, 2

#: The range of every --part option (typer's min/max): a part number outside it is refused before a folder is named.
PART_RANGE = {"min": 1, "max": MAX_PART_ID}

#: Human output goes to stderr so that ``--json`` stdout stays one clean object.
console = Console(stderr=True, highlight=False)

WorkspaceOpt = typer.Option(
    None,
    "--workspace",
    "-w",
    help="Workspace folder (calibration/, masks/, capture/). Default: $IMGPIPE_WORKSPACE, else the current folder.",
    show_default=False,
)


def workspace(path: Optional[Path]) -> Workspace:
    return Workspace.find(path)


class _JsonMode:
    """``--json`` on the command line (set by the root group for one command): stdout then holds one JSON value
    however the command ends, its result or ``{"ok": false, "error": ..., "exit_code": ...}``."""

    wanted = False
    printed = False


json_mode = _JsonMode()


def print_json_error(message: str, code: int) -> None:
    """Under ``--json``, when the command has printed no JSON yet: the error as the one JSON object on stdout."""
    if json_mode.wanted and not json_mode.printed:
        print_json({"ok": False, "error": message, "exit_code": code})


def fail(message: str, code: int = EXIT_BAD_INPUT) -> "typer.Exit":
    # escape: messages name TOML tables like [daemon], which rich would eat as markup
    console.print(f"[bold red]error:[/] {escape(message)}", soft_wrap=True)
    print_json_error(message, code)
    return typer.Exit(code)


@contextmanager
def bad_input_exits() -> Iterator[None]:
    """Turn the library's one-line input errors into exit code 2, without a traceback."""
    try:
        yield
    except OutputError as e:  # a full disk or unwritable folder: the input was fine
        raise fail(str(e), EXIT_PROBLEM) from None
    except (ConfigError, ImageError, FileNotFoundError, MissingExtraError) as e:
        raise fail(str(e)) from None


def print_json(obj: Any) -> None:
    """The command's one JSON value, on stdout (``--json``); human output goes to stderr."""
    sys.stdout.write(json.dumps(obj, separators=(",", ":")) + "\n")
    sys.stdout.flush()
    json_mode.printed = True


def announce(kind: str, backend: str, detail: str, *, simulated: bool) -> None:
    """Say loudly which device backend is in use (never a silent fallback)."""
    style = "bold black on yellow" if simulated else "bold white on red"
    label = "SIMULATED" if simulated else "REAL"
    console.print(f"[{style}] {label} {kind.upper()} [/] backend={backend}  {detail}")
