"""Camera model, sampling and the coverage model, against geometry computed independently."""

import math

import numpy as np
import pytest
import trimesh

from imgpipe.geometry.camera import CameraModel
from imgpipe.plan.coverage import Box, Plane, Scene, coverage_matrix
from imgpipe.plan.sample import greedy_independent, poisson_disk


# ----------------------------------------------------------------- camera

def test_camera_defaults_reproduce_thesis_numbers():
    c = CameraModel()
    w, h = c.footprint_mm
    assert w == pytest.approx(36 * 300 / 70) and h == pytest.approx(24 * 300 / 70)
    assert round(w) == 154 and math.floor(h) == 102
    # Thin-lens DOF, recomputed from the textbook magnification form 2 N c (m + 1) / m^2
    # (valid when s << H), m = f / (s - f).
    m = 70 / (300 - 70)
    approx = 2 * 22 * 0.032 * (m + 1) / m**2
    assert c.dof_mm == pytest.approx(approx, rel=0.01)
    assert 19 < c.dof_mm < 21
    assert c.near_mm < 300 < c.far_mm
    assert c.usable_diameter_mm == pytest.approx(0.95 * h)
    cx, cy, r = c.mask_circle_px()
    assert (cx, cy) == (3119.5, 2079.5)
    # r in px = usable radius * px per mm on the plane at the standoff.
    assert r == pytest.approx(c.usable_radius_mm * 6240 / w, abs=0.1)


def test_camera_rejects_nonsense():
    with pytest.raises(ValueError):
        CameraModel(focus_mm=50)  # inside the focal length
    with pytest.raises(ValueError):
        CameraModel(usable_fraction=1.5)
    with pytest.raises(ValueError):
        CameraModel(focus_mm=20000)  # beyond the hyperfocal distance


# ----------------------------------------------------------------- sampling

def test_greedy_independent_matches_sequential_dart_throwing():
    rng = np.random.default_rng(3)
    pts = rng.uniform(0, 100, (3000, 3))
    got = greedy_independent(pts, 7.0)
    from scipy.spatial import cKDTree

    t = cKDTree(pts)
    blocked = np.zeros(len(pts), bool)
    ref = []
    for i in range(len(pts)):
        if not blocked[i]:
            ref.append(i)
            blocked[t.query_ball_point(pts[i], 7.0)] = True
    assert np.array_equal(got, np.array(ref))


def test_poisson_disk_density_spacing_and_thin_parts():
    disc = trimesh.creation.cylinder(radius=100, height=2, sections=96)
    s = poisson_disk(disc, 100.0, seed=1)
    assert len(s) == pytest.approx(disc.area / 100, rel=0.08)
    top = s.normals[:, 2] > 0.9
    bottom = s.normals[:, 2] < -0.9
    # Both faces of a 2 mm plate get their share (3-D dart throwing would starve one).
    cap = math.pi * 100**2
    assert top.sum() == pytest.approx(cap / s.area_per_sample_mm2, rel=0.1)
    assert bottom.sum() == pytest.approx(cap / s.area_per_sample_mm2, rel=0.1)
    from scipy.spatial import cKDTree

    d, _ = cKDTree(s.points[top]).query(s.points[top], k=2)
    assert d[:, 1].min() >= s.spacing_mm - 1e-9
    again = poisson_disk(disc, 100.0, seed=1)
    assert np.array_equal(s.points, again.points)
    assert not np.array_equal(s.points, poisson_disk(disc, 100.0, seed=2).points)


@pytest.mark.parametrize("mesh", [trimesh.creation.icosphere(4, 50.0), trimesh.creation.cylinder(5, 40, sections=64),
                                  trimesh.creation.annulus(3, 10, 2, sections=200), trimesh.creation.box((10, 20, 30))],
                         ids=["sphere", "cylinder", "annulus", "box"])
