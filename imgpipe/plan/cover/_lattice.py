"""Stage 2 of the cover method: lattice views (staggered circle lattices on flat patches, centroidal Voronoi
lattices elsewhere, one view per cell)."""

from __future__ import annotations

import math

import numpy as np
from scipy.spatial import ConvexHull, QhullError, cKDTree

from imgpipe.plan.covering import NearestCentre, lloyd_hard, lloyd_soft, refined_start
from imgpipe.geometry.camera import CameraModel
from imgpipe.plan.sample import Samples, greedy_independent
from imgpipe.plan.cover._candidates import _perp_basis


#: Minimax pushes of the lattice: target radius (x R), iterations, step.
PUSH_R, PUSH_IT, PUSH_A = 0.92, 10, 0.5


#: Soft-edged Lloyd rounds after the hard ones (:func:`covering.lloyd_soft`): rounds, ramp width (x the
#: sample spacing), over-relaxation; only with at least SOFT_MIN_PTS samples per cell (fewer do not
#: resolve a cell's edge, and the soft rounds then only cost time).
SOFT_IT, SOFT_W, SOFT_RELAX, SOFT_MIN_PTS = 30, 2.0, 1.8, 30


#: Lattices of at least this many cells (with soft rounds) start from :func:`covering.refined_start`
#: instead of a dart-throwing spread.
REFINE_MIN_CELLS = 100


#: Edge offsets (x R) tried for flat-patch lattices.
EDGE_OFFSETS = np.arange(0.3, 0.71, 0.05)


#: Lloyd uses at most this many samples per cell (subsampling further hurt view counts).
LLOYD_PTS = 1000


def _farthest_per_cell(dist: np.ndarray, lab: np.ndarray, k: int) -> tuple[np.ndarray, np.ndarray]:
    """Occupied cells (ascending) and, per cell, its farthest point (ties: the last index)."""
    top = np.full(k, -np.inf)
    np.maximum.at(top, lab, dist)
    at_top = np.flatnonzero(dist == top[lab])
    far = np.full(k, -1)
    np.maximum.at(far, lab[at_top], at_top)
    cells = np.flatnonzero(far >= 0)
    return cells, far[cells]


