"""UR5e reachability of views and the visiting order."""

import math

import numpy as np
import pytest

from imgpipe.plan import ReachConfig, plan_mesh
import shapes
from imgpipe.plan.order import cost_matrix, path_cost, two_opt
from imgpipe.plan.reach import camera_frames, check_reach
from imgpipe.robot.kinematics import as_matrix, fk, pose_to_matrix


def test_camera_frames_axis_and_roll():
    d = np.array([[0, 0, -1.0], [1, 0, 0], [0.6, 0.0, -0.8]])
    p = np.array([[0, 0, 500.0], [10, 20, 30], [1, 2, 3]])
    T0 = camera_frames(p, d, np.zeros(3))
    T1 = camera_frames(p, d, np.full(3, math.pi / 2))
    for a, b, dd, pp in zip(T0, T1, d, p):
        for T in (a, b):
            R = T[:3, :3]
            assert np.allclose(R.T @ R, np.eye(3)) and np.linalg.det(R) == pytest.approx(1)
            assert np.allclose(R[:, 2], dd / np.linalg.norm(dd))
            assert np.allclose(T[:3, 3], pp / 1000)
        # Roll by +90 deg about the optical axis maps x to y.
        assert np.allclose(b[:3, 0], a[:3, 1])


def test_reachable_view_reproduces_the_camera_pose():
    cfg = ReachConfig(part_position_mm=(450.0, 100.0, 50.0))
    pos = np.array([[0.0, 0.0, 350.0]])  # above the part, looking down
    d = np.array([[0.0, 0.0, -1.0]])
    (r,) = check_reach(pos, d, cfg)
    assert r.reachable and r.reason is None
    T = fk(r.q, tool=as_matrix(np.array(cfg.tool)))
    assert np.allclose(T, pose_to_matrix(r.tcp_pose), atol=1e-9)
    assert np.allclose(T[:3, 3], [0.45, 0.1, 0.4], atol=1e-9)
    assert np.allclose(T[:3, 2], [0, 0, -1], atol=1e-9)


def test_unreachable_views_have_reasons():
    cfg = ReachConfig(part_position_mm=(450.0, 0.0, 0.0))
    pos = np.array([[0, 0, -300.0], [2000.0, 0, 300.0]])
    d = np.array([[0, 0, 1.0], [0, 0, -1.0]])
    r_below, r_far = check_reach(pos, d, cfg)
    assert not r_below.reachable and "table" in r_below.reason
    assert not r_far.reachable and "out of reach" in r_far.reason


def test_roll_rescues_a_joint_limit():
    # Wrist 3 allowed only near the angle the roll-90 pose needs: roll 0 fails, roll 90 works.
    free = ReachConfig(part_position_mm=(450.0, 0.0, 0.0))
    pos, d = np.array([[0.0, 0.0, 350.0]]), np.array([[0.0, 0.0, -1.0]])
    ref90 = check_reach(pos, d, ReachConfig(part_position_mm=(450.0, 0.0, 0.0), rolls_rad=(math.pi / 2,)))[0]
    q6 = ref90.q[5]
    lim = list(free.joint_limits)
    lim[5] = (q6 - 0.2, q6 + 0.2)
    cfg = ReachConfig(part_position_mm=(450.0, 0.0, 0.0), joint_limits=tuple(lim))
    (r,) = check_reach(pos, d, cfg)
    assert r.reachable and r.fixed_by_roll
    assert r.reason == "joint limits"
    assert r.roll_rad != 0.0 and lim[5][0] <= r.q[5] <= lim[5][1]
    # Same camera centre and optical axis, only turned about the axis.
    T = fk(r.q, tool=as_matrix(np.array(cfg.tool)))
    assert np.allclose(T[:3, 3], [0.45, 0.0, 0.35], atol=1e-9)
    assert np.allclose(T[:3, 2], [0, 0, -1], atol=1e-9)
    x0 = camera_frames(pos, d, np.zeros(1))[0][:3, 0]
    assert math.acos(np.clip(T[:3, 0] @ x0, -1, 1)) == pytest.approx(abs(r.roll_rad) % (2 * math.pi), abs=1e-6)


