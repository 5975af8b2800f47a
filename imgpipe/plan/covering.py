"""Centroidal Voronoi lattices that cover well: Lloyd rounds with soft cell edges, and
starts refined coarse to fine.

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

An irregular CVT also has a cause that no number of rounds removes: a start
scattered at random settles with cells of 5 and 7 neighbours all over (the
sphere's 490-cell lattice: 134), and the holes sit at them.
:func:`refined_start` builds a start with the fewest such defects the surface's
topology allows (a sphere: 12 pentagons), by refining a lattice of about a
dozen cells (:func:`_chain`).
"""

from __future__ import annotations

import functools
import math

import numpy as np
from scipy.spatial import cKDTree

__all__ = ["NearestCentre", "lloyd_hard", "lloyd_soft", "refined_start", "workers_for"]

#: :func:`refined_start` refines from a random-start CVT of about this many cells (a sphere's: an icosahedron).
REFINE_BASE = 12


def workers_for(n: int) -> int:
    """Threads for a KD-tree query of ``n`` points: they only pay off for large queries."""
    return 2 if n > 20000 else 1


class NearestCentre:
    """Exact nearest centre (distance, index) for each row of ``X``, for centres that move between calls.

    A KD-tree query per Lloyd or push round cost as much as the rest of the
    lattice, yet most points keep their centre. ``lo`` is a lower bound on a
    point's distance to every centre but its own, lowered by the largest
    centre move each call (Hamerly's k-means bound): a point still nearer its
    own centre than ``lo`` keeps it. The others compare the ``K`` centres that
    were nearest their old centre ``a`` when the neighbour lists were made:
    every other centre ``j`` was at least ``D_a`` (the (K+1)-th distance)
    from it, so now ``|x - c_j| >= D_a - 2 * shift - |x - c_a|`` (``shift``:
    the largest move since). Points whose best candidate is not nearer than
    that are queried in a tree; when over 1 % of the points needed it, the
    lists are renewed for the next call. Distances are in the units of ``X``.
    """

    K = 8

    def __init__(self, X: np.ndarray):
        self.X = X
        self.cols = [np.ascontiguousarray(X[:, j]) for j in range(X.shape[1])]
        self.lab: np.ndarray | None = None
        self.ref: np.ndarray | None = None  # centres when the neighbour lists were made

    def _lists(self, cen: np.ndarray) -> None:
        dc, nc = cKDTree(cen).query(cen, k=self.K + 1)
        self.ref, self.nc, self.dk = cen.copy(), nc[:, : self.K], dc[:, self.K]

    def __call__(self, cen: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        X = self.X
        if self.lab is None:
            ask = np.arange(len(X))
            dist, lab, lo = np.empty(len(X)), np.empty(len(X), np.int64), np.empty(len(X))
        else:
            lab, lo = self.lab.copy(), self.lo.copy()
            move = cen - self.cen
            lo -= math.sqrt(np.einsum("ij,ij->i", move, move).max())
            diff = X - cen[lab]
            dist = np.sqrt(np.einsum("ij,ij->i", diff, diff))
            ask = np.flatnonzero(~(dist < lo))
            if len(ask) and len(cen) > self.K + 1:
                if self.ref is None:
                    self._lists(cen)
                move = cen - self.ref
                shift = math.sqrt(np.einsum("ij,ij->i", move, move).max())
                a = lab[ask]
                # (K, points) layout: the reductions over candidates run along contiguous rows.
                cand = np.ascontiguousarray(self.nc[a].T)
                ct = np.ascontiguousarray(cen.T)
                d2 = np.zeros(cand.shape)
                for j, col in enumerate(self.cols):  # coordinate by coordinate: no (K, n, dims) temporary
                    g = ct[j][cand]
                    g -= col[ask]
                    g *= g
                    d2 += g
                r = np.arange(len(ask))
                best = d2.argmin(axis=0)
                b1 = d2[best, r]
                d2[best, r] = np.inf
                b1, b2 = np.sqrt(b1), np.sqrt(d2.min(axis=0))
                bound = self.dk[a] - 2 * shift - dist[ask]
                ok = b1 < bound
                done = ask[ok]
                dist[done], lab[done], lo[done] = b1[ok], cand[best[ok], r[ok]], np.minimum(b2[ok], bound[ok])
                ask = ask[~ok]
                if len(ask) > 0.01 * len(X):
                    self.ref = None  # the lists went stale: renew them next call
        if len(ask):
            # k=2 with a single centre gives an infinite second distance: a valid bound.
            d, j = cKDTree(cen).query(X[ask], k=2, workers=workers_for(len(ask)))
            dist[ask], lab[ask], lo[ask] = d[:, 0], j[:, 0], d[:, 1]
        self.lab, self.lo, self.cen = lab, lo, cen.copy()
        return dist, lab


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


def lloyd_hard(X: np.ndarray, cen: np.ndarray, rounds: int, near: NearestCentre | None = None) -> np.ndarray:
    """Plain (hard-edged) Lloyd rounds on ``X``, in place; empty cells stay where they are. ``near``:
    a :class:`NearestCentre` over ``X`` to use (and keep tracking the centres) instead of a new one."""
    k = len(cen)
    if near is None and k > 64:
        near = NearestCentre(X)
    for _ in range(rounds):
        # A few dozen centres: one matrix product beats building and querying a tree.
        lab = np.argmin(np.einsum("ij,ij->i", cen, cen) - 2 * (X @ cen.T), axis=1) if near is None else near(cen)[1]
        cnt = np.bincount(lab, minlength=k).astype(float)
        new = np.stack([np.bincount(lab, X[:, c], minlength=k) for c in range(X.shape[1])], axis=1)
        live = cnt > 0
        cen[live] = new[live] / cnt[live, None]
    return cen


def _best_of_restarts(X: np.ndarray, k: int, restarts: int, rounds: int, rng: np.random.Generator) -> np.ndarray:
    """The lowest-energy of ``restarts`` Lloyd runs of ``rounds`` rounds from random points of ``X``,
    all run at once (a few cells: one batched distance computation per round)."""
    n, f = X.shape
    cen = np.stack([X[np.sort(rng.choice(n, k, replace=False))] for _ in range(restarts)])  # (r, k, f)
    off = (np.arange(restarts) * k)[:, None]
    xx = np.einsum("ij,ij->i", X, X)
    for _ in range(rounds + 1):
        d2 = np.matmul(X, cen.transpose(0, 2, 1))  # (r, n, k)
        d2 *= -2
        d2 += np.einsum("rkf,rkf->rk", cen, cen)[:, None, :]
        d2 += xx[None, :, None]
        lab = np.argmin(d2, axis=2)  # (r, n)
        if _ == rounds:
            break
        flat = (lab + off).ravel()
        cnt = np.bincount(flat, minlength=restarts * k).astype(float)
        new = np.stack([np.bincount(flat, np.tile(X[:, c], restarts), minlength=restarts * k) for c in range(f)], axis=1)
        live = cnt > 0
        c2 = cen.reshape(-1, f)
        c2[live] = new[live] / cnt[live, None]
        cen = c2.reshape(restarts, k, f)
    e = np.take_along_axis(d2, lab[:, :, None], axis=2)[:, :, 0].sum(axis=1)
    return cen[int(np.argmin(e))].copy()


def _adjacency(edges, n: int) -> list[set[int]]:
    """Each of n cells' neighbours, from (p, q) pairs."""
    nb: list[set[int]] = [set() for _ in range(n)]
    for p, q in edges:
        nb[p].add(q)
        nb[q].add(p)
    return nb


def _cell_edges(X: np.ndarray, cen: np.ndarray) -> np.ndarray:
    """Adjacent cells (E, 2) of a lattice, a triangulation read off the points ``X``.

    A point's two nearest centres are Delaunay neighbours, so every such pair is an edge. Where a
    Voronoi edge is shorter than the point spacing no point may have its two ends as its nearest,
    and a quad is left without its diagonal: there the shorter diagonal is added (a near-square
    quad; either split is nearly Delaunay).
    """
    n = len(cen)
    j = cKDTree(cen).query(X, k=2)[1]
    key = np.unique(np.minimum(j[:, 0], j[:, 1]) * n + np.maximum(j[:, 0], j[:, 1]))
    edges = [(e // n, e % n) for e in key.tolist()]
    nb = _adjacency(edges, n)
    for a, b in edges:
        common = nb[a] & nb[b]
        if len(common) >= 2:
            continue
        # An edge with a triangle on one side at most: on the other, a quad a-b-c-d without diagonal?
        for c in sorted(nb[b] - common - {a}):
            ds = sorted((nb[a] & nb[c]) - common - {b})
            if ds and c not in nb[a]:
                d = ds[0]
                if b in nb[d]:
                    continue
                p, q = (a, c) if np.sum((cen[a] - cen[c]) ** 2) <= np.sum((cen[b] - cen[d]) ** 2) else (b, d)
                nb[p].add(q)
                nb[q].add(p)
                break
    return np.array(sorted((p, q) for p in range(n) for q in nb[p] if q > p), np.int64).reshape(-1, 2)


#: Refinements of a triangulated closed surface of n cells: a centre at each edge's midpoint
#: (3n - 6 edges: 4n - 6 cells) or at each triangle's centroid (2n - 4 triangles: 3n - 4 cells).
#: Both keep every old cell's number of neighbours and give the new ones six.
_REFINE = {"edges": (4, 6), "faces": (3, 4)}


@functools.lru_cache(maxsize=None)
def _chain(k: int, base: int) -> tuple[int, tuple[tuple[str, int], ...]]:
    """The cheapest way to ``k`` cells: (cells added or dropped on the way, ((refinement, cells), ...)
    from the base up). A base lattice other than ``base`` cells counts its difference too."""
    if k <= base + 2:
        return abs(k - base), ()
    best = None
    for how, (m, c) in _REFINE.items():
        for n in sorted({max(2, (k + c) // m), max(2, (k + c) // m + 1)}):
            if n >= k:
                continue
            cost, steps = _chain(n, base)
            cand = (cost + abs(m * n - c - k), ((how, n),) + steps)
            if best is None or cand[0] < best[0] or (cand[0] == best[0] and len(cand[1]) < len(best[1])):
                best = cand
    return best


def _triangles(e: np.ndarray, n: int) -> np.ndarray:
    """The triangles (T, 3) of an edge list (E, 2) over n cells: every 3-cycle."""
    nb = _adjacency(e.tolist(), n)
    return np.array([(p, q, r) for p, q in e.tolist() for r in sorted(nb[p] & nb[q]) if r > q], np.int64).reshape(-1, 3)


def refined_start(X: np.ndarray, k: int, rng: np.random.Generator, *, base: int = REFINE_BASE, restarts: int = 8,
                  rounds: int = 10, pts_per_cell: int = 400, base_pts_per_cell: int = 200) -> np.ndarray | None:
    """``k`` starting centres (k, f) for Lloyd, with few lattice defects, by coarse-to-fine refinement.

    Lloyd from scattered starts settles in a local optimum full of pentagon-heptagon pairs, and a
    covering's holes sit at those defects (the 3e6 mm^2 sphere's 490-cell CVT: 73 pentagons and 61
    heptagons, 99.19 % of fresh samples covered; an icosahedral lattice of 492: 13 and 1, 99.85 %).
    Defects anneal out of a dozen cells, not out of hundreds, and not reliably out of 32 either (the
    lowest-energy of 20 Lloyd runs at 32 cells on a sphere had 13 pentagons and a heptagon). So: a CVT of about
    ``base`` cells (the lowest-energy of ``restarts`` random starts, ``6 * rounds`` Lloyd rounds each
    on ``base_pts_per_cell`` points per cell), then refinements (:data:`_REFINE`; the sequence of
    :func:`_chain`, which adds or drops the fewest cells on the way), each followed by ``2 * rounds``
    Lloyd rounds. Where a refinement overshoots, the new centres of the shortest edges (smallest
    triangles) are dropped; where it falls short, centres are added at the points farthest from
    every centre. The result is not relaxed (the caller's Lloyd rounds do that). ``X``: (n, f)
    features, units of the caller; a level uses at most ``pts_per_cell`` points per cell.

    Returns None when a level's cells do not triangulate a closed surface (edges not 3n - 6, within
    1 %): the refinements' counts then do not hold. A capsule of r 120 mm and 3.2 m has a 12-cell
    base that is a chain of 11 edges; refined anyway its plan took 493 views instead of 408.
    """
    X = X[rng.permutation(len(X))]
    _, steps = _chain(k, base)
    sizes = [n for _, n in reversed(steps)] + [k]
    n0 = sizes[0]
    cen = _best_of_restarts(X[: base_pts_per_cell * n0], n0, restarts, 6 * rounds, rng)
    for (how, _), n in zip(reversed(steps), sizes[1:]):
        sub = X[: pts_per_cell * len(cen)]
        c0 = lloyd_hard(sub, cen, 2 * rounds)
        e = _cell_edges(sub, c0)
        if abs(len(e) - (3 * len(c0) - 6)) > max(2, 0.01 * len(c0)):
            return None  # not a triangulated closed surface (a long thin part: the base is a chain)
        if how == "edges":
            new, size = 0.5 * (c0[e[:, 0]] + c0[e[:, 1]]), np.linalg.norm(c0[e[:, 0]] - c0[e[:, 1]], axis=1)
        else:
            t = _triangles(e, len(c0))
            new = c0[t].mean(axis=1)
            size = np.linalg.norm(np.cross(c0[t[:, 1], :3] - c0[t[:, 0], :3], c0[t[:, 2], :3] - c0[t[:, 0], :3]), axis=1)
        if len(c0) + len(new) > n:
            new = np.delete(new, np.argsort(size, kind="stable")[: len(c0) + len(new) - n], axis=0)
        cen = np.vstack([c0, new])
        sub = X[: pts_per_cell * n]
        while len(cen) < n:
            cen = np.vstack([cen, sub[np.argmax(cKDTree(cen).query(sub)[0])]])
    return cen


def _sq(X: np.ndarray, cen: np.ndarray, j: np.ndarray) -> np.ndarray:
    d = X - cen[j]
    return np.einsum("ij,ij->i", d, d)
