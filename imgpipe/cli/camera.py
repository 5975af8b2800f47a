"""CLI commands: ``imgpipe camera list|config|shoot`` and ``imgpipe daemon``."""

from __future__ import annotations

from contextlib import contextmanager
from pathlib import Path
from typing import Iterator, Optional

import typer
from rich.markup import escape

from imgpipe.cli._common import (
    EXIT_BAD_INPUT,
    EXIT_PROBLEM,
    PART_RANGE,
    WorkspaceOpt,
    announce,
    console,
    print_json,
    workspace,
)
from imgpipe.cli._common import fail as _fail
from imgpipe.config import ConfigError
from imgpipe.config import load_workspace_part, load_workspace_cell


def fail(message: str, code: int = EXIT_BAD_INPUT) -> typer.Exit:
    # _fail escapes the markup already (messages name cell.toml tables such as [gphoto2]);
    # escaping here too printed a literal "\[daemon]".
    return _fail(message, code)


@contextmanager
def _bad_input() -> Iterator[None]:
    from imgpipe.imageio import ImageError

    try:
        yield
    except (ConfigError, ImageError, FileNotFoundError) as e:
        raise fail(str(e)) from None

camera_app = typer.Typer(help="The camera named in cell.toml: list, show exposure widgets, one test shot.",
                         no_args_is_help=True)

PartOpt = typer.Option(None, "--part", "-p", **PART_RANGE, help="Part whose [camera] exposure to use (default: the workspace's only part).")
JsonOpt = typer.Option(False, "--json", help="Print one JSON object on stdout.")


def _announce(cam) -> None:
    announce("camera", cam.backend, cam.describe(), simulated=cam.backend == "sim")


def _part(ws, part: Optional[int]):
    """(the part, its number): --part, else the workspace's only part, else (None, None)."""
    if part is None:
        parts = ws.parts()
        if len(parts) == 1:
            part = parts[0]
    return (load_workspace_part(ws, part), part) if part is not None else (None, None)


def _settings(ws, part: Optional[int]):
    from imgpipe.config import CameraSettings

    p, pid = _part(ws, part)
    return (p.camera if p is not None else CameraSettings()), pid


def _refuse_if_daemon(ws, backend: str) -> None:
    from imgpipe.capture import daemon

    up = daemon.running(ws)
    if up and backend == "gphoto2":
        raise fail(f"the imgpipe daemon on {up[0]}:{up[1]} owns the camera (libgphoto2 allows one claimant); "
                   "use 'imgpipe capture', or stop the daemon first", EXIT_PROBLEM)


@camera_app.command("list")
def list_cmd(ws_path: Optional[Path] = WorkspaceOpt, as_json: bool = JsonOpt) -> None:
    """The cameras: the simulated one when cell.toml selects camera = "sim", and every body libgphoto2
    detects on USB (model and port); and the backend cell.toml selects."""
    from imgpipe.camera import CameraError, make_camera
    from imgpipe.camera.gphoto2 import list_cameras

    ws = workspace(ws_path)
    cell = None
    with _bad_input():
        if ws.cell_toml.is_file():
            cell = load_workspace_cell(ws)
    backend = cell.camera if cell is not None else None
    cams: list[dict] = []
    if backend == "sim":
        from imgpipe.camera.sim import MODEL, PORT

        cams.append({"model": MODEL, "port": PORT, "simulated": True, "describe": make_camera(cell, workspace=ws).describe()})
    usb_error = None
    try:
        cams += [{"model": m, "port": p, "simulated": False} for m, p in list_cameras()]
    except CameraError as e:
        if backend != "sim":  # the cell's camera is the one on USB: not finding it is the problem
            raise fail(str(e), EXIT_PROBLEM) from None
        usb_error = str(e)
    if as_json:
        print_json({"backend": backend, "cameras": cams, "usb_error": usb_error})
        return
    console.print(f"cell.toml selects camera backend: [bold]{backend or '(no cell.toml)'}[/]")
    for c in cams:
        label = "  [bold black on yellow] SIMULATED [/]" if c["simulated"] else ""
        console.print(f"  {escape(c['port']):<16} {escape(c['model'])}{label}")
    if usb_error:
        console.print(f"USB detection unavailable: {escape(usb_error)}", soft_wrap=True)
    elif not any(not c["simulated"] for c in cams):
        console.print("no camera detected on USB (is it on, awake, and in PTP mode?)")


