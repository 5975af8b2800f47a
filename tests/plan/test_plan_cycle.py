"""The cycle's cost function (issue 29 item 4): the views ordered by the robot's joint-space time, from the
trapezoidal moveJ profile the sim robot moves by, at the cell's [motion]; the cycle with and without the order."""

from __future__ import annotations

import math

import numpy as np
import pytest
import shapes

from imgpipe.config import CellGeometry, MotionOptions
from imgpipe.plan import ReachConfig, plan_mesh
from imgpipe.plan.cell import SHOT_S, reach_config
from imgpipe.plan.order import order_views, route_stats
from imgpipe.robot.kinematics import joint_move_time, trapezoid_time
from imgpipe.robot.sim import SimRobot

TOOL = (0.0, 0.0, 0.15, 0.0, 0.0, 0.0)  # tool0 -> camera (m, rad)


def _hand_trapezoid(d: float, v: float, a: float) -> float:
    """By hand: accelerate to v over v^2 / (2a), cruise, brake; or a triangle up to sqrt(d a) when d < v^2 / a."""
    if d >= v * v / a:
        return 2 * (v / a) + (d - v * v / a) / v
    return 2 * math.sqrt(d / a)


def test_trapezoid_times_by_hand():
    # 0.25 rad/s, 0.5 rad/s^2: ramps of 0.5 s over 0.0625 rad each; 1 rad: 1 s of ramps + 3.5 s at speed.
    assert trapezoid_time([1.0, 0.125, 0.08, 0.0], 0.25, 0.5) == pytest.approx([4.5, 1.0, 0.8, 0.0])
    # 1.05 rad/s, 1.4 rad/s^2 (the cell's caps): 0.75 s ramps over 0.39375 rad each.
    assert trapezoid_time(2.0, 1.05, 1.4) == pytest.approx(1.5 + (2.0 - 0.7875) / 1.05)
    assert joint_move_time(np.zeros(6), [0.3, -2.0, 0, 0, 0.1, 0], 1.05, 1.4) == pytest.approx(_hand_trapezoid(2.0, 1.05, 1.4))


def test_route_cycle_is_the_hand_computed_trapezoid_sum():
    home = np.zeros(6)
    q = np.array([[1.0, 0, 0, 0, 0, 0], [1.0, 0.08, 0, 0, 0, 0], [0, 0.08, 0, 0, 0, 0]])
    # home -> 1 rad (4.5 s) -> 0.08 rad (0.8 s) -> 1 rad (4.5 s) -> home, leading joint 0.08 rad (0.8 s); 1.5 s at each view.
    st = route_stats(q, home, 0.25, 0.5, 1.5)
    assert st["cycle_s"] == pytest.approx(4.5 + 0.8 + 4.5 + 0.8 + 3 * 1.5) and st["moves"] == 4


def test_order_minimises_time_not_joint_distance():
    # Five views, joints 1-2 (rad); the shortest path in joint distance (max |dq| per move) is 0-4-3-2-1
    # (0.476 rad), the fastest 0-4-2-3-1 (0.480 rad): the moves are short, where a move's time grows as
    # its square root, so two medium hops beat a long and a short one.
    q = np.zeros((5, 6))
    q[:, :2] = [[0.0, 0.0], [0.046, 0.283], [0.168, 0.202], [0.246, 0.199], [0.133, 0.163]]
    pos = np.zeros((5, 3))
    pos[:, 2] = np.arange(5)  # the z-sort starts at view 0

    def path(o, f):
        return sum(f(float(np.abs(q[b] - q[a]).max())) for a, b in zip(o[:-1], o[1:]))

    def hand(d):
        return _hand_trapezoid(d, 0.25, 0.5)

    assert path([0, 4, 3, 2, 1], lambda d: d) < path([0, 4, 2, 3, 1], lambda d: d)
    assert path([0, 4, 2, 3, 1], hand) < path([0, 4, 3, 2, 1], hand) - 0.05
    o = order_views(pos, q, speed=0.25, accel=0.5, dwell_s=1.0)
    assert o.order.tolist() == [0, 4, 2, 3, 1]
    assert o.tsp_cycle_s == pytest.approx(path([0, 4, 2, 3, 1], hand) + 5 * 1.0)
    # Without the order: the views in index order, 0-1-2-3-4.
    assert o.unordered_cycle_s == pytest.approx(path([0, 1, 2, 3, 4], hand) + 5 * 1.0)


def test_the_cells_motion_sets_the_routes_times():
    geo = CellGeometry(tool=TOOL, part_pose=((500.0, 0.0, 100.0), (0.0, 0.0, 0.0)),
                       motion=MotionOptions(speed_rad_s=1.0, accel_rad_s2=1.4, settle_s=0.2))
    cfg = reach_config(geo)
    assert (cfg.speed_rad_s, cfg.accel_rad_s2, cfg.dwell_s) == (1.0, 1.4, pytest.approx(0.2 + SHOT_S))


def test_plan_route_times_are_the_sim_robots_at_the_cells_motion():
    v, a, dwell = 1.0, 1.4, 0.7
    reach = ReachConfig(part_position_mm=(500.0, 0.0, 100.0), part_rotvec_rad=(0.0, 0.0, 0.0), tool=TOOL,
                        speed_rad_s=v, accel_rad_s2=a, dwell_s=dwell)
    res = plan_mesh(shapes.by_name("disc6", 0.5), reach=reach)
    route = res.order.route
    home = np.asarray(reach.q_home)
    order = res.visit_order()
    assert len(order) >= 5 and all(res.reach[i].reachable for i in order)

    def by_hand(idx):
        r = [home] + [res.reach[i].q for i in idx] + [home]
        return sum(_hand_trapezoid(float(np.abs(y - x).max()), v, a) for x, y in zip(r[:-1], r[1:])) + dwell * len(idx)

    assert route["gtsp"]["cycle_s"] == pytest.approx(by_hand(order), abs=0.006)  # (rounded to 0.01 s)
    # Without the order: the same states in the plan's own (view index) order.
    assert route["unordered"]["cycle_s"] == pytest.approx(by_hand(sorted(order)), abs=0.006)
    assert route["gtsp"]["cycle_s"] < route["unordered"]["cycle_s"]
    assert res.to_dict()["order"]["unordered_cycle_s"] == route["unordered"]["cycle_s"]
    # The sim robot driven along the route at the same speed takes the route's move time.
    bot = SimRobot(tool=reach.tool)
    bot.connect()
    bot.arm()
    bot.move_joints(home, speed=v, accel=a)
    bot.total_move_s = 0.0
    for i in order:
        bot.move_joints(res.reach[i].q, speed=v, accel=a)
    bot.move_joints(home, speed=v, accel=a)
    assert bot.total_move_s == pytest.approx(route["gtsp"]["cycle_s"] - dwell * len(order), abs=0.006)
