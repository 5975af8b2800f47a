"""Geometry that the planner, the twin and the cell all need: frames, poses, the cell's light.

Light modules only (NumPy, SciPy): importing them loads neither the planner (trimesh) nor the
renderer (OpenCV, OpenGL). :mod:`imgpipe.geometry.light`: :func:`view_light`, :func:`camera_in_base`.
"""

from imgpipe.geometry.light import camera_in_base, view_light

__all__ = ["camera_in_base", "view_light"]
