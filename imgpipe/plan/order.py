"""Visiting order of the views: open-path TSP (nearest neighbour + 2-opt, numpy).

Costs are joint-move times (UR moveJ: the trapezoidal profile on the largest
joint travel that the sim robot moves by, :func:`imgpipe.robot.kinematics.trapezoid_time`,
at the cell's ``[motion]`` speed and acceleration) when joint solutions are known, else
Cartesian camera travel times (straight moves at a tool speed). Straight moves are *not* checked for
collision here.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from imgpipe.robot.kinematics import trapezoid_time

__all__ = ["OrderResult", "trapezoid_time", "cost_matrix", "nearest_neighbour", "two_opt", "path_cost",
           "order_views", "choose_branches", "route_stats", "order_branches"]


def cost_matrix(x: np.ndarray, metric: str) -> np.ndarray:
    """Pairwise distances between rows: ``euclid`` (mm) or ``joint`` (max |dq|, rad)."""
    diff = x[:, None, :] - x[None, :, :]
    if metric == "joint":
        return np.abs(diff).max(axis=2)
    return np.sqrt((diff**2).sum(axis=2))


def path_cost(c: np.ndarray, order: np.ndarray) -> float:
    return float(c[order[:-1], order[1:]].sum()) if len(order) > 1 else 0.0


def nearest_neighbour(c: np.ndarray, start: int = 0) -> np.ndarray:
    n = len(c)
    seen = np.zeros(n, bool)
    out = [start]
    seen[start] = True
    for _ in range(n - 1):
        row = np.where(seen, np.inf, c[out[-1]])
        nxt = int(np.argmin(row))
        out.append(nxt)
        seen[nxt] = True
    return np.asarray(out, dtype=np.int64)


#: Most gains two_opt evaluates at once (block rows x n; memory ~ 5 x 8 bytes each).
_GAIN_BLOCK = 1_000_000


def _gains(c: np.ndarray, p: np.ndarray, rows: np.ndarray, j0: int, closed: bool) -> np.ndarray:
    """(len(rows), n - j0): the change of cost when p[i+1..j] is reversed, i in ``rows``, j >= j0
    (inf where j < i + 2)."""
    n = len(p)
    a, b = p[rows][:, None], p[rows + 1][:, None]
    cols = np.arange(j0, n)
    cj, nx = p[cols][None, :], p[(cols + 1) % n][None, :]
    # Reversing p[i+1..j] swaps edges (a, b), (cj, nx) for (a, cj), (b, nx). The sums keep
    # each mode's historical grouping: rounding breaks ties, and plans stay byte-identical.
    if closed:
        gain = c[a, cj] + c[b, nx] - c[a, b] - c[cj, nx]
    else:
        t_old, t_new = c[cj, nx], c[b, nx]
        t_old[:, -1] = t_new[:, -1] = 0.0  # the open path's last node has no edge onward
        gain = (c[a, cj] + t_new) - (c[a, b] + t_old)
    gain[cols[None, :] < rows[:, None] + 2] = np.inf
    return gain


def two_opt(c: np.ndarray, order: np.ndarray, *, closed: bool = False, max_passes: int = 50) -> np.ndarray:
    """Improve a path by segment reversals (``order[0]`` stays first) until no reversal helps.

    ``c``: (n, n) move costs between the nodes. ``closed``: the tour returns to ``order[0]``
    (its last edge counts); else an open path (it ends at whichever node comes last).
    Each pass visits i = 0, 1, ... and reverses p[i+1..j] for the best j (ties: the lowest)
    when that gains; deterministic.
    """
    p = order.copy()
    n = len(p)
    if n < 4:
        return p
    cap = max(1, _GAIN_BLOCK // n)
    for _ in range(max_passes):
        improved = False
        i, block = 0, 1
        while i < n - 2:
            # The gains of a block of rows at once, scanned row by row as above. A reversal of
            # p[ii+1..jj] changes the rows ii+1..jj only: those are recomputed, the later ones kept.
            rows = np.arange(i, min(n - 2, i + block))
            j0 = i + 2
            gain = _gains(c, p, rows, j0, closed)
            best = gain.min(axis=1)
            r, hits = 0, 0
            while r < len(rows):
                hit = np.flatnonzero(best[r:] < -1e-9)
                if len(hit) == 0:
                    break
                r += int(hit[0])
                ii, jj = i + r, j0 + int(gain[r].argmin())  # ties: the lowest j
                p[ii + 1 : jj + 1] = p[ii + 1 : jj + 1][::-1].copy()
                improved, hits = True, hits + 1
                lo, hi = r + 1, min(len(rows), jj - i + 1)
                if lo < hi:
                    gain[lo:hi] = _gains(c, p, rows[lo:hi], j0, closed)
                    best[lo:hi] = gain[lo:hi].min(axis=1)
                r += 1
            i = int(rows[-1]) + 1
            block = min(cap, 2 * block) if hits == 0 else max(1, block // 2)
        if not improved:
            break
    return p


@dataclass
class OrderResult:
    order: np.ndarray  # indices into the views, visiting order
    metric: str  # "joint" or "cartesian"
    tsp_path: float  # rad (joint, sum of max |dq|) or mm (cartesian)
    tsp_cycle_s: float
    zsort_path: float
    zsort_cycle_s: float
    used: str = "tsp"  # which order ``order`` is: "tsp", "zsort" or "gtsp" (branches and rolls chosen with the order)
    #: The cycle, s, visiting the views in the plan's own order (view index): the time the order saves is the difference.
    unordered_cycle_s: float = float("nan")
    #: With joint states: moves, wrist flips and cycle time of the route home -> views -> home,
    #: ``gtsp`` (chosen) and ``before`` (fixed branches, open-path TSP, as before issue 15 item 4).
    route: dict | None = None

    def to_dict(self) -> dict:
        unit = "rad" if self.metric == "joint" else "mm"
        d = {
            "metric": self.metric,
            "used": self.used,
            f"tsp_path_{unit}": round(self.tsp_path, 4),
            "tsp_cycle_s": round(self.tsp_cycle_s, 2),
            f"zsort_path_{unit}": round(self.zsort_path, 4),
            "zsort_cycle_s": round(self.zsort_cycle_s, 2),
        }
        if self.unordered_cycle_s == self.unordered_cycle_s:
            d["unordered_cycle_s"] = round(self.unordered_cycle_s, 2)
        if self.route is not None:
            d["route"] = self.route
        return d


def order_views(
    positions_mm: np.ndarray,
    joints: np.ndarray | None = None,
    *,
    speed: float | None = None,
    accel: float | None = None,
    dwell_s: float = 1.5,
) -> OrderResult:
    """Order views to minimise travel; compare with sorting by z.

    Parameters
    ----------
    positions_mm : (n, 3) camera centres (any common frame), mm.
    joints : (n, 6) joint solutions, rad; given, the cost is moveJ time.
    speed, accel : joint rad/s, rad/s^2 (default 0.25, 0.5: the cell's
        conservative [motion] defaults) or tool mm/s, mm/s^2 (default 250, 500).
    dwell_s : settle + exposure + download per view, s.
    """
    n = len(positions_mm)
    metric = "joint" if joints is not None else "cartesian"
    x = joints if joints is not None else positions_mm
    if speed is None:
        speed = 0.25 if metric == "joint" else 250.0
    if accel is None:
        accel = 0.5 if metric == "joint" else 500.0
    zs = np.lexsort((np.arange(n), positions_mm[:, 2])) if n else np.zeros(0, np.int64)
    if n == 0:
        return OrderResult(zs, metric, 0.0, 0.0, 0.0, 0.0)
    d = cost_matrix(np.asarray(x, float), "joint" if metric == "joint" else "euclid")
    t = trapezoid_time(d, speed, accel)
    best = two_opt(t, nearest_neighbour(t, int(zs[0])))
    # Also try 2-opt from the z-sort; keep the faster.
    alt = two_opt(t, zs)
    if path_cost(t, alt) < path_cost(t, best):
        best = alt

    def cycle(o):
        return path_cost(t, o) + dwell_s * n

    return OrderResult(best, metric, path_cost(d, best), cycle(best), path_cost(d, zs), cycle(zs),
                       unordered_cycle_s=cycle(np.arange(n)))


def _move_t(qa: np.ndarray, qb: np.ndarray, speed: float, accel: float) -> np.ndarray:
    """moveJ times between every state of qa (a, 6) and of qb (b, 6): (a, b) s."""
    return trapezoid_time(np.abs(qa[:, None, :] - qb[None, :, :]).max(axis=2), speed, accel)


def choose_branches(states: list[np.ndarray], order: np.ndarray, home: np.ndarray, speed: float, accel: float):
    """The state of every view that minimises the tour home -> views in ``order`` -> home (exact: DP over the tour).

    ``states[i]``: (k_i, 6) joint states of view i, rad. Returns (state index per view, tour move time s).
    """
    h = np.asarray(home, float)[None]
    cost = _move_t(h, states[order[0]], speed, accel)[0]
    back = []
    for a, b in zip(order[:-1], order[1:]):
        t = cost[:, None] + _move_t(states[a], states[b], speed, accel)
        arg = t.argmin(axis=0)  # ties: the lowest state index
        back.append(arg)
        cost = t[arg, np.arange(t.shape[1])]
    tot = cost + _move_t(states[order[-1]], h, speed, accel)[:, 0]
    s = int(tot.argmin())
    pick = np.zeros(len(states), np.int64)
    pick[order[-1]] = s
    for v, arg in zip(order[-2::-1], back[::-1]):
        s = int(arg[s])
        pick[v] = s
    return pick, float(tot.min())


def route_stats(q: np.ndarray, home: np.ndarray, speed: float, accel: float, dwell_s: float) -> dict:
    """Moves, wrist flips and cycle time of the route home -> q[0] -> ... -> q[-1] -> home.

    A wrist flip is a move across the wrist singularity: joint 5 (wrist 2) changes sign.
    """
    h = np.asarray(home, float)[None]
    r = np.vstack([h, np.asarray(q, float).reshape(-1, 6), h])
    d = np.abs(np.diff(r, axis=0)).max(axis=1)
    t = trapezoid_time(d, speed, accel)
    flips = int((np.sign(r[:-1, 4]) * np.sign(r[1:, 4]) < 0).sum())
    return {"moves": len(d), "wrist_flips": flips, "path_rad": round(float(d.sum()), 4),
            "cycle_s": round(float(t.sum() + dwell_s * (len(r) - 2)), 2)}


def order_branches(
    states: list[np.ndarray],
    home: np.ndarray,
    init: np.ndarray,
    *,
    speed: float = 0.25,
    accel: float = 0.5,
    rounds: int = 6,
) -> tuple[np.ndarray, np.ndarray, float]:
    """A generalized TSP over the views' IK branches and rolls: the tour home -> views -> home and one
    joint state per view, minimising moveJ time.

    Alternates the exact state choice for the current order (:func:`choose_branches`) with 2-opt of
    the order on the chosen states, from ``init``, while the tour gets faster. Deterministic.
    Returns (order, state index per view, tour move time s).
    """
    n = len(states)
    order = np.asarray(init, np.int64)
    pick, best = choose_branches(states, order, home, speed, accel)
    for _ in range(rounds):
        q = np.vstack([np.asarray(home, float)[None]] + [states[i][pick[i]][None] for i in range(n)])
        c = trapezoid_time(cost_matrix(q, "joint"), speed, accel)
        tour = two_opt(c, np.r_[0, order + 1], closed=True)
        o2 = tour[1:] - 1
        p2, t2 = choose_branches(states, o2, home, speed, accel)
        if t2 >= best - 1e-9:
            break
        order, pick, best = o2, p2, t2
    return order, pick, best
