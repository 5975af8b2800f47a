"""Exact selection (ILP, HiGHS) and the independent coverage check, against brute force and geometry."""

import itertools
import math

import numpy as np
import pytest
import scipy.sparse as sp
import trimesh

from imgpipe.plan import CameraModel
from imgpipe.plan.coverage import Scene, coverage_matrix
from imgpipe.plan.cover import greedy_cover
from imgpipe.plan.select import lp_bound, merge_samples, select_ilp
from imgpipe.plan.verify import fresh_coverage, uniform_samples


def _random_instance(seed, m=12, n=40, p=0.18):
    rng = np.random.default_rng(seed)
    a = rng.random((m, n)) < p
    a[rng.integers(0, m, n), np.arange(n)] = True  # every sample coverable
    return sp.csr_matrix(a)


def _brute(a: np.ndarray, w: np.ndarray, need: float) -> int:
    m = a.shape[0]
    for k in range(m + 1):
        for rows in itertools.combinations(range(m), k):
            if w[a[list(rows)].any(axis=0)].sum() >= need if rows else need <= 0:
                return k
    return m + 1


@pytest.mark.parametrize("seed", range(6))
def test_ilp_matches_brute_force_and_bounds_hold(seed):
    c = _random_instance(seed)
    w = np.random.default_rng(100 + seed).uniform(0.5, 2.0, c.shape[1])
    need = 0.9 * w.sum()
    sel = select_ilp(c, w, need, time_limit_s=30)
    assert sel is not None and sel.optimal
    dense = c.toarray()
    assert w[dense[sel.rows].any(axis=0)].sum() >= need - 1e-9
    assert len(sel.rows) == _brute(dense, w, need)
    assert sel.lp_bound <= len(sel.rows) + 1e-6
    assert lp_bound(c, w, need) == pytest.approx(sel.lp_bound)
    # Greedy (full cover) is never better than the exact partial optimum.
    assert len(greedy_cover(c, np.ones(c.shape[1], bool))) >= len(sel.rows)


def test_merge_samples_groups_identical_columns_and_keeps_weight():
    a = sp.csr_matrix(np.array([[1, 1, 0, 0, 1], [0, 0, 1, 0, 0], [1, 1, 0, 0, 0]], bool))
    g, w = merge_samples(a, np.array([1.0, 2.0, 3.0, 4.0, 5.0]))
    # Columns 0 and 1 share rows {0, 2}; column 3 is uncovered and dropped.
    assert g.shape == (3, 3)
    assert sorted(w.tolist()) == [3.0, 3.0, 5.0]
    cols = {tuple(np.flatnonzero(g[:, j].toarray().ravel())): w[j] for j in range(3)}
    assert cols == {(0, 2): 3.0, (1,): 3.0, (0,): 5.0}


def test_fresh_coverage_of_one_square_on_view_is_the_circle_over_the_plate():
    # A 400 x 400 mm plate (1 mm thick), one view square-on at the standoff over its centre:
    # exactly the usable circle of the top face is covered (it lies at the focus distance).
    plate = trimesh.creation.box(extents=(400, 400, 1))
    cam = CameraModel()
    top = np.flatnonzero(plate.face_normals[:, 2] > 0.99)
    pos = np.array([[0.0, 0.0, 0.5 + cam.focus_mm]])
    d = np.array([[0.0, 0.0, -1.0]])
    fr = fresh_coverage(Scene(plate), pos, d, cam, 40000, seed=0, faces=top)
    frac, hit, n, unseen, a = fr[:5]
    # What the usable coverage is measured on: the counted samples and the views' coverage of them.
    assert len(fr.samples) == n and fr.counted_mask.all() and fr.cov.shape == (1, n) and fr.cov.nnz == hit
    assert n == 40000 and unseen == 0 and a == pytest.approx(400**2 / 40000)
    assert frac == pytest.approx(math.pi * cam.usable_radius_mm**2 / 400**2, abs=0.01)
    # With a pool that holds only this view, what it cannot see is set apart, not missed: the
    # plan covers all it could, and the rest is the plate minus the circle, in area.
    got = fresh_coverage(Scene(plate), pos, d, cam, 40000, seed=0, faces=top, pool=(pos, d))
    assert got.fraction == 1.0 and got.counted == hit and got.counted + got.unseen == 40000
    assert int(got.counted_mask.sum()) == got.counted and len(got.samples) == 40000
    assert got.unseen * got.area_per_sample_mm2 == pytest.approx(400**2 - math.pi * cam.usable_radius_mm**2, rel=0.01)


