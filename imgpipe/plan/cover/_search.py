"""Stage 5 of the cover method: the neighbourhood search (windows of a plan re-solved exactly), and the row
sources (coverage rows computed on first use) it and the exact solve share."""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp
from scipy.spatial import cKDTree

from imgpipe.plan.budget import UNBOUNDED
from imgpipe.plan.sample import greedy_independent
from imgpipe.plan.select import select_window


def _lns(rows, P, D, sets, camera, params, budget=UNBOUNDED, radius=None, passes=1):
    """Neighbourhood search with exact sub-problems: fix the views outside a window, re-solve the window.

    Windows are centred on an even spread of the plan's views (dart throwing over their aim points at
    ``lns_radius`` x R, in index order: deterministic); the free views are the plan's views aimed
    within that radius, the candidates every pool view aimed within it + R/2. The sub-problem
    (:func:`select_window`) covers what the fixed views leave uncovered so that every sample set
    in ``sets`` ((row source, need) pairs) keeps ``min(need, covered now)`` covered, with fewer
    views than the window holds; it stops when ``budget`` is spent. ``radius`` (x R; default
    ``params.lns_radius``); ``passes``: more passes while the last one dropped a view, each over windows
    centred anew (odd passes: the dart throwing in reverse index order, so the windows straddle the last
    pass's). Returns (rows, views dropped, windows solved).
    """
    R = camera.usable_radius_mm
    rows = np.asarray(rows, np.int64)
    aim = P + camera.focus_mm * D
    cnt = [np.asarray(src.rows(rows).sum(axis=0)).ravel().astype(np.int64) for src, _, _ in sets]
    needs = [min(n, float(w[c > 0].sum())) for (_, n, w), c in zip(sets, cnt)]
    W = (params.lns_radius if radius is None else radius) * R
    pool_tree = cKDTree(aim)
    dropped, solved = 0, 0
    for p in range(passes):
        if p and not dropped_pass:
            break
        order = rows if p % 2 == 0 else rows[::-1]
        centres = aim[order][greedy_independent(aim[order], W)]
        rows, cnt, dropped_pass, n = _pass(rows, centres[: params.lns_windows], aim, pool_tree, sets, cnt, needs, W, R, params, budget)
        dropped, solved = dropped + dropped_pass, solved + n
    return rows, dropped, solved


def _pass(rows, centres, aim, pool_tree, sets, cnt, needs, W, R, params, budget):
    """One pass of :func:`_lns` over windows at ``centres``: (rows, counts, views dropped, windows solved)."""
    dropped, solved = 0, 0
    for c in centres:
        if budget.stop("exact selection", "neighbourhood search windows"):
            break
        free = rows[np.linalg.norm(aim[rows] - c, axis=1) <= W]
        if len(free) < 2:
            continue
        cand = np.union1d(np.asarray(sorted(pool_tree.query_ball_point(c, W + 0.5 * R)), np.int64), free)
        fixed, blocks, groups, wts, loc = [], [], [], [], []
        for g, ((src, _, w), cn) in enumerate(zip(sets, cnt)):
            fx = cn - np.asarray(src.rows(free).sum(axis=0)).ravel().astype(np.int64)
            open_ = np.flatnonzero(fx == 0)
            k = src.rows(cand)[:, open_].tocsc()
            live = np.flatnonzero(np.diff(k.indptr) > 0)
            fixed.append(fx)
            blocks.append(k[:, live])
            groups.append(np.full(len(live), g))
            wts.append(w[open_[live]])
            loc.append(needs[g] - float(w[fx > 0].sum()))
        sub = sp.hstack(blocks).tocsr()
        group = np.concatenate(groups)
        got = select_window(sub, group, np.concatenate(wts), np.array(loc, float), upper=len(free) - 1,
                            node_limit=params.node_limit, time_limit_s=budget.solver_limit(params.time_limit_s), lp_first=True,
                            keep=np.searchsorted(cand, free))
        budget.stop("exact selection", "HiGHS stopped at the time bound")
        solved += 1
        if got is None or len(got) >= len(free):
            continue
        new = cand[got]
        rows = np.sort(np.r_[np.setdiff1d(rows, free), new])
        cnt = [fx + np.asarray(src.rows(new).sum(axis=0)).ravel().astype(np.int64) for (src, _, _), fx in zip(sets, fixed)]
        dropped += len(free) - len(new)
    return rows, cnt, dropped, solved


class _Cat:
    """Two row sources side by side (their columns concatenated): two sample sets pooled in one constraint."""

    def __init__(self, a, b):
        self.a, self.b, self.n = a, b, a.n + b.n

    def rows(self, rows: np.ndarray) -> sp.csr_matrix:
        return sp.hstack([self.a.rows(rows), self.b.rows(rows)]).tocsr()


class _Rows:
    """Rows of a matrix held in memory, with :class:`_RowCache`'s interface."""

    def __init__(self, fn, n: int):
        self.fn, self.n = fn, n

    def rows(self, rows: np.ndarray) -> sp.csr_matrix:
        return self.fn(np.asarray(rows, np.int64))


class _RowCache:
    """Coverage rows of pool views on one sample set, computed on first use (``fn(rows)`` -> csr)."""

    def __init__(self, fn, n: int):
        self.fn, self.n = fn, n
        # Per pool row: the part holding its coverage row (-1: not computed yet) and its index there.
        self.part = np.zeros(0, np.int64)
        self.at = np.zeros(0, np.int64)
        self.parts: list[sp.csr_matrix] = []

    def rows(self, rows: np.ndarray) -> sp.csr_matrix:
        rows = np.asarray(rows, np.int64)
        if not len(rows):
            return sp.csr_matrix((0, self.n), dtype=bool)
        if rows.max() >= len(self.part):
            grow = int(rows.max()) + 1 - len(self.part)
            self.part = np.r_[self.part, np.full(grow, -1, np.int64)]
            self.at = np.r_[self.at, np.zeros(grow, np.int64)]
        new = np.unique(rows[self.part[rows] < 0])
        if len(new):
            self.parts.append(self.fn(new).tocsr())
            self.part[new] = len(self.parts) - 1
            self.at[new] = np.arange(len(new))
        # Gather by part: one fancy index per part, then back to the order asked.
        part, at = self.part[rows], self.at[rows]
        out, pos = [], []
        for b in np.unique(part):
            k = np.flatnonzero(part == b)
            out.append(self.parts[b][at[k]])
            pos.append(k)
        if len(out) == 1:
            return out[0]
        m = sp.vstack(out).tocsr()
        inv = np.empty(len(rows), np.int64)
        inv[np.concatenate(pos)] = np.arange(len(rows))
        return m[inv]

    def hit(self, rows: np.ndarray) -> np.ndarray:
        m = self.rows(rows)
        h = np.zeros(self.n, bool)
        h[m.indices] = True
        return h