def test_two_opt_untangles_a_circle():
    rng = np.random.default_rng(0)
    ang = np.linspace(0, 2 * math.pi, 40, endpoint=False)
    pts = np.c_[np.cos(ang), np.sin(ang), np.zeros(40)] * 100
    perm = rng.permutation(40)
    c = cost_matrix(pts[perm], "euclid")
    start = np.arange(40)
    best = two_opt(c, start)
    # Optimal open path on a circle: the perimeter minus the longest edge (one chord).
    chord = 2 * 100 * math.sin(math.pi / 40)
    assert path_cost(c, best) == pytest.approx(39 * chord, rel=1e-6)
    assert sorted(best.tolist()) == list(range(40))


def test_two_opt_closed_finds_the_polygon():
    # Points in convex position: a closed tour without crossings is the polygon, the optimum.
    rng = np.random.default_rng(1)
    ang = np.linspace(0, 2 * math.pi, 30, endpoint=False)
    pts = np.c_[np.cos(ang), np.sin(ang), np.zeros(30)] * 100
    c = cost_matrix(pts[rng.permutation(30)], "euclid")
    tour = two_opt(c, np.arange(30), closed=True)
    side = 2 * 100 * math.sin(math.pi / 30)
    assert tour[0] == 0 and sorted(tour.tolist()) == list(range(30))
    assert path_cost(c, np.r_[tour, tour[0]]) == pytest.approx(30 * side, rel=1e-9)
    # The open path from the same start ignores the edge back: it ends next to where it began.
    path = two_opt(c, np.arange(30))
    assert path_cost(c, path) == pytest.approx(29 * side, rel=1e-9)


def _two_opt_row_by_row(c, order, closed):
    """The textbook scan, one i at a time (what two_opt must reproduce exactly)."""
    p = order.copy()
    n = len(p)
    for _ in range(50):
        improved = False
        for i in range(n - 2):
            a, b = p[i], p[i + 1]
            j = np.arange(i + 2, n)
            cj, nx = p[j], p[(j + 1) % n]
            if closed:
                gain = c[a, cj] + c[b, nx] - c[a, b] - c[cj, nx]
            else:
                last = j + 1 == n
                gain = (c[a, cj] + np.where(last, 0.0, c[b, nx])) - (c[a, b] + np.where(last, 0.0, c[cj, nx]))
            k = int(np.argmin(gain))
            if gain[k] < -1e-9:
                p[i + 1 : j[k] + 1] = p[i + 1 : j[k] + 1][::-1].copy()
                improved = True
        if not improved:
            break
    return p


@pytest.mark.parametrize("closed", [False, True])
def test_two_opt_blocks_make_the_same_reversals_as_the_scan(closed):
    rng = np.random.default_rng(2)
    for trial in range(40):
        n = int(rng.integers(4, 90))
        if trial % 2:  # a grid: many equal costs, so ties decide
            x = np.stack(np.meshgrid(np.arange(10), np.arange(10)), -1).reshape(-1, 2)[rng.permutation(100)[:n]] * 50.0
        else:
            x = rng.normal(size=(n, 6))
        c = cost_matrix(x, "joint" if trial % 3 == 0 else "euclid")
        start = rng.permutation(n)
        assert np.array_equal(two_opt(c, start, closed=closed), _two_opt_row_by_row(c, start, closed))


def _collision_capsule_by_capsule(q, tool_T, cfg, tree):
    """The capsule model checked one capsule at a time (table, then part): what _collision must answer."""
    from imgpipe.plan.reach import _segments

    segs, is_cam = _segments(q, tool_T)
    ts = np.linspace(0.0, 1.0, 9)
    for (a, b), cam in zip(segs, is_cam):
        r = cfg.camera_radius_m if cam else cfg.link_radius_m
        pts = a[None] + ts[:, None] * (b - a)[None]
        if (pts[:, 2] < cfg.table_z_m + r).any():
            return "camera-table collision" if cam else "arm-table collision"
        if tree is not None:
            d, _ = tree.query(pts, distance_upper_bound=r + np.linalg.norm(b - a) / (len(ts) - 1) / 2)
            if np.isfinite(d).any():
                return "camera-part collision" if cam else "arm-part collision"
    return None


