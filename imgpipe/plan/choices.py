"""The view planner's named choices: its methods and the mesh file units.

Kept apart from :mod:`imgpipe.plan.planner` (which imports trimesh and scipy,
most of a plan's start-up) so that the command line can build its options, help and
shell completion from them without loading the planner. Standard library only
(:data:`UNITS`, the length of each unit, is :mod:`imgpipe.geometry.units`'s).
"""

from __future__ import annotations

from enum import Enum

from imgpipe.geometry.units import UNITS

__all__ = ["Method", "Units", "METHODS", "UNITS", "TIME_LIMIT_S"]

#: The default bound on a whole plan, s: ``imgpipe plan --time-limit`` and the workbench's plan job
#: (:mod:`imgpipe.plan.budget`). Well above every evidence mesh's plan (the slowest, the 3e6 mm^2 cube,
#: 76 s on the shared 2-core machine under load), so that by default no bound binds and plans stay
#: deterministic.
TIME_LIMIT_S = 300.0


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