def lattice_views(
    samples: Samples, camera: CameraModel, k: int, *, seed: int, iters: int, subset: np.ndarray, tree: cKDTree | None = None,
    soft: bool = True, closed: bool = False,
):
    """``k`` views from a centroidal Voronoi tessellation of the samples (Lloyd).

    Features are [position, R * normal] so that cells do not wrap around sharp
    edges or across thin walls; CVT cells are close to hexagons, the best
    shape for covering with circles. Hard-edged Lloyd rounds, then (with at
    least ``SOFT_MIN_PTS`` samples per cell) soft-edged ones
    (:func:`covering.lloyd_soft`), then minimax pushes. Returns positions, directions and the
    sample nearest to each cell centre. ``tree``: a cKDTree over all sample points to reuse.
    ``closed``: the subset is a smooth closed surface of genus 0; then a lattice of at least
    ``REFINE_MIN_CELLS`` cells (with soft rounds) starts from :func:`covering.refined_start`, whose
    cell counts hold there, and skips the soft rounds (they flip edges of such a lattice and covered
    no more). Elsewhere it did worse (plans, seed 0): a 1.2e6 mm^2 dome 115 views instead of 108, a
    twisted plate of 9.1e5 mm^2 259 instead of 239, a closed cylinder (sharp rims) 488 instead of 466;
    a capsule 545 instead of 564, the 3e6 mm^2 sphere 475 instead of 511. Where the refined start
    declines (its cells do not triangulate a closed surface: long thin parts) the dart start stays.
    """
    R = camera.usable_radius_mm
    rng = np.random.default_rng(seed)
    idx = np.flatnonzero(subset)
    # A cell without a sample is no view: at most one cell per sample (a coarse sampling of a large part).
    k = max(1, min(k, len(idx)))
    if len(idx) > 100 * k:  # ~100 points per cell place a cell well; more only cost time
        idx = np.sort(rng.choice(idx, 100 * k, replace=False))
    X = np.hstack([samples.points[idx], R * samples.normals[idx]])
    order = rng.permutation(len(idx))[: max(8 * k, 1)]
    refined = closed and soft and len(idx) >= SOFT_MIN_PTS * k and k >= REFINE_MIN_CELLS
    cen = refined_start(X, k, rng) if refined else None
    refined = cen is not None
    if cen is None:
        # Start from an even spread: dart throwing over a sparse random subset (draws nothing more).
        area = subset.sum() * samples.area_per_sample_mm2
        r0 = 0.9 * math.sqrt(0.53 * area / k)
        init = order[greedy_independent(samples.points[idx][order], r0, samples.normals[idx][order])]
        if len(init) < k:
            init = np.concatenate([init, np.setdiff1d(order, init, assume_unique=False)[: k - len(init)]])
        cen = X[np.sort(init[:k])].copy()
    # Lloyd on a random subset (LLOYD_PTS per cell are plenty for the centroids).
    sub = X if len(X) <= LLOYD_PTS * k else X[np.sort(rng.choice(len(X), LLOYD_PTS * k, replace=False))]
    near_sub = NearestCentre(sub)
    # With few samples per cell Lloyd settles within a few rounds.
    lloyd_hard(sub, cen, iters if len(sub) >= 30 * k else max(4, iters // 3), near=near_sub)
    # Soft cell edges: hard-edged centroids of a few dozen samples jitter, and an irregular CVT leaves
    # holes (the 3e6 mm^2 sphere's 516-cell lattice: 99.14 -> 99.70 % of fresh samples covered).
    if soft and not refined and len(sub) >= SOFT_MIN_PTS * k:
        cen = lloyd_soft(sub, cen, iters=SOFT_IT, width=SOFT_W * samples.spacing_mm, relax=SOFT_RELAX)
    # Minimax pushes: a cell whose farthest sample lies beyond the target radius moves its
    # centre toward that sample, which evens out cell radii (covering needs max, not mean).
    near = near_sub if sub is X else NearestCentre(X)
    rt = PUSH_R * R
    for _ in range(PUSH_IT):
        dist, lab = near(cen)
        cells, far = _farthest_per_cell(dist, lab, k)
        step = PUSH_A * np.clip(1 - rt / np.maximum(dist[far], 1e-9), 0, None)
        cen[cells] += step[:, None] * (X[far] - cen[cells])
    _, lab = near(cen)
    live = np.bincount(lab, minlength=k) > 0
    nb = np.stack([np.bincount(lab, samples.normals[idx][:, j], minlength=k) for j in range(3)], axis=1)[live]
    nb /= np.linalg.norm(nb, axis=1, keepdims=True)
    c = cen[live, :3]
    # Axis through the (pushed) centre; along it, put the cell's mean depth at the standoff.
    remap = np.cumsum(live) - 1
    li = remap[lab]
    h = np.einsum("ij,ij->i", samples.points[idx] - c[li], nb[li])
    cnt = np.bincount(li, minlength=len(c))
    off = np.bincount(li, h, minlength=len(c)) / np.maximum(cnt, 1)
    if tree is not None and len(idx) == len(samples):  # idx is every sample: reuse the caller's tree
        src = tree.query(c)[1]
    else:
        src = idx[cKDTree(samples.points[idx]).query(c)[1]]
    return c + (camera.focus_mm + off)[:, None] * nb, -nb, src


def _min_rect_frame(p2: np.ndarray) -> tuple[float, np.ndarray, np.ndarray]:
    """Angle (rad) of the minimum-area bounding rectangle of 2-D points, and its lo/hi corners in that frame."""

    try:
        h = p2[ConvexHull(p2).vertices]
    except (QhullError, ValueError):
        h = p2
    e = np.roll(h, -1, axis=0) - h
    ang = np.arctan2(e[:, 1], e[:, 0])
    best = None
    for a in np.unique(np.round(np.mod(ang, np.pi / 2), 9)):
        c, s_ = math.cos(a), math.sin(a)
        q = h @ np.array([[c, -s_], [s_, c]])
        lo, hi = q.min(axis=0), q.max(axis=0)
        area = float(np.prod(hi - lo))
        if best is None or area < best[0]:
            best = (area, a, lo, hi)
    return best[1], best[2], best[3]


def _staggered(W: float, H: float, nr: int, nc: int, e: float, f: float) -> np.ndarray:
    """Centres of a staggered lattice over [0, W] x [0, H]: nr rows, nc per even row, edge offsets e (rows), f (columns)."""
    ys = np.array([H / 2]) if nr == 1 else e + np.arange(nr) * (H - 2 * e) / (nr - 1)
    xs = np.array([W / 2]) if nc == 1 else f + np.arange(nc) * (W - 2 * f) / (nc - 1)
    w = (W - 2 * f) / max(nc - 1, 1)
    out = []
    for i, y in enumerate(ys):
        if i % 2 and nc > 1:
            row = np.r_[f / 2, xs[:-1] + w / 2, W - f / 2]
        else:
            row = xs
        out.append(np.c_[row, np.full(len(row), y)])
    return np.vstack(out)


def planar_lattice_views(samples: Samples, camera: CameraModel, labels: np.ndarray, target: np.ndarray, goal: float, seed: int = 0,
                         stop=None):
    """Staggered circle lattices on flat patches (views perpendicular to them).

    On a plane seen square-on every sample sits at the standoff, so coverage is the
    2-D disc model: the smallest staggered lattice (rows x columns, edge offsets)
    that covers ``goal`` of the patch's samples is searched in order of size.
    Returns positions, directions, source samples and a mask of the samples on flat patches.
    ``stop()``: asked between lattices tried; once it says True, the patches not done yet are left out
    (not flat: the caller's other views cover them).
    """
    R = camera.usable_radius_mm
    pos, dirs, src = [], [], []
    flat = np.zeros(len(samples), bool)
    stopped = False
    for p in np.unique(labels[target]):
        if stopped:
            break
        idx = np.flatnonzero((labels == p) & target)
        if len(idx) < 20:
            continue
        n = samples.normals[idx].mean(axis=0)
        n /= np.linalg.norm(n)
        if (samples.normals[idx] @ n).min() < math.cos(math.radians(1.0)):
            continue
        off = samples.points[idx] @ n
        if np.ptp(off) > 1e-3 * R:
            continue
        u, w = _perp_basis(n[None])
        u, w = u[0], w[0]
        c0 = samples.points[idx].mean(axis=0)
        p2 = np.c_[(samples.points[idx] - c0) @ u, (samples.points[idx] - c0) @ w]
        a, lo, hi = _min_rect_frame(p2)
        rot = np.array([[math.cos(a), -math.sin(a)], [math.sin(a), math.cos(a)]])
        q = p2 @ rot - lo
        W, H = hi - lo
        if W < H:  # rows along the long side
            q, W, H, swap = q[:, ::-1], H, W, True
        else:
            swap = False
        rng = np.random.default_rng(seed)
        sub = q if len(q) <= 800 else q[np.sort(rng.choice(len(q), 800, replace=False))]
        cfgs = []
        for nr in range(max(1, math.ceil(H / (1.9 * R))), math.ceil(H / (1.2 * R)) + 2):
            for nc in range(max(1, math.ceil(W / (1.95 * R))), math.ceil(W / (1.3 * R)) + 2):
                cfgs.append((nr * nc + (nr // 2), nr, nc))
        found = None
        for _, nr, nc in sorted(cfgs):
            if stop is not None and stop():
                stopped = True
                break
            for e in EDGE_OFFSETS * R:
                for f in EDGE_OFFSETS * R:
                    C = _staggered(W, H, nr, nc, e, f)
                    d, _ = cKDTree(C).query(sub)
                    if (d <= R).mean() >= goal:
                        d, _ = cKDTree(C).query(q)
                        if (d <= R).mean() >= goal:
                            found = C
                            break
                if found is not None:
                    break
            if found is not None:
                break
        if found is None:
            continue
        C = found[:, ::-1] if swap else found
        C2 = (C + lo) @ rot.T
        P = c0 + C2[:, :1] * u + C2[:, 1:] * w + (off.mean() - c0 @ n) * n
        pos.append(P + camera.focus_mm * n)
        dirs.append(np.tile(-n, (len(P), 1)))
        _, near = cKDTree(samples.points[idx]).query(P)
        src.append(idx[near])
        flat[idx] = True
    if not pos:
        return np.zeros((0, 3)), np.zeros((0, 3)), np.zeros(0, np.int64), flat
    return np.vstack(pos), np.vstack(dirs), np.concatenate(src), flat
