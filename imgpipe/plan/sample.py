"""Even (Poisson-disk) surface samples: the unit of coverage.

Dart throwing over dense uniform samples: candidates from
:func:`surface_draws` (trimesh's ``sample_surface`` draw for draw) are accepted in random order unless an
accepted point lies within the disk radius. The sequential greedy rule is
evaluated in vectorised rounds (a point is accepted when no undecided
neighbour precedes it), which gives exactly the sequential result.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import numpy as np
import trimesh
from scipy.spatial import cKDTree

__all__ = ["Samples", "poisson_disk", "greedy_independent", "surface_draws"]

#: Random sequential addition of disks of radius r/2 (min distance r) saturates
#: at about 0.70 / r^2 points per unit area; with 4x oversampling it reaches ~0.48 (measured).
_OVERSAMPLE = 4
_DENSITY_COEF = 0.48


@dataclass(frozen=True)
class Samples:
    """Surface samples in the mesh frame.

    points : (n, 3) mm; normals : (n, 3) unit outward face normals;
    faces : (n,) face index; spacing_mm : the Poisson-disk radius;
    area_per_sample_mm2 : mesh area / n.
    """

    points: np.ndarray
    normals: np.ndarray
    faces: np.ndarray
    spacing_mm: float
    area_per_sample_mm2: float

    def __len__(self) -> int:
        return len(self.points)

    @functools.cached_property
    def columns(self) -> tuple[np.ndarray, np.ndarray]:
        """(points, normals) as contiguous (3, n) arrays: 1-D gathers by coordinate cost far less
        than gathering (n, 3) rows; made once per sample set (a check set serves many calls)."""
        return np.ascontiguousarray(self.points.T), np.ascontiguousarray(self.normals.T)

    def subset(self, keep: np.ndarray) -> "Samples":
        return Samples(self.points[keep], self.normals[keep], self.faces[keep], self.spacing_mm, self.area_per_sample_mm2)


def greedy_independent(points: np.ndarray, radius: float, normals: np.ndarray | None = None) -> np.ndarray:
    """Indices of points kept by sequential dart throwing in index order.

    A point is kept when no earlier kept point lies within ``radius``. With
    ``normals``, only points whose normals differ by less than 90 deg conflict,
    so the two faces of a thin plate are sampled independently.
    """
    n = len(points)
    # The sliding-midpoint tree builds faster and finds the same pairs, each once with i < j.
    pairs = cKDTree(points, balanced_tree=False).query_pairs(radius, output_type="ndarray")
    i, j = np.ascontiguousarray(pairs[:, 0]), np.ascontiguousarray(pairs[:, 1])
    if normals is not None and len(pairs):
        # asarray: a trimesh TrackedArray makes every operation slow.
        nx, ny, nz = (np.ascontiguousarray(np.asarray(normals)[:, c]) for c in range(3))
        same = nx[i] * nx[j] + ny[i] * ny[j] + nz[i] * nz[j] > 0  # by column: far cheaper than row gathers
        i, j = i[same], j[same]
    state = np.zeros(n, np.int8)  # 0 undecided, 1 kept, -1 rejected
    if len(i) == 0:
        return np.arange(n)
    while True:
        und = state == 0
        if not und.any():
            break
        live = und[i] & und[j]
        blocked = np.zeros(n, bool)
        blocked[j[live]] = True  # an undecided earlier neighbour exists
        accept = und & ~blocked
        state[accept] = 1
        rej = np.zeros(n, bool)
        rej[j[accept[i]]] = True
        rej[i[accept[j]]] = True
        state[rej & (state == 0)] = -1
        i, j = i[live], j[live]  # pairs with a decided end can no longer block
    return np.flatnonzero(state == 1)


def surface_draws(mesh: trimesh.Trimesh, count: int, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """``count`` points uniform by area on ``mesh`` (mesh frame, mm) and their face indices.

    The same draws from ``rng``, and the same points bit for bit, as
    ``trimesh.sample.sample_surface(mesh, count, seed=rng)``, in a third of its time: the face
    search by area buckets (:func:`_first_at_least`), the points coordinate by coordinate.
    """
    V = np.asarray(mesh.vertices, np.float64).view(np.ndarray)
    F = np.asarray(mesh.faces, np.int64).view(np.ndarray)
    wc = np.cumsum(np.asarray(mesh.area_faces).view(np.ndarray))
    fi = _first_at_least(wc, rng.random(count) * wc[-1])
    r = rng.random((count, 2, 1))
    r[r.sum(axis=1).reshape(-1) > 1.0] -= 1.0  # a point of the parallelogram's far half, folded back
    r = np.abs(r)
    r1, r2 = r[:, 0, 0], r[:, 1, 0]
    fa, fb, fc = F[fi, 0], F[fi, 1], F[fi, 2]
    pts = np.empty((count, 3))
    for c in range(3):
        col = np.ascontiguousarray(V[:, c])
        o = col[fa]
        pts[:, c] = ((col[fb] - o) * r1 + (col[fc] - o) * r2) + o  # trimesh's order of operations
    return pts, fi


def _first_at_least(wc: np.ndarray, u: np.ndarray) -> np.ndarray:
    """``np.searchsorted(wc, u)`` (the first index with ``wc[i] >= u``) for ascending ``wc``.

    A binary search per draw mispredicts a branch at every level; here each draw starts at the
    first face of its bucket (2 buckets per face, found by one search of the sorted bucket
    edges) and steps forward, a few steps at most where faces are of similar size; the rare
    draw still short after six steps is searched.
    """
    n = len(wc)
    total = float(wc[-1]) if n else 0.0
    if n < 64 or not total > 0:
        return np.searchsorted(wc, u)
    scale = 2 * n / total
    edges = np.arange(2 * n) / scale
    b = np.minimum((u * scale).astype(np.int64), 2 * n - 1)
    b -= edges[b] > u  # rounding: the bucket's edge must not lie above the draw
    i = np.searchsorted(wc, edges)[b]
    act = np.flatnonzero(wc[i] < u)
    for _ in range(6):
        if not len(act):
            return i
        i[act] += 1
        act = act[wc[i[act]] < u[act]]
    i[act] = np.searchsorted(wc, u[act])
    return i


def poisson_disk(mesh: trimesh.Trimesh, area_per_point_mm2: float = 100.0, *, seed: int = 0) -> Samples:
    """About one sample per ``area_per_point_mm2`` of surface, evenly spread.

    Parameters
    ----------
    mesh : watertight or open surface, mm.
    area_per_point_mm2 : target surface area per sample, mm^2 (the thesis: 100).
    seed : sampling seed; the same seed gives the same samples.
    """
    target = max(8, int(round(mesh.area / area_per_point_mm2)))
    radius = math.sqrt(_DENSITY_COEF * area_per_point_mm2)
    rng = np.random.default_rng(seed)
    pts, fidx = surface_draws(mesh, target * _OVERSAMPLE, rng)
    fn = np.asarray(mesh.face_normals)
    keep = greedy_independent(pts, radius, fn[fidx])
    pts, fidx = pts[keep], fidx[keep]
    normals = fn[fidx]
    return Samples(
        points=np.ascontiguousarray(pts, dtype=np.float64),
        normals=np.ascontiguousarray(normals, dtype=np.float64),
        faces=fidx.astype(np.int64),
        spacing_mm=radius,
        area_per_sample_mm2=float(mesh.area) / max(1, len(pts)),
    )