def test_fresh_samples_are_independent_of_the_plan_seed_stream_and_uniform():
    m = trimesh.creation.box(extents=(100, 200, 300))
    a = uniform_samples(m, 30000, seed=1)
    b = uniform_samples(m, 30000, seed=2)
    assert not np.allclose(a.points[:100], b.points[:100])
    # Uniform by area: each face pair gets its area share.
    for axis, share in ((0, 2 * 200 * 300), (1, 2 * 100 * 300), (2, 2 * 100 * 200)):
        frac = (np.abs(a.normals[:, axis]) > 0.99).mean()
        assert frac == pytest.approx(share / m.area, abs=0.01)


def _brute_groups(a, group, needs, upper):
    m = a.shape[0]
    for k in range(min(m, upper) + 1):
        for rows in itertools.combinations(range(m), k):
            hit = a[list(rows)].any(axis=0) if rows else np.zeros(a.shape[1], bool)
            if all(hit[group == g].sum() >= needs[g] for g in range(len(needs))):
                return k
    return None


@pytest.mark.parametrize("seed", range(4))
def test_window_subproblem_matches_brute_force_in_every_group(seed):
    from imgpipe.plan.select import lp_groups, select_window

    c = _random_instance(seed, m=10, n=50)
    dense = c.toarray()
    group = np.random.default_rng(seed).integers(0, 2, c.shape[1])
    needs = np.array([0.9 * (group == 0).sum(), 0.8 * (group == 1).sum()]).round()
    best = _brute_groups(dense, group, needs, 10)
    rows = select_window(c, group, np.ones(c.shape[1]), needs, upper=10)
    assert rows is not None and len(rows) == best
    hit = dense[rows].any(axis=0)
    assert all(hit[group == g].sum() >= needs[g] for g in range(2))
    # Asking for fewer rows than the optimum: no solution; with the LP first too, and the same rows
    # where a solution exists.
    assert select_window(c, group, np.ones(c.shape[1]), needs, upper=best - 1) is None
    assert select_window(c, group, np.ones(c.shape[1]), needs, upper=best - 1, lp_first=True) is None
    assert np.array_equal(select_window(c, group, np.ones(c.shape[1]), needs, upper=10, lp_first=True), rows)
    # The branch and bound restricted to the LP's support and given rows (the search keeps a
    # window's current views): with an optimum among them it finds one, in the original indices.
    from imgpipe.plan.select import _group_model, lp_only_above

    cm, A, lo, hi, _ = _group_model(c, group, np.ones(c.shape[1]), needs)
    _, x = lp_only_above(cm, A, lo, hi, 10, 30.0)
    support = np.flatnonzero(x[: c.shape[0]] > 1e-6)
    got = select_window(c, group, np.ones(c.shape[1]), needs, upper=10, lp_first=True, keep=rows[::-1])
    assert got is not None and len(got) == best and set(got) <= set(support) | set(rows)
    hit = dense[got].any(axis=0)
    assert all(hit[group == g].sum() >= needs[g] for g in range(2))
    # The grouped LP relaxation bounds the optimum from below, and a rounding of it from above.
    lp, x = lp_groups(c, group, np.ones(c.shape[1]), needs)
    assert 0 < lp <= best + 1e-6 and x is not None and abs(x.sum() - lp) < 1e-6
    assert dense[x > 1e-6].any(axis=0)[group == 0].sum() >= needs[0]
    # lp_only_above refuses exactly the budgets below the LP optimum.
    assert lp_only_above(cm, A, lo, hi, math.ceil(lp - 1e-6) - 1, 30.0)[0]
    assert not lp_only_above(cm, A, lo, hi, lp + 1e-3, 30.0)[0]


