"""``--method thesis``: the baseline, reimplemented from the thesis.

1. Samples: ~1 per 100 mm^2, Poisson disk (shared with ``cover``).
2. Features: [x, y, z] min-max scaled to [-1, 1] per axis, plus the unit normal.
3. K-means (scikit-learn, ``random_state=seed``, one init: deterministic).
   Binary search for the smallest k at which the largest cluster's oriented
   bounding box is at most ``0.8 x DOF`` deep and spans at most
   ``0.8 x`` the usable circle's diameter. The box is the PCA box of the
   cluster's points; "span" is the diagonal of its two longest sides (the
   rectangle must fit in the circle), "deep" its shortest side.
4. One view per cluster, at the standoff along the cluster's mean normal,
   optical axis opposite to it.
5. Views on excluded sides (table, fixtures) are dropped.
6. Views sorted by z.
"""

from __future__ import annotations

import math

import numpy as np
from scipy.spatial import ConvexHull, QhullError

from imgpipe.extras import missing_extra
from imgpipe.plan.coverage import Scene
from imgpipe.geometry.camera import CameraModel
from imgpipe.plan.sample import Samples
from imgpipe.plan.views import ViewSet

__all__ = ["features", "cluster_boxes", "plan_thesis"]


def features(samples: Samples) -> np.ndarray:
    """(n, 6): positions min-max scaled to [-1, 1] per axis, then unit normals."""
    p = samples.points
    lo, hi = p.min(axis=0), p.max(axis=0)
    rng = np.where(hi - lo > 0, hi - lo, 1.0)
    return np.hstack([2 * (p - lo) / rng - 1, samples.normals])


def _min_rect(p2: np.ndarray) -> tuple[float, float]:
    """Sides of the minimum-area rectangle around 2-D points (rotating calipers over hull edges)."""
    if len(p2) < 3:
        e = p2.max(axis=0) - p2.min(axis=0) if len(p2) else np.zeros(2)
        return float(e[0]), float(e[1])
    try:
        h = p2[ConvexHull(p2).vertices]
    except QhullError:  # collinear
        e = np.ptp(p2, axis=0)
        return float(np.hypot(*e)), 0.0
    edge = np.roll(h, -1, axis=0) - h
    ang = np.arctan2(edge[:, 1], edge[:, 0])
    c, s = np.cos(ang), np.sin(ang)
    u = h[None, :, 0] * c[:, None] + h[None, :, 1] * s[:, None]
    v = -h[None, :, 0] * s[:, None] + h[None, :, 1] * c[:, None]
    w, l = np.ptp(u, axis=1), np.ptp(v, axis=1)
    k = int(np.argmin(w * l))
    return float(w[k]), float(l[k])


def cluster_boxes(points: np.ndarray, labels: np.ndarray, k: int) -> tuple[np.ndarray, np.ndarray]:
    """Per cluster: oriented-box depth and span, mm.

    The depth axis is the cluster's thinnest principal direction; in the
    plane across it the box is the minimum-area rectangle. Depth = the box's
    extent along the depth axis; span = the rectangle's diagonal.
    """
    cnt = np.bincount(labels, minlength=k).astype(float)
    safe = np.maximum(cnt, 1)
    mean = np.stack([np.bincount(labels, points[:, j], minlength=k) for j in range(3)], axis=1) / safe[:, None]
    d = points - mean[labels]
    cov = np.zeros((k, 3, 3))
    for a in range(3):
        for b in range(a, 3):
            cov[:, a, b] = cov[:, b, a] = np.bincount(labels, d[:, a] * d[:, b], minlength=k) / safe
    _, vec = np.linalg.eigh(cov)  # ascending eigenvalues: column 0 = thinnest direction
    proj = np.einsum("ni,nij->nj", d, vec[labels])
    order = np.argsort(labels, kind="stable")
    bounds = np.searchsorted(labels[order], np.arange(k + 1))
    depth = np.zeros(k)
    span = np.zeros(k)
    for c in range(k):
        sel = order[bounds[c] : bounds[c + 1]]
        if len(sel) == 0:
            continue
        pc = proj[sel]
        depth[c] = np.ptp(pc[:, 0])
        w, l = _min_rect(pc[:, 1:3])
        span[c] = math.hypot(w, l)
    return depth, span


def plan_thesis(
    samples: Samples,
    camera: CameraModel,
    scene: Scene,
    *,
    seed: int = 0,
    depth_factor: float = 0.8,
    span_factor: float = 0.8,
    max_iter: int = 100,
    k: int | None = None,
) -> tuple[ViewSet, dict]:
    """The thesis's K-means planner. Returns views (sorted by z) and search details.

    ``k`` fixes the number of clusters (no binary search), to compare methods
    at the same view count.
    """
    # scikit-learn costs ~1.3 s to import: only this method needs it.
    try:
        from sklearn.cluster import KMeans
    except ImportError as e:  # the 'plan' extra is not installed
        raise missing_extra("plan", e, what="imgpipe plan --method thesis") from None

    X = features(samples)
    n = len(samples)
    max_depth = depth_factor * camera.dof_mm
    max_span = span_factor * camera.usable_diameter_mm
    fits: dict[int, tuple[bool, np.ndarray, np.ndarray]] = {}

    def run(k: int):
        if k not in fits:
            km = KMeans(n_clusters=k, n_init=1, random_state=seed, max_iter=max_iter).fit(X)
            depth, span = cluster_boxes(samples.points, km.labels_, k)
            fits[k] = (bool(depth.max() <= max_depth and span.max() <= max_span), km.labels_, km.cluster_centers_)
        return fits[k][0]

    area = n * samples.area_per_sample_mm2
    if k is not None:
        k = max(1, min(int(k), n))
        run(k)
    else:
        k_lo = max(1, int(area / camera.usable_area_mm2 / 2))
        k_hi = max(k_lo + 1, int(math.ceil(area / camera.usable_area_mm2)))
        while not run(min(k_hi, n)) and k_hi < n:
            k_lo, k_hi = k_hi, min(n, 2 * k_hi)
        k_hi = min(k_hi, n)
        while k_hi - k_lo > 1:
            mid = (k_lo + k_hi) // 2
            if run(mid):
                k_hi = mid
            else:
                k_lo = mid
        k = k_hi
    _, lab, _ = fits[k]
    cnt = np.bincount(lab, minlength=k)
    live = np.flatnonzero(cnt > 0)
    cen = np.stack([np.bincount(lab, samples.points[:, j], minlength=k) for j in range(3)], axis=1)[live] / cnt[live, None]
    nb = np.stack([np.bincount(lab, samples.normals[:, j], minlength=k) for j in range(3)], axis=1)[live]
    norm = np.linalg.norm(nb, axis=1)
    ok = norm > 1e-9  # a cluster whose normals cancel has no direction
    nb = nb[ok] / norm[ok, None]
    cen, ids = cen[ok], live[ok]
    pos, dirs = cen + camera.focus_mm * nb, -nb
    keep = np.array([r is None for r in scene.view_rejections(pos)], bool)
    pos, dirs, ids = pos[keep], dirs[keep], ids[keep]
    order = np.lexsort((ids, pos[:, 2]))
    info = {"k": int(k), "fits_box_limits": fits[k][0], "kmeans_runs": len(fits), "filtered": int((~keep).sum()), "degenerate": int((~ok).sum())}
    return ViewSet(pos[order], dirs[order], ids[order], n_candidates=int(k), n_rejected=int((~keep).sum())), info