def test_surface_draws_are_trimesh_draws_bit_for_bit(mesh):
    from imgpipe.plan.sample import surface_draws

    for seed, count in ((0, 1), (1, 7), (2, 5000)):
        want, wf = trimesh.sample.sample_surface(mesh, count, seed=np.random.default_rng(seed))
        got, gf = surface_draws(mesh, count, np.random.default_rng(seed))
        assert np.array_equal(gf, wf) and np.array_equal(got, want)


def test_bucketed_face_search_is_searchsorted():
    from imgpipe.plan.sample import _first_at_least

    rng = np.random.default_rng(0)
    for _ in range(100):
        # Face areas spread over many orders of magnitude, some zero, some draws exactly on a boundary.
        w = rng.exponential(size=int(rng.integers(1, 3000))) ** rng.uniform(1, 8)
        w[rng.random(len(w)) < 0.1] = 0.0
        wc = np.cumsum(w)
        u = rng.random(4000) * wc[-1]
        u[:10] = wc[rng.integers(0, len(wc), 10)]
        assert np.array_equal(_first_at_least(wc, u), np.searchsorted(wc, u))


# ----------------------------------------------------------------- coverage

@pytest.fixture(scope="module")
def slab():
    """A 600 x 600 x 20 mm slab, top face at z = 10."""
    m = trimesh.creation.box(extents=(600, 600, 20))
    return m, poisson_disk(m, 50.0, seed=0)


def _top(s):
    return s.normals[:, 2] > 0.99


def test_straight_down_view_covers_exactly_the_circle(slab):
    m, s = slab
    cam = CameraModel()
    pos = np.array([[12.0, -7.0, 10 + 300.0]])
    cov = coverage_matrix(s, pos, np.array([[0, 0, -1.0]]), cam, Scene(m))
    got = np.zeros(len(s), bool)
    got[cov.indices] = True
    r = np.hypot(s.points[:, 0] - 12, s.points[:, 1] + 7)
    want = _top(s) & (r <= cam.usable_radius_mm)
    assert np.array_equal(got, want)
    assert want.sum() > 100


def test_depth_of_field_band(slab):
    m, s = slab
    cam = CameraModel()
    down = np.array([[0, 0, -1.0]])
    inside = 10 + cam.far_mm - 1.0
    outside = 10 + cam.far_mm + 1.0
    c_in = coverage_matrix(s, np.array([[0, 0, inside]]), down, cam, Scene(m))
    c_out = coverage_matrix(s, np.array([[0, 0, outside]]), down, cam, Scene(m))
    assert c_in.nnz > 100 and c_out.nnz == 0
    # Farther away the cone is wider: radius grows with depth.
    r = np.hypot(*s.points[c_in.indices, :2].T)
    assert r.max() > cam.usable_radius_mm


def test_incidence_limit(slab):
    m, s = slab
    cam = CameraModel()
    for tilt, expect in ((40.0, True), (50.0, False)):
        t = math.radians(tilt)
        back = np.array([math.sin(t), 0, math.cos(t)])
        pos = np.array([0, 0, 10.0]) + 300 * back
        cov = coverage_matrix(s, pos[None], -back[None], cam, Scene(m))
        assert (cov.nnz > 0) == expect, tilt
        if cov.nnz:
            v = pos - s.points[cov.indices]
            inc = np.degrees(np.arccos(v[:, 2] / np.linalg.norm(v, axis=1)))
            assert inc.max() <= 45.0