def test_neighbourhood_search_drops_views_and_keeps_the_verified_coverage():
    import re

    from imgpipe.plan import CoverParams, plan_mesh
    import shapes

    disc = shapes.by_name("disc6", 0.6)
    # Without the whole-plan exact solve first, which takes the views the search would find (and
    # without the CVT lattices in the pool, with which the first exact solve already finds them).
    p = CoverParams(exact_sets=False, flat_cvt_pool=0)
    on = plan_mesh(disc, order=False, params=p)
    again = plan_mesh(disc, order=False, params=p)
    # 23 views before the search on this disc, 20 after (the plan says how many it dropped).
    dropped = int(re.search(r"neighbourhood search: \d+ windows re-solved exactly, -(\d+) views", on.views.selection).group(1))
    assert dropped >= 1
    assert on.verified >= 0.995 and on.coverage >= 0.995
    assert len(on.views.positions) == on.n_views == on.cov.shape[0]
    assert on.to_json() == again.to_json()  # deterministic, byte for byte


def test_exact_solve_over_all_sample_sets_saves_views_and_holds_every_set():
    from imgpipe.plan import CoverParams, plan_mesh
    import shapes

    disc = shapes.by_name("disc6", 0.6)
    # On the pool without the CVT lattices of flat parts: with them the single-set ILP reaches the
    # same 20 views here, so the comparison would not show what the all-sets solve adds.
    off = plan_mesh(disc, order=False, params=CoverParams(exact_sets=False, lns_windows=0, flat_cvt_pool=0))
    on = plan_mesh(disc, order=False, params=CoverParams(lns_windows=0, flat_cvt_pool=0))
    assert "at once" in on.views.selection and on.n_views < off.n_views
    # What it was held to: the target on the planning samples, and on fresh samples (another seed).
    assert on.coverage >= 0.995 and on.verified >= 0.995
    # The LP of those constraints bounds the plan; it is tighter than the pooled lp_bound here.
    assert on.views.lp_bound <= on.views.lp_bound_checked <= on.n_views
    assert on.to_json() == plan_mesh(disc, order=False, params=CoverParams(lns_windows=0, flat_cvt_pool=0)).to_json()


def test_whole_plan_solve_is_skipped_where_the_pooled_lp_is_fractional_per_view():
    """A 1e5 mm^2 sphere: its pooled LP has ~9 fractional views per view of its optimum (the
    evidence meshes, whose whole-plan solves all find smaller plans, at most 3.7); the LP over all
    sets took 5.3 s there and HiGHS then found no plan, so it is skipped and the plan says why."""
    import re

    from imgpipe.plan import CoverParams, plan_mesh
    import shapes

    res = plan_mesh(shapes.sphere(area_mm2=1e5), order=False)
    m = re.search(r"whole-plan solve skipped: (\d+) fractional views in the LP of ([\d.]+)", res.views.selection)
    assert m, res.views.selection
    frac, lp = int(m.group(1)), float(m.group(2))
    # The per-view rule decided, not the absolute count; the pooled bound is the one reported.
    assert CoverParams().exact_max_fractional_per_view * lp < frac <= CoverParams().exact_max_fractional
    assert abs(lp - res.views.lp_bound) < 0.05 and math.isnan(res.views.lp_bound_checked)
    assert "at once" not in res.views.selection
    assert res.coverage >= 0.995 and res.verified >= 0.995 and res.n_views >= res.views.lp_bound


