"""CLI commands: ui, the workbench (see imgpipe.cli)."""

from __future__ import annotations

from pathlib import Path
from typing import Optional

import typer

from imgpipe.cli._common import WorkspaceOpt, console, fail, workspace
from imgpipe.config import ConfigError
from imgpipe.extras import MissingExtraError


def ui_cmd(
    port: int = typer.Option(8765, "--port", min=1, max=65535, help="TCP port."),
    host: str = typer.Option("127.0.0.1", "--host", help="Address to bind; anything but loopback needs --token."),
    token: Optional[str] = typer.Option(None, "--token", help="Shared token; then open http://HOST:PORT/?token=T."),
    ws: Optional[Path] = WorkspaceOpt,
) -> None:
    """The workbench: set up parts (surfaces, plan, masks) and watch runs in the browser.

    Serves http://127.0.0.1:8765/ until Ctrl-C. Needs the ui extra
    (pip install 'imgpipe[ui]'). Exit 0 ok, 2 bad input.
    """
    # Heavy (the planner, the web stack): imported when the command runs, so `imgpipe --help` stays fast.
    from imgpipe.ui.server import check_bind, require_extra, serve

    try:
        check_bind(host, token)
        require_extra()
    except (ConfigError, MissingExtraError) as e:
        raise fail(str(e)) from None
    w = workspace(ws)
    q = f"?token={token}" if token else ""
    console.print(f"workbench for {w.root}: http://{host if ':' not in host else f'[{host}]'}:{port}/{q}  (Ctrl-C stops)")
    try:
        serve(w, host=host, port=port, token=token)
    except OSError as e:
        raise fail(f"ui: cannot listen on {host}:{port} ({e.strerror}); pick another --port") from None


def register(app: typer.Typer) -> None:
    """Add this module's commands to the app."""
    app.command("ui")(ui_cmd)