def test_collision_answers_as_capsule_by_capsule_also_at_the_bounds():
    from scipy.spatial import cKDTree

    from imgpipe.plan.reach import _collision, _segments
    from imgpipe.robot.kinematics import as_matrix

    rng = np.random.default_rng(3)
    T = as_matrix(np.array([0, 0, 0.15, 0, 0, 0.0]))
    tree = cKDTree(rng.uniform([-0.8, -0.8, -0.1], [0.8, 0.8, 0.9], size=(2000, 3)))
    seen = set()
    for k, q in enumerate(rng.uniform(-np.pi, np.pi, size=(400, 6))):
        cfg = ReachConfig(table_z_m=(0.0, -0.5, 0.2)[k % 3])
        for t in (None, tree):
            want = _collision_capsule_by_capsule(q, T, cfg, t)
            assert _collision(q, T, cfg, t) == want
            seen.add(want)
        # A single part point at a capsule's bound, just inside, on it and just outside.
        a, b = _segments(q, T)[0][3]
        bound = cfg.link_radius_m + np.linalg.norm(b - a) / 16
        u = rng.normal(size=3)
        for f in (1 - 1e-12, 1 - 1e-15, 1.0, 1 + 1e-15):
            one = cKDTree((a + 0.5 * (b - a) + f * bound * u / np.linalg.norm(u))[None])
            low = ReachConfig(table_z_m=-5.0)
            assert _collision(q, T, low, one) == _collision_capsule_by_capsule(q, T, low, one)
    assert {None, "arm-table collision", "arm-part collision"} <= seen


def test_order_beats_zsort_and_uses_joints_with_reach():
    m = shapes.disc(6.0, radius_mm=80.0)
    res = plan_mesh(m, seed=0, reach=ReachConfig(part_position_mm=(400.0, 0.0, 200.0)))
    o = res.order
    assert o.metric == "joint" and o.used == "gtsp"
    # Branches and rolls chosen with the order: never slower than the fixed branches' route.
    g, b = o.route["gtsp"], o.route["before"]
    assert g["cycle_s"] <= b["cycle_s"] and g["moves"] == b["moves"] == len(o.order) + 1
    assert o.route["states"] >= len(o.order)
    ok = [i for i, r in enumerate(res.reach) if r.reachable]
    assert sorted(o.order.tolist()) == ok
    # Without a part pose the order is Cartesian.
    res2 = plan_mesh(m, seed=0)
    assert res2.order.metric == "cartesian" and sorted(res2.order.order.tolist()) == list(range(res2.n_views))


def test_plan_with_reach_is_deterministic_and_consistent():
    m = shapes.disc(6.0, radius_mm=80.0)
    cfg = ReachConfig(part_position_mm=(400.0, 0.0, 200.0))
    a = plan_mesh(m, seed=1, reach=cfg)
    assert a.to_json() == plan_mesh(m, seed=1, reach=cfg).to_json()
    tool = as_matrix(np.array(cfg.tool))
    for w in a.waypoints():
        if w["reachable"]:
            # Joint angles reproduce the TCP pose, whose z axis is the view direction (part at identity rotation).
            T = fk(np.array(w["joints"]), tool=tool)
            assert np.allclose(T, pose_to_matrix(np.array(w["tcp_pose"])), atol=1e-5)
            assert np.allclose(T[:3, 2], w["direction"], atol=1e-5)
            assert np.allclose(T[:3, 3] * 1000, np.array(w["position"]) + [400, 0, 200], atol=1e-2)


