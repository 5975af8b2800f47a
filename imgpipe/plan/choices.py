"""The view planner's named choices: its methods and the mesh file units.

Kept apart from :mod:`imgpipe.plan.planner` (which imports trimesh and scipy,
most of a plan's start-up) so that the command line can build its options, help and
shell completion from them without loading the planner. Standard library only.
"""

from __future__ import annotations

from enum import Enum

__all__ = ["Method", "Units", "METHODS", "UNITS"]


class Method(str, Enum):
    """How views are chosen: ``cover`` (lattices + exact set cover, the default) or ``thesis`` (the K-means baseline)."""

    cover = "cover"
    thesis = "thesis"


class Units(str, Enum):
    """The length unit of a mesh file."""

    mm = "mm"
    cm = "cm"
    m = "m"
    um = "um"
    inch = "in"


METHODS = tuple(m.value for m in Method)

#: Length of one unit in mm.
UNITS = {"mm": 1.0, "cm": 10.0, "m": 1000.0, "um": 0.001, "in": 25.4}
