"""The whole plan's time bound (``imgpipe plan --time-limit``, issue 29 item 2).

One :class:`Budget` per plan, handed to every stage (sampling, candidate visibility, selection and its
exact solve, verification, reachability, ordering). A stage that only improves a plan it already has
(more lattice sizes, the exact solves, the neighbourhood search, the GTSP of the IK branches) stops
when its share of the bound is spent and keeps the best plan so far; the stages a plan cannot do
without (candidates, a first greedy cover, the verification, the reach check) always run, in their
cheapest form once the bound is hit. Each stage cut short is recorded, and the plan says so.

Without a limit (``limit_s=None``) nothing is ever cut and plans are deterministic byte for byte; a
limit that binds makes the plan depend on the machine's speed (as HiGHS's own time limit did).
"""

from __future__ import annotations

import math
import time
from typing import Callable

__all__ = ["Budget", "SELECT_SHARE", "ORDER_SHARE"]

#: The selection's improvements (lattice sizes, exact solves, the search) end by this share of the
#: bound: the verification, reach check and ordering that follow need the rest.
SELECT_SHARE = 0.6
#: The ordering's improvements (the GTSP over IK branches and rolls, 2-opt) end by this share.
ORDER_SHARE = 0.9


class Budget:
    """A time bound on one plan, s (``limit_s``; None: unbounded), from its creation.

    ``clock``: monotonic seconds (tests pass a fake one).
    """

    def __init__(self, limit_s: float | None = None, *, clock: Callable[[], float] = time.monotonic):
        if limit_s is not None and not (math.isfinite(limit_s) and limit_s > 0):
            raise ValueError(f"time limit {limit_s!r} s: expected a positive finite number or None")
        self.limit_s = limit_s
        self.clock = clock
        self.t0 = clock()
        #: The stages cut short, in order: {"stage", "what", "at_s"}.
        self.cut: list[dict] = []

    @property
    def bounded(self) -> bool:
        return self.limit_s is not None

    def elapsed(self) -> float:
        return self.clock() - self.t0

    def left(self, share: float = 1.0) -> float:
        """Seconds left until ``share`` of the bound (inf when unbounded; never below 0)."""
        if self.limit_s is None:
            return math.inf
        return max(0.0, share * self.limit_s - self.elapsed())

    def over(self, share: float = 1.0) -> bool:
        """``share`` of the bound is spent (never when unbounded)."""
        return self.limit_s is not None and self.elapsed() >= share * self.limit_s

    def solver_limit(self, cap_s: float, share: float = SELECT_SHARE) -> float:
        """A HiGHS time limit: ``cap_s`` (its own safety limit), at most what is left of ``share`` of the bound
        (at least 1 ms: HiGHS refuses 0)."""
        return max(1e-3, min(float(cap_s), self.left(share)))

    def cut_short(self, stage: str, what: str) -> None:
        """Record that ``stage`` (a progress stage name) stopped early: ``what`` it left out (once per stage and text)."""
        if not any(c["stage"] == stage and c["what"] == what for c in self.cut):
            self.cut.append({"stage": stage, "what": what, "at_s": round(self.elapsed(), 3)})

    def stop(self, stage: str, what: str, share: float = SELECT_SHARE) -> bool:
        """True (and ``stage`` recorded as cut short) when ``share`` of the bound is spent: the caller skips ``what``."""
        if self.over(share):
            self.cut_short(stage, what)
            return True
        return False

    def report(self) -> dict | None:
        """The plan's record of the bound: None when nothing was cut short (so plans within it are unchanged)."""
        if not self.cut:
            return None
        return {"limit_s": self.limit_s, "cut_short": [{"stage": c["stage"], "what": c["what"]} for c in self.cut]}


#: The unbounded budget (a default argument: it never cuts, so sharing it is harmless).
UNBOUNDED = Budget(None)
