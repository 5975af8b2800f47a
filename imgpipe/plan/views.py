"""A set of planned views: the one type every planning method returns."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["ViewSet"]


@dataclass
class ViewSet:
    """Views in the mesh frame: camera centres (m, 3) mm, unit optical axes (m, 3), patch id per view."""

    positions: np.ndarray
    directions: np.ndarray
    patch: np.ndarray
    n_candidates: int = 0
    #: Candidates refused by the scene (below the table, in a fixture) / by the robot cell (unreachable).
    n_rejected: int = 0
    n_unreachable: int = 0
    #: Candidates refused as thin-edge views (too little surface in the footprint to register, ``min_support_share``).
    n_thin: int = 0
    #: How the views were chosen (``greedy``, ``ilp (optimal)``, ``ilp (time limit)``, ...).
    selection: str = ""
    #: LP relaxation of the covering problem on the candidate pool (views); NaN when not solved.
    lp_bound: float = float("nan")
    #: LP relaxation of what the plan is held to: the planning and edge-band samples pooled at the
    #: target and the dense check samples at target + margin, at once (views); NaN when not solved.
    lp_bound_checked: float = float("nan")
    #: (samples,) bool: some candidate view covers the sample (None when not known).
    seen: np.ndarray | None = None
    #: The candidate pool the views were chosen from, after the scene's and the cell's refusals:
    #: camera centres (n, 3) mm and unit optical axes (n, 3), mesh frame (None when not kept).
    #: What no view of it sees is not inspectable from this pose.
    pool_positions: np.ndarray | None = None
    pool_directions: np.ndarray | None = None
