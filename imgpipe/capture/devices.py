"""The cell's devices for a run: a connected robot, and a camera in this process or the capture daemon.

``cell.toml`` names the backends (:func:`imgpipe.robot.make_robot`,
:func:`imgpipe.camera.make_camera`); shots go through the capture daemon
when one serves the workspace.
"""

from __future__ import annotations

import contextlib
from dataclasses import dataclass
from typing import Callable, Iterator, Optional

from imgpipe.camera import Camera, make_camera
from imgpipe.capture.client import DaemonClient, DaemonShooter, running
from imgpipe.capture.shots import Shooter, ShotService
from imgpipe.config import Cell, ConfigError
from imgpipe.robot import Robot, make_robot
from imgpipe.workspace import Workspace

__all__ = ["Devices", "devices", "daemon_client", "announcement"]


@dataclass
class Devices:
    """The cell's devices for one run: a connected robot, and an open camera or a daemon client."""

    robot: Robot
    camera: Optional[Camera] = None
    daemon: Optional[DaemonClient] = None

    @property
    def via(self) -> str:
        return "daemon" if self.daemon is not None else "in-process"

    def shooter(self) -> Shooter:
        """What the engine shoots with: the daemon when one is in use, else this process's camera."""
        if self.daemon is not None:
            return DaemonShooter(self.daemon)
        if self.camera is None:
            raise ValueError("no camera and no capture daemon: nothing to shoot with")
        return ShotService(self.camera)


def announcement(cell: Cell, dev: Devices) -> list[dict]:
    """What a run says, loudly, about the devices it opened: one ``{kind, backend, detail, simulated}``
    for the robot and one for the camera (the capture daemon's address when shots go through it)."""
    r = dev.robot
    out = [{"kind": "robot", "backend": r.backend, "detail": r.describe(), "simulated": not getattr(r, "is_real", True)}]
    if dev.daemon is not None:
        o = cell.daemon
        out.append({"kind": "camera", "backend": cell.camera, "detail": f"shots through the capture daemon at {o.host}:{o.port}",
                    "simulated": cell.camera == "sim"})
    else:
        c = dev.camera
        out.append({"kind": "camera", "backend": c.backend, "detail": c.describe(), "simulated": c.backend == "sim"})
    return out


def daemon_client(cell: Cell, ws: Optional[Workspace] = None) -> Optional[DaemonClient]:
    """A client for the capture daemon serving this workspace when one is running, else None."""
    ws = ws or Workspace.find(cell.source.parent if cell.source else None)
    addr = running(ws, token=cell.daemon.token)
    if addr is None:
        return None
    return DaemonClient(addr[0], addr[1], token=cell.daemon.token)


@contextlib.contextmanager
def devices(cell: Cell, ws: Optional[Workspace] = None, *, use_daemon: Optional[bool] = None,
            on_open: Optional[Callable[[Devices], None]] = None) -> Iterator[Devices]:
    """Open the robot and the camera that ``cell.toml`` names; close them however the block ends.

    Shots go through the capture daemon when one is running (``use_daemon`` None),
    else through a camera opened here. ``use_daemon`` True requires the daemon.
    """
    client = daemon_client(cell, ws) if use_daemon is not False else None
    if use_daemon and client is None:
        raise ConfigError(
            f"no capture daemon answers on {cell.daemon.host}:{cell.daemon.port}; start it with 'imgpipe camera daemon'"
        )
    robot = make_robot(cell, connect=False)
    camera = None
    try:
        robot.connect()
        if client is None:
            camera = make_camera(cell, workspace=ws)
            camera.open()
        dev = Devices(robot, camera, client)
        if on_open is not None:
            on_open(dev)
        yield dev
    finally:
        try:
            if camera is not None:
                camera.close()
        finally:
            try:
                robot.close()
            finally:
                if client is not None:
                    client.close()
