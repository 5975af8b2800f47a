"""Planning from the workbench, without a browser: the planner's progress and the footprint rims on the surface."""

from __future__ import annotations

import math
import time

import numpy as np
import pytest
import trimesh

pytest.importorskip("fastapi")

from workbench import box_mesh  # noqa: E402

from imgpipe.plan import CameraModel, ReachConfig, plan_mesh  # noqa: E402
from imgpipe.ui import meshes as M  # noqa: E402
from imgpipe.ui.planjob import RIM_POINTS, footprint_rims  # noqa: E402

TOOL = (0.0, 0.0, 0.15, 0.0, 0.0, 0.0)  # tool0 -> camera (m, rad)

CAM = CameraModel()
R = CAM.usable_radius_mm  # 48.9 mm at the 300 mm standoff


def _monotonic_to_one(fr):
    assert fr[0] == 0.0 and fr[-1] == 1.0, fr
    assert all(b >= a for a, b in zip(fr, fr[1:])), fr


@pytest.mark.parametrize("method,stages", [
    ("cover", ["sampling", "candidate visibility", "selection", "exact selection", "verification", "reachability", "ordering",
               "done"]),
    ("thesis", ["sampling", "selection", "verification", "reachability", "ordering", "done"]),
])
def test_planner_progress_is_monotonic_and_reaches_one(method, stages):
    seen = []
    reach = ReachConfig(part_position_mm=(500.0, 0.0, 100.0), part_rotvec_rad=(0.0, 0.0, 0.0), tool=TOOL)
    res = plan_mesh(box_mesh(), method=method, reach=reach, progress=lambda s, f: seen.append((s, f, time.perf_counter())))
    _monotonic_to_one([f for _, f, _ in seen])
    assert list(dict.fromkeys(s for s, _, _ in seen)) == stages
    # Called as the stages start, not all at the end: verification starts after the views are chosen,
    # so at least the planning time lies between the first call and it.
    t = {s: tt for s, _, tt in reversed(seen)}
    assert t["verification"] - t["sampling"] >= 0.9 * res.timings["plan_s"]
    assert res.n_views >= 1


def test_planner_progress_without_reach_or_order():
    seen = []
    plan_mesh(box_mesh(), order=False, progress=lambda s, f: seen.append((s, f)))
    _monotonic_to_one([f for _, f in seen])
    assert "reachability" not in dict(seen) and "ordering" not in dict(seen)


def _square(half: float = 500.0) -> trimesh.Trimesh:
    """A flat square at z = 0 (mm), facing +z."""
    v = np.array([[-half, -half, 0], [half, -half, 0], [half, half, 0], [-half, half, 0]], float)
    return trimesh.Trimesh(v, [[0, 1, 2], [0, 2, 3]], process=False)


def test_footprint_on_a_plane_is_the_circle_at_the_standoff_and_stops_at_the_edge():
    m = _square()
    P = np.array([[0.0, 0.0, 300.0], [480.0, 0.0, 300.0]])
    D = np.array([[0.0, 0.0, -1.0], [0.0, 0.0, -1.0]])
    rim = footprint_rims(m, P, D, CAM.tan_half_angle)
    assert rim.shape == (2, RIM_POINTS, 3)
    # Square-on to a plane at the standoff: exactly the usable circle.
    assert np.allclose(rim[0, :, 2], 0.0, atol=1e-9)
    assert np.allclose(np.hypot(rim[0, :, 0], rim[0, :, 1]), R, atol=1e-9)
    # 20 mm from the edge x = 500: the rim beyond it misses the part (NaN), the rest is on the circle.
    hit = ~np.isnan(rim[1, :, 0])
    assert np.all(rim[1, hit, 0] <= 500.0 + 1e-9)
    assert np.allclose(np.hypot(rim[1, hit, 0] - 480.0, rim[1, hit, 1]), R, atol=1e-9)
    beyond = math.acos(20.0 / R) / math.pi  # share of the circle past the edge
    assert abs((~hit).sum() - beyond * RIM_POINTS) <= 1.0


