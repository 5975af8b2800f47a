"""CLI commands: part new (see imgpipe.cli)."""

from __future__ import annotations

from pathlib import Path
from typing import Optional

import typer

from imgpipe.cli._common import PART_RANGE, WorkspaceOpt, console, fail, workspace
from imgpipe.ui.parts import UIError, new_part

part_app = typer.Typer(help="Part definitions: calibration/part_<N>/part.toml.", no_args_is_help=True)


@part_app.command("new")
def new_cmd(
    part: int = typer.Argument(..., **PART_RANGE, help="Part number N (calibration/part_<N>/), 1..9999."),
    name: str = typer.Option(..., "--name", help="The part's name."),
    aperture: str = typer.Option("22", "--aperture", help="Aperture, the camera's own choice string (F/22)."),
    shutterspeed: str = typer.Option("1/100", "--shutterspeed", help="Shutter speed, the camera's choice string, s."),
    iso: str = typer.Option("5000", "--iso", help="ISO, the camera's choice string."),
    ws: Optional[Path] = WorkspaceOpt,
) -> None:
    """Create calibration/part_<N>/part.toml with [part] and [camera] and no regions yet.

    Regions follow from `imgpipe plan --part N` (CAD parts) or the workbench
    (`imgpipe ui`). Exit 0 ok, 2 bad input or the part exists.
    """
    w = workspace(ws)
    try:
        path = new_part(w, part, name, {"aperture": aperture, "shutterspeed": shutterspeed, "iso": iso})
    except UIError as e:
        raise fail(str(e)) from None
    console.print(f"wrote {path}")


def register(app: typer.Typer) -> None:
    """Add this module's commands to the app."""
    app.add_typer(part_app, name="part")