def test_vane_plan_is_within_1_10_lp_bound_and_verified_on_independent_samples():
    """Issue 15's target on the twisted vane: views <= 1.10 x lp_bound (37 views, 1.14 x, when the
    edge band had a constraint of its own and the check was 4x), with coverage >= 99.5 % on fresh
    uniform samples 4x denser than the planning samples: the plan's own check and other seeds."""
    from imgpipe.plan import plan_mesh
    import shapes
    from imgpipe.plan.coverage import coverage_matrix

    vane = shapes.twisted_plate()
    res = plan_mesh(vane, seed=0, order=False)
    assert res.views.lp_bound == res.views.lp_bound  # solved on this part
    assert res.n_views <= 1.10 * res.views.lp_bound
    assert res.verified >= 0.995 and res.coverage >= 0.995
    for seed in (1_000_003, 2_000_003):  # streams the planner never draws from
        u = uniform_samples(vane, 4 * len(res.samples), seed=seed)
        c = coverage_matrix(u, res.views.positions, res.views.directions, res.camera, Scene(vane))
        assert len(np.unique(c.indices)) / len(u) >= 0.995


def test_with_a_cell_only_reachable_candidates_are_selected():
    from imgpipe.plan import CoverParams, Plane, ReachConfig, plan_mesh
    import shapes
    from imgpipe.plan.reach import check_reach

    vane = shapes.by_name("vane", 0.5)
    table = Plane((0.0, 0.0, float(vane.bounds[0, 2]) - 1.0), (0.0, 0.0, 1.0))
    cfg = ReachConfig(part_position_mm=(450.0, 0.0, 0.0), table_z_m=0.0)
    res = plan_mesh(vane, seed=0, table=table, reach=cfg, area_per_sample_mm2=200.0, order=False)
    assert res.views.n_unreachable > 0 and res.info["unreachable_candidates"] == res.views.n_unreachable
    # Every view the search kept is reachable (the same check, made afterwards) ...
    assert all(r.reachable for r in res.reach) and len(res.reach) == res.n_views
    # ... and the plan still covers its target with them (over what a reachable view can see).
    assert res.coverage >= 0.995
    # Without the cell some chosen views would be unreachable from it.
    free = plan_mesh(vane, seed=0, table=table, area_per_sample_mm2=200.0, order=False, params=CoverParams())
    assert not all(r.reachable for r in check_reach(free.views.positions, free.views.directions, cfg,
                                                    part_points_mm=free.samples.points))