def _ray_cylinder(p: np.ndarray, d: np.ndarray, radius: float) -> np.ndarray:
    """Distance along unit rays p + t d to the first hit of the infinite cylinder x^2 + y^2 = radius^2."""
    a = d[:, 0] ** 2 + d[:, 1] ** 2
    b = 2 * (p[:, 0] * d[:, 0] + p[:, 1] * d[:, 1])
    c = p[:, 0] ** 2 + p[:, 1] ** 2 - radius**2
    return (-b - np.sqrt(b * b - 4 * a * c)) / (2 * a)


def test_footprint_on_a_cylinder_lies_on_it_and_on_the_views_cone():
    radius = 80.0
    m = trimesh.creation.cylinder(radius=radius, height=200.0, sections=512)
    # Square-on to the side, and tilted 25 deg about the cylinder's axis direction.
    tilt = math.radians(25)
    D = np.array([[-1.0, 0.0, 0.0], [-math.cos(tilt), 0.0, -math.sin(tilt)]])
    target = np.array([[radius, 0.0, 0.0], [radius, 0.0, 20.0]])
    P = target - CAM.focus_mm * D
    rim = footprint_rims(m, P, D, CAM.tan_half_angle)
    assert not np.isnan(rim).any()
    for i in range(2):
        v = rim[i] - P[i]
        dist = np.linalg.norm(v, axis=1)
        u = v / dist[:, None]
        # On the view's usable cone: the angle to the axis is the usable half-angle.
        assert np.allclose(np.arccos(np.clip(u @ D[i], -1, 1)), math.atan(CAM.tan_half_angle), atol=1e-9)
        # On the (ideal) cylinder: the analytic first hit along the same ray, within the faceting (0.0015 mm sagitta).
        assert np.abs(dist - _ray_cylinder(np.repeat(P[i : i + 1], len(u), 0), u, radius)).max() < 0.01
        assert np.abs(np.hypot(rim[i, :, 0], rim[i, :, 1]) - radius).max() < 0.01
        # Not the flat circle at the standoff: on the curved side the rim's depth along the axis varies by mm.
        depth = v @ D[i]
        assert depth.max() - depth.min() > 4.0


def test_plan_job_reports_the_planners_stages_and_footprints_on_the_mesh(client, ws):
    job = client.post("/api/parts/1/plan", json={}).json()
    polled = []
    for _ in range(600):
        st = client.get(f"/api/jobs/{job['job']}").json()
        polled.append(st["progress"])
        if st["state"] in ("done", "failed"):
            break
        time.sleep(0.02)
    assert st["state"] == "done", st
    assert all(b >= a for a, b in zip(polled, polled[1:])) and polled[-1] == 1.0
    h = st["history"]
    _monotonic_to_one([x["progress"] for x in h])
    assert [x["stage"] for x in h] == ["sampling", "candidate visibility", "selection", "exact selection", "verification",
                                       "reachability", "ordering", "coverage map and footprints", "done"]
    assert all(b["t_s"] >= a["t_s"] for a, b in zip(h, h[1:]))
    # Every view's footprint rim lies on the part (the box here), as the page draws it; on the 30 mm high
    # sides most of the 98 mm circle runs off the part (null).
    mesh = M.part_mesh(ws, 1).mesh
    views = st["plan"]["views"]
    assert all(len(v["footprint"]) == RIM_POINTS for v in views)
    pts = np.array([p for v in views for p in v["footprint"] if p is not None])
    assert len(pts) > RIM_POINTS
    assert trimesh.proximity.closest_point(mesh, pts)[1].max() < 0.01  # 0.005 mm: the JSON's rounding


def test_plan_job_plans_within_its_bound(monkeypatch, client, ws):
    import imgpipe.ui.planjob as pj

    # The job passes the page's bound to the planner (issue 29: the same bound as imgpipe plan --time-limit).
    seen = []

    def spy(*a, **kw):
        seen.append(kw["time_limit_s"])
        return real(*a, **kw)

    real = pj.plan_selection
    monkeypatch.setattr(pj, "plan_selection", spy)
    job = client.post("/api/parts/1/plan", json={"time_limit_s": 7}).json()
    for _ in range(600):
        st = client.get(f"/api/jobs/{job['job']}").json()
        if st["state"] in ("done", "failed"):
            break
        time.sleep(0.02)
    assert st["state"] == "done", st
    assert seen == [7.0] and st["plan"]["time_limit"] is None  # the box plans well within 7 s
