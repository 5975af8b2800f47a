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
    n_rejected: int = 0