def test_occlusion_by_mesh_and_fixture(slab):
    m, s = slab
    cam = CameraModel()
    # A post standing on the slab between camera and surface shadows part of the view.
    post = trimesh.creation.box(extents=(30, 30, 100))
    post.apply_translation((0, 0, 10 + 150))
    both = trimesh.util.concatenate([m, post])
    pos, down = np.array([[0, 0, 310.0]]), np.array([[0, 0, -1.0]])
    free = coverage_matrix(s, pos, down, cam, Scene(m))
    shadowed = coverage_matrix(s, pos, down, cam, Scene(both))
    lost = np.setdiff1d(free.indices, shadowed.indices)
    assert len(lost) > 5
    # Lost = exactly the samples whose segment to the camera crosses the post (slab test).
    lo, hi = np.array([-15, -15, 110.0]), np.array([15, 15, 210.0])
    p = s.points[free.indices]
    d = pos - p
    with np.errstate(divide="ignore", invalid="ignore"):
        t1, t2 = (lo - p) / d, (hi - p) / d
    tmin = np.nanmax(np.minimum(t1, t2), axis=1)
    tmax = np.nanmin(np.maximum(t1, t2), axis=1)
    crosses = (tmax >= max(0, 0)) & (tmin <= tmax) & (tmin <= 1)
    assert np.array_equal(np.sort(free.indices[crosses]), np.sort(lost))
    # The same post as a fixture box shadows the same samples.
    fx = Scene(m, fixtures=(Box((-15, -15, 110), (15, 15, 210)),))
    assert np.array_equal(coverage_matrix(s, pos, down, cam, fx).indices, shadowed.indices)


def test_table_plane_excludes_samples_and_views(slab):
    m, s = slab
    sc = Scene(m, table=Plane((0, 0, -10), (0, 0, 1)), clearance_mm=50)
    ins = sc.inspectable(s.points)
    assert not ins[s.normals[:, 2] < -0.99].any()  # the bottom face rests on the table
    assert ins[_top(s)].all()
    rej = sc.view_rejections(np.array([[0, 0, 400.0], [0, 0, 20.0], [0, 0, -300.0]]))
    assert rej[0] is None and rej[1] and rej[2]


# ----------------------------------------------------------------- fast paths agree with the slow references

def _convex_test_meshes():
    inverted = trimesh.creation.icosphere(2)
    inverted.invert()
    opened = trimesh.creation.icosphere(2)
    opened.update_faces(np.arange(1, len(opened.faces)))
    two = trimesh.util.concatenate([trimesh.creation.box(), trimesh.creation.box().apply_translation((3, 0, 0))])
    dented = trimesh.creation.icosphere(2)
    v = dented.vertices.copy()
    v[0] *= 0.8  # one vertex pushed in: locally concave
    dented = trimesh.Trimesh(v, dented.faces, process=False)
    return {
        "sphere": trimesh.creation.icosphere(3),
        "box": trimesh.creation.box(extents=(3, 2, 1)),
        "cylinder": trimesh.creation.cylinder(radius=5, height=1, sections=64),
        "capsule": trimesh.creation.capsule(),
        "torus": trimesh.creation.torus(10, 3),
        "annulus": trimesh.creation.annulus(5, 10, 3),
        "inverted": inverted,
        "open": opened,
        "two boxes": two,
        "dented": dented,
    }


def test_convexity_shortcut_agrees_with_trimesh():
    from imgpipe.plan.coverage import _closed_convex

    for name, m in _convex_test_meshes().items():
        assert _closed_convex(m.copy()) == bool(m.is_watertight and m.is_convex), name


def test_nearest_centre_tracking_is_exact():
    """The bounded search returns the KD-tree's nearest centre at every call while the centres move."""
    from scipy.spatial import cKDTree

    from imgpipe.plan.covering import NearestCentre

    rng = np.random.default_rng(5)
    X = rng.uniform(0, 1000, (6000, 6))
    for k in (1, 5, 300):
        cen = X[rng.choice(len(X), k, replace=False)].copy()
        near = NearestCentre(X)
        for step in (0.0, 40.0, 40.0, 5.0, 1.0, 80.0, 0.0, 2.0):
            cen += rng.normal(scale=step, size=cen.shape) * (rng.random((k, 1)) < 0.5)
            dist, lab = near(cen)
            d_ref, l_ref = cKDTree(cen).query(X)
            assert np.array_equal(lab, l_ref), (k, step)
            assert np.allclose(dist, d_ref, rtol=0, atol=1e-9)
