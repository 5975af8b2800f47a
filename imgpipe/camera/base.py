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
from imgpipe.errors import ImgpipeError

__all__ = ["CameraError", "ShotView", "ShotFile", "Shot", "Camera"]


class CameraError(ImgpipeError, RuntimeError):
    """A camera fault. ``code`` is a short machine word (busy, usb, claim, permission,
    timeout, focus, settings, mode, io, not_found); the message says what to do."""

    def __init__(self, code: str, message: str):
        super().__init__(message)
        self.code = code


@dataclass(frozen=True)
class ShotView:
    """What the robot is doing at the moment of the shot (the sim camera renders from it).

    ``run`` and ``attempt`` name the visit (the run's name; 1 = first shot of the region, a
    re-shoot counts on); ``specimen`` names the physical part in the cell (None: the run's
    own, as each capture run is a new part). The sim camera seeds a visit's noise and light,
    and a specimen's individual surface, by them; None for all three (a caller outside a
    run) keeps the seeds of the camera alone. A real camera ignores them.
    """

    part: int
    region: int
    nominal_tcp: Optional[Sequence[float]] = None
    actual_tcp: Optional[Sequence[float]] = None
    run: Optional[str] = None
    attempt: Optional[int] = None
    specimen: Optional[str] = None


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