def test_moves_are_collision_checked_along_the_joint_path_and_rerouted_through_home():
    import math

    from imgpipe.plan.reach import ReachConfig, _collision, check_moves
    from imgpipe.robot.kinematics import as_matrix, link_frames

    cfg = ReachConfig(part_position_mm=(0.0, 0.0, 0.0))
    T = as_matrix(np.asarray(cfg.tool, float))
    home = np.array(cfg.q_home)
    # Shoulder lift 0.9 rad below horizontal puts the arm through the table: both ends are clear
    # (home; the arm folded up the other side) but the straight joint move between them is not.
    X = home.copy()
    X[1] = 0.9
    B = 2 * X - home
    assert _collision(home, T, cfg, None) is None and _collision(B, T, cfg, None) is None
    assert _collision(X, T, cfg, None) == "arm-table collision"
    (first, last) = check_moves(np.array([B]), np.array([0]), cfg)
    assert (first.a, first.b) == (-1, 0) and first.blocked and "table" in first.reason
    assert (last.a, last.b) == (0, -1) and last.blocked
    # A base rotation keeps every link's height: clear.
    R = home.copy()
    R[0] += math.pi
    assert not any(m.blocked or m.via_home for m in check_moves(np.array([R]), np.array([0]), cfg))
    # Two views whose straight move sweeps the camera through a part sample, while the way through
    # the home pose stays clear of it: rerouted through home.
    P1, P2 = home + [-1.0, 0, 0.8, 0, 0, 0], home + [1.0, 0, 0.8, 0, 0, 0]
    cam = (link_frames((P1 + P2) / 2)[6] @ T)[:3, 3]
    moves = check_moves(np.array([P1, P2]), np.array([0, 1]), cfg, part_points_mm=cam[None] * 1000.0)
    assert [(m.a, m.b) for m in moves] == [(-1, 0), (0, 1), (1, -1)]
    assert moves[1].via_home and moves[1].reason == "camera-part collision" and not moves[1].blocked
    assert not (moves[0].via_home or moves[0].blocked or moves[2].via_home or moves[2].blocked)


def test_branch_choice_is_the_exact_optimum_for_the_order():
    import itertools

    from imgpipe.plan.order import choose_branches, trapezoid_time

    rng = np.random.default_rng(3)
    states = [rng.uniform(-3, 3, (rng.integers(1, 4), 6)) for _ in range(5)]
    home = np.zeros(6)
    order = np.array([2, 0, 4, 1, 3])

    def tour(pick):
        r = [home] + [states[v][pick[v]] for v in order] + [home]
        return sum(float(trapezoid_time(np.abs(b - a).max(), 0.25, 0.5)) for a, b in zip(r[:-1], r[1:]))

    best = min(tour(dict(zip(range(5), c))) for c in itertools.product(*[range(len(s)) for s in states]))
    pick, t = choose_branches(states, order, home, 0.25, 0.5)
    assert t == pytest.approx(best) and tour(pick) == pytest.approx(best)


def test_branch_ordering_never_loses_to_its_start_and_counts_wrist_flips():
    from imgpipe.plan.order import choose_branches, order_branches, route_stats

    rng = np.random.default_rng(5)
    # Two branches per view: wrist 2 (joint 5) positive, or flipped (negative, wrist 1 and 3 turned by 3 rad:
    # every move onto or off the flipped branch takes >= 3 rad, more than any move among the others).
    base = rng.uniform(-1, 1, (12, 6))
    base[:, 4] = np.abs(base[:, 4]) + 0.2
    flip = base.copy()
    flip[:, 4] *= -1
    flip[:, [3, 5]] += 3.0
    states = [np.vstack([flip[i], base[i]]) for i in range(12)]
    home = np.r_[0, -1.57, 1.57, -1.57, 1.0, 0]
    init = np.arange(12)
    order, pick, t = order_branches(states, home, init)
    _, t0 = choose_branches(states, init, home, 0.25, 0.5)
    assert t <= t0 + 1e-9 and sorted(order.tolist()) == list(range(12))
    q = np.array([states[i][pick[i]] for i in order])
    st = route_stats(q, home, 0.25, 0.5, 1.5)
    # Home has wrist 2 > 0: staying on the positive branch needs no flip at all.
    assert st["wrist_flips"] == 0 and st["moves"] == 13
    all_flipped = route_stats(flip[order], home, 0.25, 0.5, 1.5)
    assert all_flipped["wrist_flips"] == 2 and all_flipped["cycle_s"] > st["cycle_s"]