@camera_app.command("config")
def config_cmd(ws_path: Optional[Path] = WorkspaceOpt, part: Optional[int] = PartOpt, as_json: bool = JsonOpt) -> None:
    """Show the exposure widgets (aperture, shutterspeed, iso, imageformat, capturetarget, mode) and the part's values."""
    from imgpipe.camera import CameraError, make_camera

    ws = workspace(ws_path)
    with _bad_input():
        cell = load_workspace_cell(ws)
        want, pid = _settings(ws, part)
    cam = make_camera(cell, workspace=ws)
    _refuse_if_daemon(ws, cam.backend)
    try:
        cam.open()
        _announce(cam)
        widgets = cam.exposure_widgets()
    except CameraError as e:
        raise fail(str(e), EXIT_PROBLEM) from None
    finally:
        cam.close()
    wanted = want.model_dump()
    if as_json:
        print_json({"backend": cam.backend, "part": pid, "wanted": wanted, "widgets": widgets})
        return
    for key, w in widgets.items():
        if "error" in w:
            console.print(f"{w['path']:<42} [red]{w['error']}[/]")
            continue
        target = wanted.get(key) if key != "autoexposuremode" else "Manual"
        mark = "" if target is None else ("  [green]ok[/]" if str(w["value"]) == str(target) else f"  [yellow]part wants {target}[/]")
        console.print(f"{w['path']:<42} {w['type']:<6} current {w['value']!s:<24}{mark}")
        if w.get("choices"):
            console.print(f"    choices: {', '.join(map(str, w['choices']))}", soft_wrap=True)


@camera_app.command("shoot")
def shoot_cmd(
    out: Path = typer.Argument(..., help="Output file, e.g. test.jpg (with RAW+JPEG the raw lands beside it)."),
    ws_path: Optional[Path] = WorkspaceOpt,
    part: Optional[int] = PartOpt,
    region: Optional[int] = typer.Option(
        None, "--region", "-r", min=1, help="Sim camera: the region whose taught pose the shot renders (default: the "
        "part's first region with a tcp_pose). A real camera shoots where it points."),
    as_json: bool = JsonOpt,
) -> None:
    """One test shot at the part's exposure; checks the EXIF exposure of the result."""
    from imgpipe.camera import CameraError, make_camera
    from imgpipe.camera.exif import exposure_problems
    from imgpipe.config import CameraSettings

    ws = workspace(ws_path)
    with _bad_input():
        cell = load_workspace_cell(ws)
        p, pid = _part(ws, part)
    want = p.camera if p is not None else CameraSettings()
    if out.suffix.lower() not in (".jpg", ".jpeg"):
        raise fail(f"{out}: expected a .jpg output name", EXIT_BAD_INPUT)
    cam = make_camera(cell, workspace=ws)
    _refuse_if_daemon(ws, cam.backend)
    try:
        with _bad_input():
            # The twin renders a region at its taught pose, as a calibration shot: no robot needs to move.
            view = cam.view_of_test_shot(p, region) if cam.backend == "sim" else None
        cam.open()
        _announce(cam)
        if view is not None:
            console.print(f"the twin renders part {view.part} region {view.region} at its taught pose")
        read = cam.apply_settings(want)
        shot = cam.capture(out.parent if str(out.parent) else Path("."), out.stem, view=view)
    except CameraError as e:
        raise fail(f"{e.code}: {e}", EXIT_PROBLEM) from None
    finally:
        cam.close()
    problems = exposure_problems(shot.exif, want)
    files = [{"file": str(f.path), "sha256": f.sha256, "size": f.size} for f in shot.files]
    if as_json:
        print_json({"backend": cam.backend, "part": pid, "region": None if view is None else view.region, "settings": read, "exif": {k: v for k, v in shot.exif.items()
                    if k != "sim_H"}, "files": files, "retries": shot.retries, "problems": problems})
    else:
        for f in files:
            console.print(f"{f['file']}  {f['size']} bytes  sha256 {f['sha256']}")
        console.print(f"EXIF: f/{shot.exif.get('aperture')}  {shot.exif.get('shutterspeed')} s  ISO {shot.exif.get('iso')}"
                      f"  (retries {shot.retries})")
        for p in problems:
            console.print(f"[bold red]exposure mismatch:[/] {p}")
    if problems:
        raise typer.Exit(EXIT_PROBLEM)


def daemon_cmd(
    ws_path: Optional[Path] = WorkspaceOpt,
    host: Optional[str] = typer.Option(None, "--host", help="Address to listen on (default [daemon] host, 127.0.0.1). "
                                                            "Anything but loopback needs --token."),
    port: Optional[int] = typer.Option(None, "--port", help="TCP port (default [daemon] port, 5077; 0 = any free port)."),
    token: Optional[str] = typer.Option(None, "--token", help="Shared token; clients send 'TOKEN <token>' first.",
                                        envvar="IMGPIPE_DAEMON_TOKEN"),
    part: Optional[int] = PartOpt,
) -> None:
    """Own the camera and serve capture requests over TCP until SIGTERM / Ctrl-C (protocol: see README)."""
    from imgpipe.capture import daemon
    from imgpipe.camera import CameraError

    ws = workspace(ws_path)

    def ready(d: "daemon.CaptureDaemon") -> None:
        _announce(d.camera)
        auth = "token required" if d.token else "no token (loopback only)"
        console.print(f"imgpipe daemon: listening on {d.host}:{d.port}, {auth}; workspace {ws.root}")

    try:
        daemon.serve(ws, host=host, port=port, token=token, part=part, on_ready=ready)
    except ConfigError as e:
        raise fail(str(e), EXIT_BAD_INPUT) from None
    except CameraError as e:
        raise fail(f"{e.code}: {e}", EXIT_PROBLEM) from None


def register(app: typer.Typer) -> None:
    """Add this module's commands to the app."""
    app.add_typer(camera_app, name="camera")
    app.command("daemon")(daemon_cmd)
