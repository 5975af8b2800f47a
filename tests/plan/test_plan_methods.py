"""cover and thesis on small versions of the evidence meshes: coverage checked independently."""

import json

import numpy as np
import pytest

from imgpipe.plan import CameraModel, CoverParams, plan_mesh
import shapes
from imgpipe.plan.coverage import Scene, coverage_curve, coverage_fraction, coverage_matrix
from imgpipe.plan.sample import poisson_disk
from imgpipe.plan.thesis import cluster_boxes, features, plan_thesis


@pytest.fixture(scope="module")
def small_sphere():
    return shapes.sphere(3e5, subdivisions=4)  # r = 154.5 mm, bound = 40 views


@pytest.fixture(scope="module")
def bracket():
    return shapes.l_bracket()


def _independent_coverage(res, mesh, seed=99, area=50.0):
    """Coverage of the plan's views on fresh, denser samples (not the ones it planned on)."""
    d = poisson_disk(mesh, area, seed=seed)
    cov = coverage_matrix(d, res.views.positions, res.views.directions, res.camera, Scene(mesh))
    return coverage_fraction(cov)


def test_cover_on_sphere_reaches_target_near_the_bound(small_sphere):
    res = plan_mesh(small_sphere, seed=0, order=False)
    assert res.coverage >= 0.99
    # Recompute on the plan's own samples with a fresh coverage matrix.
    cov = coverage_matrix(res.samples, res.views.positions, res.views.directions, res.camera, Scene(res.mesh))
    assert coverage_fraction(cov) == pytest.approx(res.coverage)
    assert _independent_coverage(res, small_sphere) >= 0.98
    # The plan's own check on fresh samples 4x denser holds the target; the ILP's LP bound is below the count.
    assert res.verified >= 0.995
    assert res.verified_samples >= 3.9 * res.inspectable.sum()
    if res.views.lp_bound == res.views.lp_bound:
        assert res.views.lp_bound <= res.n_views + 1e-6
    assert res.lower_bound == pytest.approx(small_sphere.area / CameraModel().usable_area_mm2, rel=0.02)
    assert res.n_views <= 1.45 * res.lower_bound
    # Views sit at the standoff from the footprint's mean surface (a cap's centroid lies below the
    # sphere by < 5 mm here), looking along the inward normal (sphere at the origin).
    r = np.linalg.norm(res.views.positions, axis=1)
    assert np.all((r > 154.5 + 300 - 6) & (r < 154.5 + 300 + 0.5))
    radial = res.views.positions / r[:, None]
    assert np.all(np.einsum("ij,ij->i", radial, res.views.directions) < -0.999)


