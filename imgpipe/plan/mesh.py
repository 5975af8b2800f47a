"""The mesh loader's old home: :mod:`imgpipe.geometry.mesh` (re-exported for code that imports it from here)."""

from imgpipe.geometry.mesh import UNITS, LoadedMesh, MeshError, check_mesh, load_mesh, plausible_size

__all__ = ["MeshError", "LoadedMesh", "load_mesh", "check_mesh", "UNITS", "plausible_size"]
