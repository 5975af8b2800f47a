"""Geometry that the planner, the twin and the cell all need: the camera's optics, the part's mesh, the cell's light.

- :mod:`imgpipe.geometry.camera`: :class:`CameraModel` (pinhole, footprint, depth of field; no numpy);
- :mod:`imgpipe.geometry.mesh`: :func:`load_mesh`, :func:`check_mesh`, :class:`MeshError` (load, validate
  and repair a CAD mesh in mm; trimesh), in the units of :mod:`imgpipe.geometry.units`;
- :mod:`imgpipe.geometry.light`: :func:`view_light`, :func:`camera_in_base` (NumPy, SciPy).

Light modules: importing them loads neither the planner nor the renderer (OpenCV, OpenGL). Names are
handed on lazily, so ``imgpipe.geometry.camera`` loads no trimesh.
"""

from imgpipe._lazy import attach

__getattr__, __dir__ = attach(__name__, {
    "imgpipe.geometry.camera": ("CameraModel",),
    "imgpipe.geometry.light": ("camera_in_base", "view_light"),
    "imgpipe.geometry.mesh": ("LoadedMesh", "MeshError", "check_mesh", "load_mesh", "plausible_size"),
    "imgpipe.geometry.units": ("UNITS",),
})

__all__ = ["CameraModel", "camera_in_base", "view_light", "LoadedMesh", "MeshError", "check_mesh", "load_mesh",
           "plausible_size", "UNITS"]