def test_reach_pre_checks_refuse_exactly_what_check_reach_refuses():
    """The admission filter's shortcuts (camera below the table; no IK at roll 0 means none at any
    roll for a camera on tool0's axis) and its coarser rolls agree with the full check."""
    from imgpipe.plan import ReachConfig
    import shapes
    from imgpipe.plan.cover._candidates import _Admit
    from imgpipe.plan.coverage import Scene
    from imgpipe.plan.reach import check_reach

    part = shapes.by_name("lbracket", 0.5)
    rng = np.random.default_rng(3)
    d = rng.normal(size=(60, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    aim = part.bounds[0] + rng.random((60, 3)) * (part.bounds[1] - part.bounds[0])
    pos = aim - 300.0 * d  # views at the standoff in every direction: many out of reach or below the table
    pts = trimesh.sample.sample_surface(part, 400, seed=np.random.default_rng(0))[0]
    for cfg in (ReachConfig(part_position_mm=(550.0, 0.0, 350.0)), ReachConfig(part_position_mm=(300.0, 200.0, 100.0))):
        adm = _Admit(Scene(part), cfg, pts)
        got = adm.mask(pos, d)
        want = np.array([r.reachable for r in check_reach(pos, d, cfg, part_points_mm=pts)])
        # What it admits is reachable; what it refuses is unreachable, or (coarser rolls) rarely not.
        assert (got <= want).all() and 0 < want.sum() < len(want)
        assert got.sum() >= 0.9 * want.sum()
        assert adm.unreachable == int((~got).sum())


@pytest.fixture(scope="module")
def small_parts():
    """A 40 x 12 mm vane and a 30 mm disc at the default 100 mm^2 per sample: 14 and 23 planning samples."""
    import shapes

    return [shapes.by_name("vane", 0.1), shapes.by_name("disc6", 0.1)]


def _true_coverage(mesh, res, n=200_000, seed=5_000_003):
    """The covered fraction of the inspectable area on n samples from a stream the planner never draws from."""
    u = uniform_samples(mesh, n, seed=seed)
    sc = Scene(mesh)
    hit = np.zeros(len(u), bool)
    hit[coverage_matrix(u, res.views.positions, res.views.directions, res.camera, sc).indices] = True
    return float(hit[sc.inspectable(u.points)].mean())


def test_small_parts_cover_their_area_and_verify_on_enough_fresh_samples(small_parts):
    """With the check's floor of check_min_samples (8,000) small parts cover >= 99.5 % of their true
    area, and the verification counts at least VERIFY_MIN_SAMPLES. Without the floor the 8x check
    has ~100 samples, which the exact solve covers in full while 1-2 % of the area stays uncovered."""
    import dataclasses

    from imgpipe.plan import CoverParams, plan_mesh
    from imgpipe.plan.verify import VERIFY_MIN_SAMPLES

    worst_without = 1.0
    for mesh in small_parts:
        for seed in (0, 1):
            res = plan_mesh(mesh, seed=seed, order=False)
            assert len(res.samples) < 30 and res.verified_samples >= 0.99 * VERIFY_MIN_SAMPLES
            true = _true_coverage(mesh, res)
            assert true >= 0.995 and abs(res.verified - true) < 0.002
            bare = plan_mesh(mesh, seed=seed, order=False, params=dataclasses.replace(CoverParams(), check_min_samples=0))
            worst_without = min(worst_without, _true_coverage(mesh, bare))
    assert worst_without < 0.995  # the floor is what makes the difference


def test_coarse_samples_within_the_exact_limits_cover_their_true_area():
    """A 4e5 mm^2 sphere at 800 mm^2 per sample (~9 per footprint) is planned by the search against
    its check: with exact_check_per_footprint (250) check samples per footprint the plan covers
    >= 99.5 % of the true area (at 125 the search fitted the check: 99.49 %)."""
    from imgpipe.plan import plan_mesh
    import shapes

    sphere = shapes.sphere(area_mm2=4e5)
    for seed in (0, 1):
        res = plan_mesh(sphere, seed=seed, area_per_sample_mm2=800.0, order=False)
        assert res.views.selection.count("neighbourhood search") == 1
        true = _true_coverage(sphere, res)
        assert true >= 0.995 and res.verified >= 0.995


def test_cvt_lattices_in_the_pool_of_flat_parts_save_a_view():
    """The L-bracket (96 % flat) with its soft- and hard-edged CVT lattices in the candidate pool
    (CoverParams.flat_cvt_pool) plans 68 views, one fewer than without them, within 1.10 x its
    lp_bound and covering >= 99.5 % of its true area."""
    import dataclasses

    from imgpipe.plan import CoverParams, plan_mesh
    import shapes

    part = shapes.by_name("lbracket", 1.0)
    res = plan_mesh(part, seed=0, order=False)
    without = plan_mesh(part, seed=0, order=False, params=dataclasses.replace(CoverParams(), flat_cvt_pool=0))
    assert res.n_views == 68 and without.n_views == 69
    assert res.views.n_candidates > without.views.n_candidates
    assert res.n_views <= 1.10 * res.views.lp_bound and res.views.lp_bound < without.views.lp_bound
    assert res.verified >= 0.995 and _true_coverage(part, res) >= 0.995


def test_sparse_planning_samples_still_verify_on_fresh_samples():
    """The 3e6 mm^2 sphere at the thesis's 4,000 points (750 mm^2 per planning sample, ~10 per
    footprint): a check only 4x denser left holes between its own samples (fresh: 99.12 %); with at
    least check_per_footprint check samples per footprint the plan verifies at the target."""
    from imgpipe.plan import plan_mesh
    import shapes

    sphere = shapes.by_name("sphere", 1.0)
    res = plan_mesh(sphere, seed=0, area_per_sample_mm2=sphere.area / 4000, order=False)
    assert res.coverage >= 0.995 and res.verified >= 0.995
    # The covered area itself, on 16x samples from a stream the planner never draws from (one 4x set
    # is +-0.05 %: about 1 in 100 of them dips below 99.5 % at this plan's ~99.63 %).
    assert _true_coverage(sphere, res, n=16 * len(res.samples), seed=3_000_003) >= 0.995


def test_on_coarse_samples_only_the_densest_lattice_is_tried():
    """Beyond the exact solve's limits and below SOFT_MIN_PTS samples per lattice cell (the 3e6 mm^2
    sphere at the thesis's 4,000 points) the plan is the one of the largest lattice factor alone; at
    15,800 points (finer) every factor still competes."""
    import dataclasses

    from imgpipe.plan import plan_mesh
    import shapes
    from imgpipe.plan.cover import CoverParams
    from imgpipe.plan.cover._lattice import SOFT_MIN_PTS

    sphere = shapes.by_name("sphere", 1.0)
    p = CoverParams()
    for points, coarse in ((4000, True), (15800, False)):
        def plan(**kw):
            r = plan_mesh(sphere, seed=0, area_per_sample_mm2=sphere.area / points, order=False,
                          params=dataclasses.replace(p, **kw))
            return r, np.hstack([r.views.positions, r.views.directions]).tobytes()

        res, got = plan()
        k0 = math.ceil(p.lattice_factors[0] * res.lower_bound)
        assert k0 > p.ilp_max_views and (len(res.samples) < SOFT_MIN_PTS * k0) == coarse
        _, every = plan(coarse_lattices=None)
        if coarse:
            _, largest = plan(lattice_factors=p.lattice_factors[-1:])
            assert got == largest and got != every
        else:
            assert got == every
        assert res.verified >= 0.995


def test_a_lattice_as_it_is_passes_at_the_statistical_goal_and_probes_interpolate():
    """_as_is on a synthetic instance: the check counts of each lattice size are known, so the goal
    (target + z standard errors), the interpolated probe size and the chosen lattice are too."""
    from imgpipe.plan.cover import CoverParams
    from imgpipe.plan.cover._exact import AS_IS, _as_is

    n_chk, n_fresh, need_n = 100_000, 80_000, 900
    t, z = 0.995, 3.0
    goal = math.ceil((t + z * math.sqrt(t * (1 - t) * (1 / n_chk + 1 / n_fresh))) * n_chk)
    assert goal == 99_601  # +0.100 %: sqrt(0.995 * 0.005 * (1e-5 + 1.25e-5)) = 3.35e-4, x 3
    # A lattice of k cells covers 98_500 + 100 (k - 500) check samples: 512 is the first at the goal.
    hits = lambda r: 98_500 + 100 * (len(r) - 500)  # noqa: E731
    probed = []

    def probe(k):
        probed.append(k)
        return np.arange(k)

    raws = [(500, np.arange(500)), (524, np.arange(524))]
    got = _as_is(raws, probe, hits, lambda r: 1000, n_chk, n_fresh, need_n, CoverParams(check_z=z, lattice_probes=1))
    # 500 -> 98_500, 524 -> 100_900: the goal lies 1_101 / 2_400 of the 24 sizes up, 11.01 -> 512 cells.
    assert probed == [512]
    (rows, how), = got
    assert len(rows) == 512 and how.startswith(AS_IS) and "512 cells" in how
    # A second probe between 500 and 512 aims at 512 again and is held inside the bracket (511: fails).
    probed.clear()
    (rows, _), = _as_is(raws, probe, hits, lambda r: 1000, n_chk, n_fresh, need_n, CoverParams(check_z=z, lattice_probes=2))
    assert probed == [512, 511] and len(rows) == 512
    # A lattice that misses the planning samples' target never passes; none passing: no start.
    assert _as_is(raws, probe, hits, lambda r: need_n - 1, n_chk, n_fresh, need_n, CoverParams()) == []
    assert _as_is([(500, np.arange(500))], probe, hits, lambda r: 1000, n_chk, n_fresh, need_n, CoverParams()) == []


def test_when_every_lattice_passes_the_probes_go_below_by_the_log_linear_trend():
    """_as_is where both lattice sizes pass: misses fall geometrically with the size (known), so the
    probe below is where that trend meets the goal, then the bracket is interpolated as before."""
    from imgpipe.plan.cover import CoverParams
    from imgpipe.plan.cover._exact import LATTICE_STEP_DOWN, _as_is, _below

    n_chk, n_fresh, need_n = 100_000, 80_000, 900
    goal = math.ceil((0.995 + 2 * math.sqrt(0.995 * 0.005 * (1 / n_chk + 1 / n_fresh))) * n_chk)
    allowed = n_chk - goal  # 433 misses at most
    # Misses 300 at 500 cells, halving every 24 cells: 433 = 300 * 2^((500 - k) / 24) -> k = 487.3.
    miss = lambda k: int(round(300 * 2 ** ((500 - k) / 24)))  # noqa: E731
    assert _below([500, 524], [miss(500), miss(524)], allowed) == 488
    # Held to LATTICE_STEP_DOWN below the smallest size; nothing when misses do not fall, or when
    # the trend puts the size within one of the smallest.
    assert _below([500, 524], [miss(500), miss(524)], 10**6) == math.ceil((1 - LATTICE_STEP_DOWN) * 500)
    assert _below([500, 524], [300, 300], allowed) is None
    assert _below([500], [300], allowed) is None
    assert _below([500, 524], [430, 200], allowed) is None
    probed = []

    def probe(k):
        probed.append(k)
        return np.arange(k)

    raws = [(500, np.arange(500)), (524, np.arange(524))]
    hits = lambda r: n_chk - miss(len(r))  # noqa: E731
    (rows, how), = _as_is(raws, probe, hits, lambda r: 1000, n_chk, n_fresh, need_n, CoverParams(lattice_probes=3))
    # 488 passes (411 misses); the trend through 488 and 524 meets 433 misses at 487.x: one view, no probe.
    assert probed == [488] and len(rows) == 488 and "sizes tried: 488, 500, 524" in how
    assert miss(488) <= allowed < miss(487)


def test_large_sphere_lattice_as_it_is_meets_the_issue_target_and_verifies():
    """Issue 15's target on the 3e6 mm^2 evidence sphere: <= 1.29 x the area bound, verified >= 99.5 %
    (before: 528 views, 1.32 x: the lattice had been pruned to the planning samples' target and
    then completed to the check at target + 0.3 %). The covered area itself on 8x fresh samples from
    a stream the planner never draws from."""
    from imgpipe.plan import plan_mesh
    import shapes

    sphere = shapes.by_name("sphere", 1.0)
    res = plan_mesh(sphere, seed=0, order=False)
    assert "lattice as it is" in res.views.selection
    # <= 1.29 x the area bound; the lattice from a refined start (covering.refined_start) gets to
    # 1.19 x (475 views; 1.08 x the lp_bound of 441.2 that the evidence table solves).
    assert res.n_views <= 1.21 * res.lower_bound
    assert res.coverage >= 0.995 and res.verified >= 0.995
    assert _true_coverage(sphere, res, n=8 * len(res.samples), seed=4_000_003) >= 0.995
