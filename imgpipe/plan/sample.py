"""Even (Poisson-disk) surface samples: the unit of coverage.

Dart throwing over dense uniform samples: candidates from
:func:`trimesh.sample.sample_surface` are accepted in random order unless an
accepted point lies within the disk radius. The sequential greedy rule is
evaluated in vectorised rounds (a point is accepted when no undecided
neighbour precedes it), which gives exactly the sequential result.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import trimesh
from scipy.spatial import cKDTree

__all__ = ["Samples", "poisson_disk", "greedy_independent"]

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
    pts, fidx = trimesh.sample.sample_surface(mesh, target * _OVERSAMPLE, seed=rng)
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
