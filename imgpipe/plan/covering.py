"""Centroidal Voronoi lattices that cover well: Lloyd rounds with soft cell edges.

A lattice of views covers a surface when every point lies within the
footprint of its nearest view, so its quality is set by the largest
distance from a cell's centre to its corners, not by the mean. A regular
(hexagonal) centroidal Voronoi tessellation (CVT) keeps those corners
equally close; an irregular one leaves holes. Built on point samples with
hard cell edges, a CVT is irregular for a reason that has nothing to do
with the surface: a cell's centroid over a few dozen samples jitters by
about its radius over the square root of the sample count, and more rounds
only trade one jitter for another. :func:`lloyd_soft` shares each sample
within a ramp across the bisector between its two nearest centres, which
makes the cell integral accurate to second order in the sample spacing, and
over-relaxes each step, so that the lattice settles in a few dozen rounds.
Measured on the 3e6 mm^2 sphere (29k samples, 516 cells, fresh samples 4x
denser): the cells' mean corner distance 49.4 -> 48.7 mm (one view covers a
49.2 mm cap there), coverage 99.14 -> 99.70 %.

Every round is a pass of NumPy over the points (gathers and bincount), no loop
over cells; nothing is random.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

__all__ = ["lloyd_soft"]


def lloyd_soft(X: np.ndarray, cen: np.ndarray, *, iters: int, width: float, relax: float = 1.0, cands: int = 7) -> np.ndarray:
    """Lloyd iterations whose cells have soft edges: a point within ``width / 2`` of the bisector
    of its two nearest centres counts for both, linearly in its distance to it (anti-aliasing).

    Point samples decide a cell's edge only to within their spacing; with hard edges a cell's
    centroid then jitters by about (cell radius) / sqrt(points per cell), and a CVT built on a
    few dozen samples per cell is visibly irregular (its largest holes decide a covering). The
    ramp makes the cell integral accurate to second order in the spacing. ``width``: about the
    sample spacing, units of ``X``. ``relax``: over-relaxation of each step (1: plain Lloyd;
    up to ~1.8 converges in fewer rounds). A point's two nearest centres are looked for among
    the ``cands`` centres nearest its previous one (a full query every 8 rounds): a CVT cell has
    about six neighbours. Returns the centres (k, f).
    """
    cen = np.array(cen, float)
    k, f = cen.shape
    if k < 2:
        return cen
    K = min(cands, k)
    cols = [np.ascontiguousarray(X[:, c]) for c in range(f)]
    cols32 = [c.astype(np.float32) for c in cols]  # the candidate search: half the memory traffic
    lab = None
    r = np.arange(len(X))
    for it in range(iters):
        if lab is None or it % 8 == 0:
            d, j = cKDTree(cen).query(X, k=2)
            a, b = j[:, 0], j[:, 1]
            d1, d2 = d[:, 0] ** 2, d[:, 1] ** 2
        else:
            nc = cKDTree(cen).query(cen, k=K)[1]
            cand = np.ascontiguousarray(nc[lab].T)  # (K, n)
            ct = np.ascontiguousarray(cen.T, dtype=np.float32)
            dd = np.zeros(cand.shape, np.float32)
            for c in range(f):
                g = ct[c][cand]
                g -= cols32[c]
                g *= g
                dd += g
            first = dd.argmin(axis=0)
            dd[first, r] = np.inf
            second = dd.argmin(axis=0)
            a, b = cand[first, r], cand[second, r]
            d1, d2 = _sq(X, cen, a), _sq(X, cen, b)  # exact, in float64
        lab = a
        gap = np.sqrt(np.einsum("ij,ij->i", cen[a] - cen[b], cen[a] - cen[b]))
        t = (d2 - d1) / np.maximum(2 * gap, 1e-12)  # distance to the bisector, >= 0
        s = np.clip(0.5 + t / width, 0.5, 1.0)
        lab2 = np.r_[a, b]
        w = np.r_[s, 1 - s]
        sw = np.bincount(lab2, w, minlength=k)
        new = np.stack([np.bincount(lab2, w * np.r_[col, col], minlength=k) for col in cols], axis=1)
        live = sw > 0
        cen[live] += relax * (new[live] / sw[live, None] - cen[live])
    return cen


def _sq(X: np.ndarray, cen: np.ndarray, j: np.ndarray) -> np.ndarray:
    d = X - cen[j]
    return np.einsum("ij,ij->i", d, d)
