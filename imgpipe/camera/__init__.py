"""Cameras: one protocol (:mod:`imgpipe.camera.base`), two backends.

``cell.toml`` names the backend: ``camera = "gphoto2"`` (a real body over
libgphoto2, :mod:`imgpipe.camera.gphoto2`) or ``camera = "sim"`` (synthetic
shots rendered at the robot's actual pose, :mod:`imgpipe.camera.sim`). There is
no fallback from one to the other.
"""

from __future__ import annotations

from typing import Any, Optional

from imgpipe.camera.base import Camera, CameraError, Shot, ShotFile, ShotView
from imgpipe.camera.gphoto2 import Gphoto2Camera
from imgpipe.camera.transfer import RECONNECT, RETRYABLE, capture_with_retries, save_file
from imgpipe.config import Cell, Part

__all__ = [
    "Camera",
    "CameraError",
    "Shot",
    "ShotFile",
    "ShotView",
    "make_camera",
    "check_scene",
    "capture_with_retries",
    "save_file",
    "RETRYABLE",
    "RECONNECT",
]


def _sim():
    # The sim's mesh scene pulls the planner's mesh loading (trimesh) and the renderer: optional extras.
    from imgpipe.camera import sim

    return sim


def make_camera(cell: Cell, part: Optional[Part] = None, *, workspace: Any = None, gp: Any = None) -> Camera:
    """The camera backend that ``cell.toml`` names (not opened yet).

    ``gp`` replaces the ``gphoto2`` module (tests pass a stand-in).
    """
    if cell.camera == "sim":
        return _sim().SimCamera(cell.sim_camera, cell=cell, workspace=workspace)
    if cell.camera == "gphoto2":
        return Gphoto2Camera(cell.gphoto2, gp=gp)
    raise ValueError(f"unknown camera backend {cell.camera!r}")  # Cell validation prevents this


def check_scene(cell: Cell, part: Part) -> None:
    """Before a run starts: ConfigError (one line) when the cell's camera cannot shoot ``part`` at all,
    e.g. the sim's mesh scene without the part's mesh (:func:`imgpipe.camera.sim.check_scene`).
    A real camera has nothing to check here."""
    if cell.camera == "sim":
        _sim().check_scene(cell, part)
