"""Covering lattices (imgpipe.plan.covering, cover.lattice_views) against geometry computed independently.

On a sphere the covering radius of a set of view axes is known exactly: the largest geodesic
distance from a point of the sphere to its nearest axis is reached at a vertex of their
spherical Voronoi diagram (scipy.spatial.SphericalVoronoi), so no sampling is involved.
"""

import math

import numpy as np
import pytest
from scipy.spatial import SphericalVoronoi, cKDTree

from imgpipe.plan import cover, shapes
from imgpipe.plan.coverage import Scene, coverage_matrix
from imgpipe.plan.covering import lloyd_soft
from imgpipe.plan.optics import CameraModel
from imgpipe.plan.sample import poisson_disk
from imgpipe.plan.verify import uniform_samples

CAM = CameraModel()


def _corner_distances(aim: np.ndarray, r: float) -> np.ndarray:
    """Geodesic distance (mm) from every spherical Voronoi vertex of the aim points to its nearest aim point."""
    u = aim / np.linalg.norm(aim, axis=1, keepdims=True)
    sv = SphericalVoronoi(u, radius=1.0)
    d, _ = cKDTree(u).query(sv.vertices)
    return r * 2 * np.arcsin(np.clip(d / 2, 0, 1))


@pytest.fixture(scope="module")
def small_sphere():
    # ~60 footprints' worth of area (r 185 mm), ~45 samples per cell at k = 1.3 x the area bound.
    mesh = shapes.sphere(area_mm2=60 * CAM.usable_area_mm2, subdivisions=4)
    s = poisson_disk(mesh, CAM.usable_area_mm2 / 60, seed=0)
    return mesh, s, math.sqrt(mesh.area / (4 * math.pi))


def _lattice(s, k, monkeypatch=None, soft=True):
    if not soft:
        monkeypatch.setattr(cover, "SOFT_MIN_PTS", 10**9)
    p, d, _ = cover.lattice_views(s, CAM, k, seed=0, iters=16, subset=np.ones(len(s), bool))
    return p, d


def test_lloyd_soft_is_deterministic_and_keeps_a_single_centre():
    rng = np.random.default_rng(2)
    X = rng.uniform(size=(500, 3))
    c0 = X[:7].copy()
    a = lloyd_soft(X, c0, iters=12, width=0.05, relax=1.8)
    b = lloyd_soft(X, c0, iters=12, width=0.05, relax=1.8)
    assert np.array_equal(a, b)
    assert np.array_equal(c0, X[:7])  # the input is not modified
    one = lloyd_soft(X, X[:1], iters=3, width=0.05)
    assert np.array_equal(one, X[:1])


def test_soft_lattice_has_smaller_exact_covering_radius_on_a_sphere(small_sphere, monkeypatch):
    mesh, s, r = small_sphere
    lb = mesh.area / CAM.usable_area_mm2
    k = int(math.ceil(1.3 * lb))
    assert len(s) >= cover.SOFT_MIN_PTS * k  # the soft rounds run here
    p, d = _lattice(s, k)
    soft = _corner_distances(p + CAM.focus_mm * d, r)
    p0, d0 = _lattice(s, k, monkeypatch, soft=False)
    hard = _corner_distances(p0 + CAM.focus_mm * d0, r)
    assert len(p) == len(p0) == k
    # A regular lattice has its cell corners equally close; a hexagon of this cell area has its
    # corners at sqrt(2 A / (3 sqrt 3)).
    hexa = math.sqrt(2 * (mesh.area / k) / (3 * math.sqrt(3)))
    assert soft.mean() < hard.mean()
    assert soft.max() <= hard.max() + 0.5
    assert soft.mean() < 1.05 * hexa
    # The aim points lie under the sphere by the cell's mean sag (its mean depth is at the
    # standoff), at most the sag R^2 / 2r of a footprint's rim.
    depth = r - np.linalg.norm(p + CAM.focus_mm * d, axis=1)
    assert (depth > 0).all() and depth.max() < CAM.usable_radius_mm**2 / (2 * r)


def test_exact_covering_radius_decides_coverage_on_a_sphere(small_sphere):
    # Ground truth for what the coverage model does with a lattice: a fresh sample is covered
    # exactly when it lies within the cap one view covers (geodesic radius found from the model
    # itself on one view), and the largest distance to the nearest aim point over the fresh
    # samples approaches the exact covering radius from below.
    mesh, s, r = small_sphere
    k = int(math.ceil(1.3 * mesh.area / CAM.usable_area_mm2))
    p, d = _lattice(s, k)
    aim = p + CAM.focus_mm * d
    u = aim / np.linalg.norm(aim, axis=1, keepdims=True)
    fresh = uniform_samples(mesh, 40000, seed=7)
    f = fresh.points / np.linalg.norm(fresh.points, axis=1, keepdims=True)
    dist, _ = cKDTree(u).query(f)
    geo = r * 2 * np.arcsin(dist / 2)
    exact = _corner_distances(aim, r).max()
    assert geo.max() <= exact + 1e-6
    assert geo.max() > exact - 3.0  # 40,000 samples over 0.43 m^2: spacing ~3.3 mm
    hit = np.asarray(coverage_matrix(fresh, p, d, CAM, Scene(mesh)).sum(axis=0)).ravel() > 0
    # The cap, from the optics alone: a point at angle t from a radial axis whose aim point lies
    # delta under the sphere is seen at depth s - delta + r (1 - cos t), off the axis by r sin t;
    # the usable cone reaches it while r sin t <= tan_a * depth.
    delta = float(np.mean(r - np.linalg.norm(aim, axis=1)))
    t = np.linspace(0.0, 0.5, 200001)
    inside = r * np.sin(t) <= CAM.tan_half_angle * (CAM.focus_mm - delta + r * (1 - np.cos(t)))
    cap = r * t[np.flatnonzero(~inside)[0]]
    cap_lo, cap_hi = geo[hit].max(), geo[~hit].min()  # the farthest covered, the nearest uncovered
    assert abs(cap_lo - cap) < 1.0 and abs(cap_hi - cap) < 1.0
    # So coverage is decided by the geodesic distance to the nearest aim point, and the exact
    # corner distances decide whether a lattice covers the sphere (this one has holes).
    assert not hit.all() and exact > cap + 1.0
