"""CLI command: ``imgpipe doctor`` (see imgpipe.cli and imgpipe.doctor)."""

from __future__ import annotations

import shutil
from pathlib import Path
from typing import Optional

import click
import typer
from rich.text import Text

from imgpipe.cli._common import EXIT_BAD_INPUT, PART_RANGE, WorkspaceOpt, console, fail, print_json, workspace
from imgpipe.errors import ConfigError

_STYLE = {"ok": "green", "warn": "bold yellow", "fail": "bold red"}


def doctor_cmd(
    ws_path: Optional[Path] = WorkspaceOpt,
    part: Optional[int] = typer.Option(None, "--part", "-p", **PART_RANGE, help="Check the camera with this part's [camera] "
                                       "exposure (default: f/22, 1/100 s, ISO 5000)."),
    as_json: bool = typer.Option(False, "--json", help="Print the items as a JSON list of "
                                 "{check, status, message, fix} on stdout."),
) -> None:
    """Check the cell before a run: camera, robot, twin, disk and workspace; one item per check with the fix.

    Never moves the arm: the robot is read over RTDE receive and the dashboard
    only (ur_rtde's control interface, whose constructor stops a running
    program, is not opened). It sets the camera's exposure, as a run does, and
    never releases the shutter. Exit 0 all ok (warnings allowed), 1 an item
    failed, 2 bad input (e.g. an unknown --part).
    """
    from imgpipe import doctor

    ws = workspace(ws_path)
    try:
        items = doctor.run(ws, part=part)
    except ConfigError as e:
        raise fail(str(e), EXIT_BAD_INPUT) from None
    if as_json:
        print_json([i.as_dict() for i in items])
    else:
        ctx = click.get_current_context(silent=True)
        width = (ctx.terminal_width if ctx is not None and ctx.terminal_width else None) \
            or shutil.get_terminal_size((80, 24)).columns
        for status, line in doctor.format_items(items, width):
            text = Text(line)
            if status:
                text.stylize(_STYLE.get(status, ""), 0, len(status))
            console.print(text, soft_wrap=True)
        n = {s: sum(i.status == s for i in items) for s in ("ok", "warn", "fail")}
        console.print(f"doctor: {n['ok']} ok, {n['warn']} warning(s), {n['fail']} failed", soft_wrap=True)
    raise typer.Exit(doctor.exit_code(items))


def register(app: typer.Typer) -> None:
    """Add this module's commands to the app."""
    app.command("doctor")(doctor_cmd)
