"""Covering lattices (imgpipe.plan.covering, cover.lattice_views) against geometry computed independently.

On a sphere the covering radius of a set of view axes is known exactly: the largest geodesic
distance from a point of the sphere to its nearest axis is reached at a vertex of their
spherical Voronoi diagram (scipy.spatial.SphericalVoronoi), so no sampling is involved.
"""

import math

import numpy as np
import pytest
from scipy.spatial import SphericalVoronoi, cKDTree

import shapes
from imgpipe.plan.cover import _lattice as cover_lattice
from imgpipe.plan.coverage import Scene, coverage_matrix
from imgpipe.plan.covering import lloyd_soft
from imgpipe.geometry.camera import CameraModel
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
        monkeypatch.setattr(cover_lattice, "SOFT_MIN_PTS", 10**9)
    p, d, _ = cover_lattice.lattice_views(s, CAM, k, seed=0, iters=16, subset=np.ones(len(s), bool))
    return p, d


def testlloyd_hard_soft_is_deterministic_and_keeps_a_single_centre():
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
    assert len(s) >= cover_lattice.SOFT_MIN_PTS * k  # the soft rounds run here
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


def _delaunay_degrees(aim: np.ndarray) -> np.ndarray:
    """Neighbour counts of the aim points' spherical Delaunay triangulation (their convex hull)."""
    from scipy.spatial import ConvexHull

    u = aim / np.linalg.norm(aim, axis=1, keepdims=True)
    return np.bincount(np.unique(np.sort(ConvexHull(u).simplices[:, [0, 1, 1, 2, 0, 2]].reshape(-1, 2), axis=1), axis=0).ravel(),
                       minlength=len(u))


@pytest.fixture(scope="module")
def big_sphere():
    """The 3e6 mm^2 evidence sphere at 100 mm^2 per sample (~29k samples) and its features."""
    mesh = shapes.sphere()
    s = poisson_disk(mesh, 100.0, seed=0)
    return mesh, s, np.hstack([s.points, CAM.usable_radius_mm * s.normals])


def test_chain_reaches_every_size_and_the_icosahedral_sizes_exactly():
    from imgpipe.plan.covering import _REFINE, _chain

    costs = []
    for k in range(100, 701):
        cost, steps = _chain(k, 12)
        sizes = [n for _, n in reversed(steps)] + [k]
        # Replay: every step refines its coarse lattice, and the cost counts what is added or dropped.
        added = abs(sizes[0] - 12) + sum(abs(_REFINE[how][0] * n - _REFINE[how][1] - m)
                                         for (how, n), m in zip(reversed(steps), sizes[1:]))
        assert added == cost and sizes == sorted(sizes) and sizes[0] <= 14
        costs.append(cost)
    assert max(costs) <= 6 and np.mean(costs) < 3
    # Icosahedral lattices (10 T + 2 cells, T = h^2 + hk + k^2): 32 (T 3), 42, 122, 162, 482, 642.
    for k in (32, 42, 92, 122, 162, 272, 362, 482, 642):
        assert _chain(k, 12)[0] == 0


def test_cell_edges_are_the_spherical_delaunay_edges(big_sphere):
    from scipy.spatial import ConvexHull

    from imgpipe.plan.covering import _cell_edges, lloyd_hard

    _, s, X = big_sphere
    rng = np.random.default_rng(3)
    for k in (40, 122):
        cen = lloyd_hard(X, X[rng.choice(len(X), k, replace=False)].copy(), 30)
        u = cen[:, :3] / np.linalg.norm(cen[:, :3], axis=1, keepdims=True)
        tri = ConvexHull(u).simplices
        truth = {tuple(sorted(e)) for t in tri for e in ((t[0], t[1]), (t[1], t[2]), (t[0], t[2]))}
        got = {tuple(e) for e in _cell_edges(X, cen).tolist()}
        assert len(got) == len(truth) == 3 * k - 6
        # Where they differ, the quad is near-cocircular: both diagonals nearly meet Delaunay's
        # criterion (the angles facing an edge sum to at most 180 deg).
        nb = {i: set() for i in range(k)}
        for a, b in got:
            nb[a].add(b)
            nb[b].add(a)
        for a, b in got - truth:
            r, t = sorted(nb[a] & nb[b])
            ang = lambda o: math.degrees(math.acos(np.dot(u[a] - u[o], u[b] - u[o]) / np.linalg.norm(u[a] - u[o]) / np.linalg.norm(u[b] - u[o])))  # noqa: E731
            assert ang(r) + ang(t) < 180 + 12
        assert len(got ^ truth) <= 0.05 * len(truth)


