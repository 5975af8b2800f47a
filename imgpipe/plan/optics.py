"""The camera model's old home: :mod:`imgpipe.geometry.camera` (re-exported for code that imports it from here)."""

from imgpipe.geometry.camera import CameraModel

__all__ = ["CameraModel"]
