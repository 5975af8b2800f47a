"""Exact view selection: weighted partial set cover as an ILP, solved by HiGHS (scipy.optimize.milp).

Given a candidate x sample coverage matrix, choose the fewest candidates
whose covered samples carry at least ``need`` of the sample weight
(weights are surface areas, mm^2, so coverage is an area fraction):

    min  sum_v x_v
    s.t. y_s <= sum_{v covers s} x_v       for every sample s
         sum_s w_s y_s >= need
         x_v in {0, 1},  0 <= y_s <= 1

``y`` may stay continuous: for integer ``x`` the optimum puts every y_s at 0
or 1 anyway. Samples seen by exactly the same candidates are merged first
(their weights add), which shrinks the problem several times on dense
samples. The LP relaxation of the same model is the ``lp_bound``.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
from scipy.optimize import Bounds, LinearConstraint, linprog, milp

__all__ = ["Selection", "merge_samples", "lp_bound", "lp_bound_groups", "lp_groups", "select_ilp", "select_window"]


@dataclass(frozen=True)
class Selection:
    """An ILP outcome: chosen rows (None: not attempted), status, whether optimality was proven, the LP bound."""

    rows: np.ndarray | None
    status: str
    optimal: bool
    lp_bound: float


def merge_samples(cov: sp.csr_matrix, weights: np.ndarray) -> tuple[sp.csr_matrix, np.ndarray]:
    """Merge samples (columns) covered by the same candidate set; drop uncovered ones.

    Returns the (candidates x groups) matrix and the summed weight per group.
    """
    ct = sp.csc_matrix(cov, dtype=bool)
    ct.sum_duplicates()
    ct.sort_indices()
    n = ct.shape[1]
    lens = np.diff(ct.indptr)
    live = np.flatnonzero(lens > 0)
    if len(live) == 0:
        return sp.csr_matrix((cov.shape[0], 0), dtype=bool), np.zeros(0)
    # Hash each column's sorted row list (two independent polynomial hashes: collisions are then negligible,
    # and a collision only merges two samples, which keeps the model valid but a little coarser).
    idx = ct.indices.astype(np.uint64)
    col = np.repeat(np.arange(n), lens)
    h1 = np.zeros(n, np.uint64)
    h2 = np.zeros(n, np.uint64)
    with np.errstate(over="ignore"):
        pos = (np.arange(len(idx)) - np.repeat(ct.indptr[:-1], lens)).astype(np.uint64)
        np.add.at(h1, col, (idx + np.uint64(1)) * (pos * np.uint64(0x9E3779B97F4A7C15) + np.uint64(0xBF58476D1CE4E5B9)))
        np.add.at(h2, col, (idx * np.uint64(0x94D049BB133111EB) + np.uint64(7)) ^ (pos + np.uint64(0x2545F4914F6CDD1D)))
    key = np.stack([h1[live], h2[live], lens[live].astype(np.uint64)], axis=1)
    _, first, inv = np.unique(key, axis=0, return_index=True, return_inverse=True)
    inv = inv.ravel()
    # Groups in order of their first sample: deterministic and independent of the hash values.
    order = np.argsort(first, kind="stable")
    rank = np.empty_like(order)
    rank[order] = np.arange(len(order))
    g = rank[inv]
    w = np.bincount(g, weights=np.asarray(weights, float)[live], minlength=len(order))
    reps = live[first[order]]
    return sp.csr_matrix(ct[:, reps]), w


def _model(cov: sp.csr_matrix, w: np.ndarray, need: float):
    m, u = cov.shape
    a = sp.csr_matrix(cov.T, dtype=float)  # groups x candidates
    # Rows 0..u-1: y_s - sum x_v <= 0; row u: sum w y >= need.
    A = sp.vstack([sp.hstack([-a, sp.identity(u, format="csr")]), sp.hstack([sp.csr_matrix((1, m)), sp.csr_matrix(w[None, :])])]).tocsr()
    lo = np.r_[np.full(u, -np.inf), need]
    hi = np.r_[np.zeros(u), np.inf]
    c = np.r_[np.ones(m), np.zeros(u)]
    return c, A, lo, hi


def _linprog(c: np.ndarray, A: sp.csr_matrix, lo: np.ndarray, hi: np.ndarray, n_le: int, *, method: str, time_limit_s: float):
    """``linprog`` on a model whose rows ``0..n_le-1`` are ``A x <= hi`` and the rest ``A x >= lo``
    (:func:`_model`, :func:`_group_model`; the >= rows flipped), ``x`` in [0, 1]."""
    A_ub = sp.vstack([A[:n_le], -A[n_le:]]).tocsr()
    b_ub = np.r_[hi[:n_le], -lo[n_le:]]
    return linprog(c, A_ub=A_ub, b_ub=b_ub, bounds=(0, 1), method=method, options={"time_limit": float(time_limit_s)})


def lp_bound(cov: sp.csr_matrix, weights: np.ndarray, need: float, *, time_limit_s: float = 60.0,
             fractional: bool = False, simplex: bool | None = None):
    """The LP relaxation's optimum: no selection from these candidates can use fewer views (to 1e-6).

    NaN when HiGHS does not finish within ``time_limit_s``. With ``fractional``: (optimum, number of
    fractional candidates in it; -1 when unsolved). ``simplex``: as :func:`lp_groups`.
    """
    g, w = merge_samples(cov, weights)
    r = _lp(g, w, need, time_limit_s, simplex)
    return r if fractional else r[0]


def _method(u: int, simplex: bool | None) -> str:
    """The LP method for a model of ``u`` merged samples: interior point is several times faster on
    large or highly fractional models, dual simplex on small, nearly integral ones (``simplex``:
    the caller's knowledge of which it is; None: by size)."""
    if simplex is None:
        simplex = u <= 2000
    return "highs-ds" if simplex else "highs-ipm"


def _lp(g: sp.csr_matrix, w: np.ndarray, need: float, time_limit_s: float = 60.0, simplex: bool | None = None) -> tuple[float, int]:
    """(LP optimum, number of fractional candidate variables in it); (nan, -1) when unsolved."""
    if need <= 0:
        return 0.0, 0
    c, A, lo, hi = _model(g, w, need)
    r = _linprog(c, A, lo, hi, len(w), method=_method(len(w), simplex), time_limit_s=time_limit_s)
    if r.status != 0:
        return float("nan"), -1
    x = r.x[: g.shape[0]]
    return float(r.fun), int(((x > 1e-6) & (x < 1 - 1e-6)).sum())


def select_ilp(
    cov: sp.csr_matrix,
    weights: np.ndarray,
    need: float,
    *,
    upper: int | None = None,
    node_limit: int = 500,
    max_fractional: int = 120,
    time_limit_s: float = 30.0,
) -> Selection | None:
    """The fewest rows of ``cov`` covering ``need`` of the weight, by HiGHS branch and bound.

    Parameters
    ----------
    cov : (candidates, samples) bool coverage.
    weights : (samples,) weight per sample (area, mm^2).
    need : weight to cover (same unit).
    upper : a known feasible count (greedy): the solve is bounded by it.
    node_limit : branch-and-bound nodes; the best solution found by then is returned. This
        budget is deterministic: the same input gives the same selection on any machine.
    max_fractional : skip branch and bound (rows is None) when the LP optimum has more
        fractional candidates than this: HiGHS then spends minutes at the root (a sphere:
        357 of 472; a 6 mm disc with its edge samples: 148 of 619, 30 s at the root), while LPs with
        fewer (plates, brackets: 30-110) solve in seconds.
    time_limit_s : a wall-clock safety limit; when it binds the result may vary between runs.

    Returns
    -------
    The selection (``rows`` None when skipped), or None when the LP or HiGHS found no solution.
    """
    g, w = merge_samples(cov, weights)
    lb, frac = _lp(g, w, need, time_limit_s)
    if frac < 0:
        return None
    if frac > max_fractional:
        return Selection(None, f"skipped: {frac} fractional candidates in the LP optimum", False, lb)
    m, u = g.shape
    c, A, lo, hi = _model(g, w, need)
    cons = [LinearConstraint(A, lo, hi)]
    if upper is not None:
        cons.append(LinearConstraint(sp.csr_matrix(np.r_[np.ones(m), np.zeros(u)][None, :]), -np.inf, float(upper)))
    integrality = np.r_[np.ones(m), np.zeros(u)]
    r = milp(c, constraints=cons, integrality=integrality, bounds=Bounds(0, 1),
             options={"time_limit": float(time_limit_s), "node_limit": int(node_limit), "mip_rel_gap": 0.0, "presolve": True})
    if r.x is None:
        return None
    rows = np.flatnonzero(r.x[:m] > 0.5)
    status = "optimal" if r.status == 0 else ("time limit" if "time" in str(r.message).lower() else "node limit")
    return Selection(rows.astype(np.int64), status, r.status == 0, lb)


def _group_model(cov: sp.csr_matrix, group: np.ndarray, weights: np.ndarray, needs: np.ndarray):
    """The grouped covering model: (c, A, lo, hi, m) or None when some group cannot reach its need.

    Variables [x (candidates), y (merged samples)]; rows: y_s - sum x_v <= 0 per merged sample,
    then sum_{s in g} w_s y_s >= needs[g] per group.
    """
    cov = sp.csr_matrix(cov, dtype=bool)
    m = cov.shape[0]
    parts, gids, ws = [], [], []
    for g in range(len(needs)):
        k = np.flatnonzero(group == g)
        cg, wg = merge_samples(cov[:, k], np.asarray(weights, float)[k])
        parts.append(cg)
        gids.append(np.full(cg.shape[1], g))
        ws.append(wg)
    a = sp.csr_matrix(sp.hstack(parts).T, dtype=float)  # merged samples x candidates
    u = a.shape[0]
    gid, w = np.concatenate(gids), np.concatenate(ws)
    if any(w[gid == g].sum() < needs[g] - 1e-9 for g in range(len(needs))):
        return None
    G = sp.csr_matrix((w, (gid, np.arange(u))), shape=(len(needs), u))
    A = sp.vstack([sp.hstack([-a, sp.identity(u, format="csr")]), sp.hstack([sp.csr_matrix((len(needs), m)), G])]).tocsr()
    lo = np.r_[np.full(u, -np.inf), needs]
    hi = np.r_[np.zeros(u), np.full(len(needs), np.inf)]
    c = np.r_[np.ones(m), np.zeros(u)]
    return c, A, lo, hi, m


def lp_bound_groups(cov: sp.csr_matrix, group: np.ndarray, weights: np.ndarray, needs: np.ndarray, *,
                    time_limit_s: float = 60.0) -> float:
    return lp_groups(cov, group, weights, needs, time_limit_s=time_limit_s)[0]


def lp_groups(cov: sp.csr_matrix, group: np.ndarray, weights: np.ndarray, needs: np.ndarray, *,
              time_limit_s: float = 60.0, simplex: bool | None = None) -> tuple[float, np.ndarray | None]:
    """LP relaxation of covering, in every sample group g, at least ``needs[g]`` of its weight.

    The bound for a plan that must hold several sample sets at once (the planning samples, the
    dense check, the edge band; ``group`` (samples,) names each column's set): no selection from
    these candidates meeting all the needs uses fewer views. NaN when infeasible or unsolved
    within ``time_limit_s``. ``lp_groups`` also returns the LP's candidate values (None when unsolved).
    ``simplex``: dual simplex (True) or interior point (False); None: by size, as :func:`lp_bound`.
    A caller that knows the LP is nearly integral says True: dual simplex then solves the 8x-check
    models of the small evidence parts 1.5-3x faster than interior point (a vane: 0.7 against 2.1 s),
    while a highly fractional one of the same size (a sphere) takes 7x longer with it.
    """
    needs = np.asarray(needs, float)
    if (needs <= 0).all():
        return 0.0, np.zeros(cov.shape[0])
    mod = _group_model(cov, np.asarray(group), weights, needs)
    if mod is None:
        return float("nan"), None
    c, A, lo, hi, m = mod
    u = A.shape[0] - len(needs)
    r = _linprog(c, A, lo, hi, u, method=_method(u, simplex), time_limit_s=time_limit_s)
    return (float(r.fun), r.x[:m]) if r.status == 0 else (float("nan"), None)


def lp_only_above(c: np.ndarray, A: sp.csr_matrix, lo: np.ndarray, hi: np.ndarray, upper: float,
                  time_limit_s: float) -> tuple[bool, np.ndarray | None]:
    """(True when the LP relaxation of a grouped model (:func:`_group_model`) already needs more than
    ``upper`` rows, the LP's candidate values or None). When True no integer selection within ``upper``
    exists. A window of the neighbourhood search on a smooth part (a 4e5 mm^2 sphere: LP 6.95 rows
    for a window of 7) is refused so by dual simplex in a third of the time HiGHS's MIP takes to
    prove it (presolve, root, cuts)."""
    n_le = A.shape[0] - int(np.isfinite(lo).sum())  # the group rows (>= lo) come last
    r = _linprog(c, A, lo, hi, n_le, method="highs-ds", time_limit_s=time_limit_s)
    above = (r.status == 0 and r.fun > upper + 1e-6) or r.status == 2
    return above, (r.x if r.status == 0 else None)


def select_window(
    cov: sp.csr_matrix,
    group: np.ndarray,
    weights: np.ndarray,
    needs: np.ndarray,
    *,
    upper: int,
    node_limit: int = 200,
    time_limit_s: float = 30.0,
    min_reliable: int | None = None,
    lp_first: bool = False,
    keep: np.ndarray | None = None,
) -> np.ndarray | None:
    """Fewest rows of ``cov`` that cover, in every sample group g, at least ``needs[g]`` of its weight.

    The exact sub-problem of a neighbourhood search: ``cov`` (candidates x samples) holds the
    candidates of one window and the samples the views outside it leave uncovered; ``group``
    (samples,) says which sample set each column belongs to (planning, dense check); ``upper``:
    only a solution with at most this many rows is wanted. Also the whole plan's exact selection
    over several sample sets at once. Deterministic: a node budget, ``time_limit_s`` only as a
    safety net. ``min_reliable``: HiGHS's ``mip_pscost_minreliable`` (strong-branching trials before a
    variable's pseudocost is trusted; HiGHS's default 8 when None); 0 branches on pseudocosts alone,
    which on the whole-plan solves here proves the same optima with ~3x less time (a 6 mm disc: 22
    -> 6 s, 56k of its 67k LP iterations were strong branching). ``lp_first``: solve the LP relaxation
    first and return None at once when it needs more than ``upper`` rows (:func:`lp_only_above`; for
    the search's many small windows, most of which cannot improve: the same result, cheaper).
    ``keep``: with ``lp_first``, the branch and bound is then over the LP's support and these rows
    only (as the whole-plan solve; a window's current views): on small smooth parts a window's
    MIP over every candidate spent HiGHS's whole time limit at the root (a 5e4 mm^2 sphere: two
    windows of 1,746 candidates, 33 s each), so its outcome depended on the machine's speed.

    Returns the chosen rows, or None when HiGHS found no solution within ``upper``.
    """
    needs = np.asarray(needs, float)
    if (needs <= 0).all():
        return np.zeros(0, np.int64)
    mod = _group_model(cov, np.asarray(group), weights, needs)
    if mod is None:
        return None
    c, A, lo, hi, m = mod
    u = A.shape[1] - m
    if lp_first:
        above, x = lp_only_above(c, A, lo, hi, upper, time_limit_s)
        if above:
            return None  # no selection of `upper` rows exists (what HiGHS's branch and bound would prove, ~3x dearer)
        if keep is not None and x is not None:
            sub = np.union1d(np.flatnonzero(x[:m] > 1e-6), np.asarray(keep, np.int64))
            if len(sub) < m:
                got = select_window(cov[sub], group, weights, needs, upper=upper, node_limit=node_limit,
                                    time_limit_s=time_limit_s, min_reliable=min_reliable)
                return None if got is None else sub[got]
    A = sp.vstack([A, sp.hstack([sp.csr_matrix(np.ones((1, m))), sp.csr_matrix((1, u))])]).tocsr()
    lo, hi = np.r_[lo, 0.0], np.r_[hi, float(upper)]
    opts = {"time_limit": float(time_limit_s), "node_limit": int(node_limit), "mip_rel_gap": 0.0, "presolve": True}
    with warnings.catch_warnings():
        if min_reliable is not None:
            # scipy passes options it does not know to HiGHS verbatim, with a warning saying so.
            opts["mip_pscost_minreliable"] = int(min_reliable)
            warnings.filterwarnings("ignore", message="Unrecognized options detected", category=RuntimeWarning)
        r = milp(c, constraints=[LinearConstraint(A, lo, hi)], integrality=np.r_[np.ones(m), np.zeros(u)], bounds=Bounds(0, 1),
                 options=opts)
    if r.x is None:
        return None
    return np.flatnonzero(r.x[:m] > 0.5).astype(np.int64)