def test_refined_start_gives_a_sphere_lattice_its_twelve_pentagons_only(big_sphere):
    """Euler: a triangulated sphere has sum(6 - degree) = 12, so 12 pentagons and no other defect is
    the ideal; Lloyd from a dart-throwing spread keeps a hundred or more defects, and its holes."""
    from imgpipe.plan.covering import lloyd_hard, refined_start

    mesh, s, X = big_sphere
    r = math.sqrt(mesh.area / (4 * math.pi))
    for k, seed in ((122, 0), (482, 0), (482, 1)):
        c = refined_start(X, k, np.random.default_rng(seed))
        assert c.shape == (k, 6)
        c = lloyd_hard(X, c, 16)
        deg = _delaunay_degrees(c[:, :3])
        assert (deg == 5).sum() >= 12 and np.abs(6 - deg).sum() <= 12 + 8, np.bincount(deg)
    # Through lattice_views (Lloyd, pushes), against the dart-throwing start, at 482 cells.
    k = 482
    assert len(s) >= cover_lattice.SOFT_MIN_PTS * k and k >= cover_lattice.REFINE_MIN_CELLS
    p, d, _ = cover_lattice.lattice_views(s, CAM, k, seed=0, iters=16, subset=np.ones(len(s), bool), closed=True)
    p0, d0, _ = cover_lattice.lattice_views(s, CAM, k, seed=0, iters=16, subset=np.ones(len(s), bool))
    deg, deg0 = _delaunay_degrees(p), _delaunay_degrees(p0)
    assert np.abs(6 - deg).sum() < 0.5 * np.abs(6 - deg0).sum()
    # Covered area, on fresh samples: the defects' holes are gone (measured: 99.70 vs 98.99 %).
    fresh = uniform_samples(mesh, 100_000, seed=11)
    cov = lambda p, d: (np.asarray(coverage_matrix(fresh, p, d, CAM, Scene(mesh)).sum(axis=0)).ravel() > 0).mean()  # noqa: E731
    assert cov(p, d) >= 0.996 > 0.993 > cov(p0, d0)
    # And the exact largest hole (the farthest Voronoi corner) is smaller.
    assert _corner_distances(p + CAM.focus_mm * d, r).max() < _corner_distances(p0 + CAM.focus_mm * d0, r).max()


def test_only_smooth_closed_parts_get_the_refined_start(monkeypatch):
    """The refinement's cell counts (4n - 6, 3n - 4) hold on a closed genus-0 surface without sharp
    edges: a sphere gets it; the same sphere on a table (a dome: open) and a closed cylinder (sharp
    rims, where the feature-space cells stop as at a boundary) do not."""
    import trimesh

    from imgpipe.plan import CoverParams, plan_mesh
    from imgpipe.plan.coverage import Plane

    calls = []
    real = cover_lattice.refined_start
    monkeypatch.setattr(cover_lattice, "refined_start", lambda X, k, rng: calls.append(k) or real(X, k, rng))
    fast = CoverParams(selection="greedy", lns_windows=0)
    sphere = shapes.sphere(area_mm2=7e5, subdivisions=4)
    dome = shapes.sphere(area_mm2=1.4e6, subdivisions=4)
    for mesh, kw, refined in ((sphere, {}, True), (dome, {"table": Plane((0, 0, 0), (0, 0, 1))}, False),
                              (trimesh.creation.cylinder(radius=170, height=500, sections=64), {}, False)):
        calls.clear()
        res = plan_mesh(mesh, seed=0, order=False, params=fast, **kw)
        assert res.lower_bound * 1.25 >= cover_lattice.REFINE_MIN_CELLS  # lattices big enough for it
        assert bool(calls) == refined, (kw, calls)
        assert res.verified >= 0.995


def test_refined_start_declines_a_part_whose_cells_do_not_triangulate_a_closed_surface(big_sphere):
    """On a long thin capsule (r 120 mm, 3.2 m) a dozen cells form a chain, not a triangulation
    (11 edges, not 3 x 12 - 6 = 30): refined_start returns None and the lattice keeps its
    dart-throwing start (refined anyway, that part's plan took 493 views instead of 408)."""
    import trimesh

    from imgpipe.plan.covering import refined_start

    cap = trimesh.creation.capsule(height=3000, radius=120, count=[48, 48])
    s = poisson_disk(cap, 200.0, seed=0)
    X = np.hstack([s.points, CAM.usable_radius_mm * s.normals])
    assert refined_start(X, 160, np.random.default_rng(0)) is None
    _, _, Xs = big_sphere
    assert refined_start(Xs, 160, np.random.default_rng(0)).shape == (160, 6)
