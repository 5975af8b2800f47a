"""The camera protocol: the verbs every backend implements.

Backends: :mod:`imgpipe.camera.sim` (synthetic shots) and
:mod:`imgpipe.camera.gphoto2` (a real body over libgphoto2). The capture
runner and the daemon only use these verbs.

Poses are UR-style ``[x, y, z, rx, ry, rz]``: m and axis-angle rad, in the
robot base frame.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Optional, Protocol, Sequence, runtime_checkable

from imgpipe.config import CameraSettings

__all__ = ["CameraError", "ShotView", "ShotFile", "Shot", "Camera"]


class CameraError(RuntimeError):
    """A camera fault. ``code`` is a short machine word (busy, usb, claim, permission,
    timeout, focus, settings, mode, io, not_found); the message says what to do."""

    def __init__(self, code: str, message: str):
        super().__init__(message)
        self.code = code


@dataclass(frozen=True)
class ShotView:
    """What the robot is doing at the moment of the shot (the sim camera renders from it)."""

    part: int
    region: int
    nominal_tcp: Optional[Sequence[float]] = None
    actual_tcp: Optional[Sequence[float]] = None


@dataclass(frozen=True)
class ShotFile:
    path: Path
    sha256: str
    size: int


@dataclass
class Shot:
    """One exposure: its files (JPEG first; RAW beside it with RAW+JPEG), the
    settings read back before it, the EXIF exposure actually used, and how
    many retries it took."""

    files: list[ShotFile]
    settings: dict[str, str] = field(default_factory=dict)
    exif: dict[str, str] = field(default_factory=dict)
    retries: int = 0

    @property
    def primary(self) -> ShotFile:
        return self.files[0]


@runtime_checkable
class Camera(Protocol):
    #: "sim" or "gphoto2"; announced on every run.
    backend: str

    def open(self) -> None: ...

    def close(self) -> None: ...

    def describe(self) -> str:
        """One line: backend, model, port/serial."""
        ...

    def apply_settings(self, settings: CameraSettings) -> dict[str, str]:
        """Set exposure, read every value back; raise CameraError('settings'|'mode') if one did not take."""
        ...

    def read_settings(self) -> dict[str, str]: ...

    def capture(self, dest_dir: Path, stem: str, *, view: Optional[ShotView] = None) -> Shot:
        """Expose, download atomically to ``dest_dir/<stem>.<ext>``, return the files and their hashes."""
        ...