def test_cover_beats_thesis_on_concave_part_at_the_same_view_count(bracket):
    cover = plan_mesh(bracket, seed=0, order=False)
    assert cover.coverage >= 0.99
    assert _independent_coverage(cover, bracket) >= 0.97
    s, cam, sc = cover.samples, cover.camera, Scene(bracket)
    curve = coverage_curve(cover.cov)
    assert curve[-1] == pytest.approx(cover.coverage) and np.all(np.diff(curve) >= 0)
    for k in (cover.n_views // 2, cover.n_views):
        views, info = plan_thesis(s, cam, sc, seed=0, k=k)
        thesis_cov = coverage_fraction(coverage_matrix(s, views.positions, views.directions, cam, sc))
        # cover's best k views: the plan's own (k = all) or a plan for that budget (--max-views k).
        ours = curve[k - 1] if k == cover.n_views else plan_mesh(bracket, seed=0, order=False, params=CoverParams(max_views=k)).coverage
        assert ours > thesis_cov, k
    # And the thesis needs many more views to meet its own box criterion.
    full = plan_mesh(bracket, method="thesis", seed=0, order=False)
    assert full.n_views > 1.5 * cover.n_views


def test_thesis_features_and_boxes():
    s = poisson_disk(shapes.cube(6 * 200.0**2), 100.0, seed=0)
    X = features(s)
    assert X.shape == (len(s), 6)
    assert np.allclose(X[:, :3].min(axis=0), -1) and np.allclose(X[:, :3].max(axis=0), 1)
    # Two clusters = two faces of a 200 mm cube: PCA box depth 0, span = face diagonal.
    top = s.normals[:, 2] > 0.9
    bottom = s.normals[:, 2] < -0.9
    pts = np.vstack([s.points[top], s.points[bottom]])
    lab = np.r_[np.zeros(top.sum(), int), np.ones(bottom.sum(), int)]
    depth, span = cluster_boxes(pts, lab, 2)
    assert np.allclose(depth, 0, atol=1e-6)
    assert np.allclose(span, 200 * np.sqrt(2), rtol=0.05)


def test_thesis_box_criterion_holds_and_views_are_z_sorted(bracket):
    res = plan_mesh(bracket, method="thesis", seed=3, order=True)
    assert res.info["fits_box_limits"]
    z = res.views.positions[:, 2]
    assert np.all(np.diff(z) >= 0)
    assert res.order.used == "zsort"
    assert [w["view"] for w in res.waypoints()] == list(range(res.n_views))


@pytest.mark.parametrize("method", ["cover", "thesis"])
def test_same_seed_same_bytes(method):
    m = shapes.disc(6.0, radius_mm=80.0)
    a = plan_mesh(m, method=method, seed=5).to_json()
    b = plan_mesh(m, method=method, seed=5).to_json()
    assert a == b
    c = plan_mesh(m, method=method, seed=6).to_json()
    assert json.loads(a)["waypoints"] != json.loads(c)["waypoints"]


def test_json_schema_and_mesh_frame():
    m = shapes.disc(6.0, radius_mm=80.0)
    m.apply_translation((1000.0, -250.0, 40.0))  # far from the origin: must not be re-centred
    res = plan_mesh(m, seed=0)
    d = json.loads(res.to_json())
    assert {"waypoints", "camera", "coverage", "views", "lower_bound"} <= set(d)
    assert d["views"] == len(d["waypoints"]) == res.n_views
    for w in d["waypoints"]:
        assert {"position", "direction", "standoff", "roll", "patch", "covers"} <= set(w)
        assert np.linalg.norm(w["direction"]) == pytest.approx(1, abs=1e-5)
        # The axis points from the camera toward the part, which is near x = 1000.
        p = np.array(w["position"])
        hit = p + w["standoff"] * np.array(w["direction"])
        assert np.linalg.norm(hit - [1000, -250, 40]) < 100
    assert d["lower_bound"] == pytest.approx(m.area / res.camera.usable_area_mm2, rel=0.03)
    assert d["camera"]["focal_mm"] == 70.0


def test_table_and_fixture_options_filter_views():
    from imgpipe.plan import Box, Plane

    m = shapes.cube(6 * 200.0**2)  # 200 mm cube centred at the origin
    table = Plane((0, 0, -100), (0, 0, 1))
    res = plan_mesh(m, seed=0, table=table, order=False, params=CoverParams(selection="greedy"))
    assert (res.views.positions[:, 2] >= -100 + 50 - 1e-6).all()
    assert not res.inspectable[res.samples.normals[:, 2] < -0.99].any()
    assert res.coverage >= 0.99
    # A fixture wall beside the +x face: that face can no longer be seen.
    wall = Box((110, -300, -100), (130, 300, 300))
    res2 = plan_mesh(m, seed=0, table=table, fixtures=(wall,), order=False, params=CoverParams(selection="greedy"))
    plus_x = res2.samples.normals[:, 0] > 0.99
    hit = np.asarray(res2.cov.sum(axis=0)).ravel() > 0
    assert not hit[plus_x].any()
    assert not (res2.views.positions[:, 0] > 110).any()


def test_target_coverage_parameter_trades_views():
    m = shapes.sphere(3e5, subdivisions=4)
    lo = plan_mesh(m, seed=0, params=CoverParams(target_coverage=0.9, selection="greedy", check_density=0), order=False)
    hi = plan_mesh(m, seed=0, params=CoverParams(target_coverage=1.0, selection="greedy", check_density=0), order=False)
    assert 0.9 <= lo.coverage < hi.coverage
    assert lo.n_views < hi.n_views


def test_view_budget_beats_thesis_on_thin_twisted_part():
    vane = shapes.twisted_plate()
    area = 200.0  # mm^2 per sample: the same margins as at 100 (0.90 vs 0.75 at half the views), in a fifth of the time
    full = plan_mesh(vane, seed=0, order=False, area_per_sample_mm2=area)
    s, cam, sc = full.samples, full.camera, Scene(vane)
    for k in (full.n_views // 2, full.n_views):
        res = plan_mesh(vane, seed=0, order=False, params=CoverParams(max_views=k), area_per_sample_mm2=area)
        assert res.n_views <= k
        views, _ = plan_thesis(s, cam, sc, seed=0, k=k)
        thesis_cov = coverage_fraction(coverage_matrix(s, views.positions, views.directions, cam, sc))
        assert res.coverage > thesis_cov, k
        if k == full.n_views:  # the budget of the full plan is never worse than the full plan
            assert res.coverage >= full.coverage


def test_flat_patch_lattice_is_square_on_and_near_the_bound():
    from imgpipe.plan.cover import patches, planar_lattice_views

    side = 707.1  # a face of the thesis-size cube
    slab = trimesh_box(side)
    s = poisson_disk(slab, 100.0, seed=0)
    lab = patches(s)
    cam = CameraModel()
    top = s.normals[:, 2] > 0.99
    target = top.copy()
    P, D, S, flat = planar_lattice_views(s, cam, lab, target, 0.997)
    assert flat[top].all() and not flat[~top].any()
    assert np.allclose(D, [0, 0, -1]) and np.allclose(P[:, 2], 5 + cam.focus_mm)
    cov = coverage_matrix(s, P, D, cam, Scene(slab))
    assert coverage_fraction(cov, target) >= 0.997
    bound = side * side / cam.usable_area_mm2
    assert len(P) <= 1.35 * bound  # boundary overhead included; the infinite-plane optimum is 1.21


def trimesh_box(side):
    import trimesh

    return trimesh.creation.box(extents=(side, side, 10.0))
