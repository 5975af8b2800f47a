"""Views the planner may not use again: the views a rehearsal on the twin predicted to fail.

Candidates are regenerated on every plan (and move when anything else changes), so a failed view is
banned by its geometry, not its index: a candidate is banned when its optical axis is within
``angle_deg`` of a banned view's and its aim point (camera centre + standoff x axis) within
``dist_mm`` of the banned view's aim point. All in the mesh frame, mm.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Sequence

import numpy as np

__all__ = ["BannedViews", "BAN_ANGLE_DEG", "BAN_DIST_MM"]

#: Default ban radius: optical axes within this angle, deg ...
BAN_ANGLE_DEG = 5.0
#: ... and aim points within this distance, mm (a small share of a view's footprint radius).
BAN_DIST_MM = 10.0


@dataclass(frozen=True)
class BannedView:
    """One banned view: camera centre (mm), unit optical axis, standoff (mm), all in the mesh frame,
    and why it was banned (free text, for the report)."""

    position_mm: tuple[float, float, float]
    direction: tuple[float, float, float]
    standoff_mm: float
    reason: str = ""

    @property
    def aim_mm(self) -> np.ndarray:
        return np.asarray(self.position_mm, float) + self.standoff_mm * np.asarray(self.direction, float)

    def to_dict(self) -> dict[str, Any]:
        return {"position_mm": [round(v, 3) for v in self.position_mm], "direction": [round(v, 6) for v in self.direction],
                "standoff_mm": round(self.standoff_mm, 3), "aim_mm": [round(float(v), 3) for v in self.aim_mm],
                "reason": self.reason}


@dataclass(frozen=True)
class BannedViews:
    """A set of banned views and the ban's radius (``angle_deg``, deg; ``dist_mm``, mm)."""

    views: tuple[BannedView, ...] = ()
    angle_deg: float = BAN_ANGLE_DEG
    dist_mm: float = BAN_DIST_MM

    def __post_init__(self):
        if not (math.isfinite(self.angle_deg) and 0 <= self.angle_deg < 180):
            raise ValueError(f"ban angle_deg {self.angle_deg!r}: expected a finite angle in [0, 180) deg")
        if not (math.isfinite(self.dist_mm) and self.dist_mm >= 0):
            raise ValueError(f"ban dist_mm {self.dist_mm!r}: expected a finite distance >= 0 mm")

    def __len__(self) -> int:
        return len(self.views)

    def add(self, positions_mm: Sequence, directions: Sequence, standoff_mm: float, reasons: Sequence[str] = ()) -> "BannedViews":
        """These views banned too (camera centres (n, 3) mm, optical axes (n, 3), standoff mm): a new set."""
        p = np.asarray(positions_mm, float).reshape(-1, 3)
        d = np.asarray(directions, float).reshape(-1, 3)
        d = d / np.linalg.norm(d, axis=1, keepdims=True)
        why = list(reasons) + [""] * (len(p) - len(reasons))
        new = tuple(BannedView(tuple(float(x) for x in p[i]), tuple(float(x) for x in d[i]), float(standoff_mm), why[i])
                    for i in range(len(p)))
        return BannedViews(self.views + new, self.angle_deg, self.dist_mm)

    def mask(self, positions_mm: np.ndarray, directions: np.ndarray) -> np.ndarray:
        """(n,) bool: True where the candidate (camera centre mm, optical axis) is banned."""
        p = np.asarray(positions_mm, float).reshape(-1, 3)
        out = np.zeros(len(p), bool)
        if not self.views or not len(p):
            return out
        d = np.asarray(directions, float).reshape(-1, 3)
        d = d / np.linalg.norm(d, axis=1, keepdims=True)
        cos_min = math.cos(math.radians(self.angle_deg))
        for b in self.views:
            bd = np.asarray(b.direction, float)
            # The candidate's aim at the banned view's standoff: every view of a plan shares the camera's focus distance.
            aim = p + b.standoff_mm * d
            out |= (d @ bd >= cos_min - 1e-12) & (np.linalg.norm(aim - b.aim_mm, axis=1) <= self.dist_mm + 1e-9)
        return out

    def to_dict(self) -> dict[str, Any]:
        return {"angle_deg": self.angle_deg, "dist_mm": self.dist_mm, "views": [b.to_dict() for b in self.views]}
