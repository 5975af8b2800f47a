"""Re-planning the views a rehearsal on the twin predicts to fail (issue 24, item 5).

The ban is checked on a toy candidate set against hand-computed geometry; the planner's hook on a
small mesh (no chosen view comes near a banned one); the loop end to end on a small twin.
"""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from imgpipe.plan.banned import BannedViews

pytest.importorskip("trimesh")

import shapes  # noqa: E402
from imgpipe.plan import CameraModel, plan_mesh  # noqa: E402


def _rot_x(deg: float) -> np.ndarray:
    a = math.radians(deg)
    return np.array([0.0, -math.sin(a), -math.cos(a)])  # (0, 0, -1) tilted by ``deg`` about x


def test_ban_refuses_views_near_in_angle_and_aim_and_keeps_the_rest():
    standoff = 300.0
    aim = np.array([10.0, 20.0, 0.0])
    d0 = np.array([0.0, 0.0, -1.0])
    ban = BannedViews(angle_deg=5.0, dist_mm=10.0).add([aim - standoff * d0], [d0], standoff, ["test"])
    cands = []  # (aim, direction, banned?)
    cands.append((aim, d0, True))  # the banned view itself
    cands.append((aim + [9.9, 0, 0], d0, True))  # aim 9.9 mm away
    cands.append((aim + [0, 10.1, 0], d0, False))  # aim 10.1 mm away
    cands.append((aim, _rot_x(4.9), True))  # 4.9 deg off, same aim
    cands.append((aim, _rot_x(5.1), False))  # 5.1 deg off
    cands.append((aim + [0, 0, 6.0], _rot_x(3.0), True))  # both within
    cands.append((aim, -d0, False))  # the opposite side of the surface
    cands.append((aim + [0, 8.0, 0], _rot_x(6.0), False))  # near aim, too steep
    p = np.array([a - standoff * d for a, d, _ in cands])
    d = np.array([dd for _, dd, _ in cands])
    want = np.array([b for _, _, b in cands])
    np.testing.assert_array_equal(ban.mask(p, d), want)
    # A direction need not be unit: the ban normalises it.
    np.testing.assert_array_equal(ban.mask(p, 3.0 * d), want)
    # A candidate at another standoff is judged by where it aims along its axis at the banned view's standoff.
    assert ban.mask(aim[None] - 200.0 * d0, d0[None]).tolist() == [False]
    assert BannedViews().mask(p, d).tolist() == [False] * len(p)
    assert len(ban) == 1 and ban.to_dict()["views"][0]["aim_mm"] == [10.0, 20.0, 0.0]


@pytest.mark.parametrize("kw", [{"angle_deg": float("nan")}, {"angle_deg": 180.0}, {"dist_mm": -1.0}, {"dist_mm": float("inf")}])
def test_ban_radius_must_be_finite_and_in_range(kw):
    with pytest.raises(ValueError, match="ban"):
        BannedViews(**kw)


def test_planner_uses_no_view_near_a_banned_one():
    mesh = shapes.l_bracket(length_mm=90.0, base_mm=60.0, height_mm=60.0, thickness_mm=6.0)
    cam = CameraModel(image_px=(624, 416))
    first = plan_mesh(mesh, camera=cam, seed=0, area_per_sample_mm2=50.0, order=False, time_limit_s=None)
    pick = np.arange(0, first.n_views, 2)
    ban = BannedViews().add(first.views.positions[pick], first.views.directions[pick], cam.focus_mm)
    again = plan_mesh(mesh, camera=cam, seed=0, area_per_sample_mm2=50.0, order=False, time_limit_s=None, banned_views=ban)
    assert again.n_views >= 1
    # No chosen view within the ban radius of a banned one (checked here by hand, not with ban.mask).
    for p, d in zip(again.views.positions, again.views.directions):
        aim = p + cam.focus_mm * d
        for bp, bd in zip(first.views.positions[pick], first.views.directions[pick]):
            near_angle = float(d @ bd) >= math.cos(math.radians(5.0)) - 1e-12
            near_aim = np.linalg.norm(aim - (bp + cam.focus_mm * bd)) <= 10.0
            assert not (near_angle and near_aim), (p, d, bp, bd)
    # The views left are still the same each time (deterministic), and cover what they can.
    twice = plan_mesh(mesh, camera=cam, seed=0, area_per_sample_mm2=50.0, order=False, time_limit_s=None, banned_views=ban)
    np.testing.assert_array_equal(again.views.positions, twice.views.positions)
    assert again.coverage > 0.9


def test_thesis_method_refuses_banned_views():
    ban = BannedViews().add([[0.0, 0.0, 300.0]], [[0.0, 0.0, -1.0]], 300.0)
    with pytest.raises(ValueError, match="cover"):
        plan_mesh(shapes.cube(), method="thesis", banned_views=ban)


# --------------------------------------------------------------------------- the loop on a small twin

pytest.importorskip("moderngl")

import trimesh  # noqa: E402
from typer.testing import CliRunner  # noqa: E402

from imgpipe.cli import app  # noqa: E402
from imgpipe.config import cell_geometry, load_workspace_cell, load_part  # noqa: E402
from imgpipe.capture.forecast import read_forecast  # noqa: E402
from imgpipe.plan.replan import SIDECAR, replan  # noqa: E402
from imgpipe.workspace import Workspace  # noqa: E402

from simcell import gripper_cell_toml  # noqa: E402

runner = CliRunner()

SIZE = (624, 416)
GRIPPER_CELL = gripper_cell_toml(SIZE)


def _thin_plate(tmp_path):
    """A 100 x 3 x 80 mm plate standing on its 3 mm edge: views of its rims are edge-on to 3 mm of surface."""
    m = trimesh.creation.box(extents=(100.0, 3.0, 80.0))
    m.apply_translation((0.0, 0.0, 40.0))
    (tmp_path / "cell.toml").write_text(GRIPPER_CELL)
    stl = tmp_path / "plate.stl"
    m.export(stl)
    return stl


@pytest.mark.timeout(1200)  # four plan + rehearsal rounds and one more: ~2.5 min on a quiet 2-core machine
def test_rehearse_replans_the_edge_on_views_away_and_every_region_is_predicted_ok(tmp_path, monkeypatch):
    # The planner's thin-edge check refuses the rim views before any rehearsal (test_plan_support); switched
    # off here, they reach the twin, which is what the loop must catch for failures the check cannot predict.
    monkeypatch.setattr("imgpipe.plan.cell.THIN_EDGE_BARS", (0.0, 0.0))
    stl = _thin_plate(tmp_path)
    r = runner.invoke(app, ["plan", str(stl), "--part", "3", "--rehearse", "--runs", "1", "--sample-area", "50",
                            "--json", "-w", str(tmp_path)], terminal_width=200)
    # (Exit 1 would say the plan lost coverage to the failed views or left views unreachable: the preview is what counts here.)
    assert r.exit_code in (0, 1), r.output
    doc = json.loads(r.stdout.strip().splitlines()[-1])
    pv = doc["preview"]
    first, last = pv["rounds"][0], pv["rounds"][-1]
    # The first plan has views the twin predicts to fail (edge-on to the 3 mm rims), each with its reason.
    assert first["failed"], first
    assert len(pv["banned"]["views"]) >= len(first["failed"])
    assert all(v["reason"] for v in pv["banned"]["views"])
    # The last plan's regions are all predicted ok, and part.toml holds exactly them.
    assert pv["ok"] and not last["failed"] and len(pv["rounds"]) >= 2
    assert [g["status"] for g in pv["regions"]] == ["ok"] * last["regions"]
    part = load_part(tmp_path / "calibration" / "part_3" / "part.toml")
    assert len(part.regions) == last["regions"]
    side = json.loads((tmp_path / "calibration" / "part_3" / SIDECAR).read_text())
    assert side["regions"] == pv["regions"] and side["part"] == 3
    # ... and it is of the part as written (the workbench shows it as current, not as older than part.toml).
    got, stale, problem = read_forecast(Workspace(tmp_path), 3)
    assert (stale, problem) == (False, "") and [got[k]["status"] for k in sorted(got)] == ["ok"] * last["regions"]
    # No written region looks along a banned view (within the ban's radius), checked by hand.
    views = {w["view"]: (np.array(w["position"]), np.array(w["direction"])) for w in doc["waypoints"]}
    f = doc["camera"]["focus_mm"]
    for g in pv["regions"]:
        p, d = views[g["view"]]
        for b in pv["banned"]["views"]:
            near = (float(d @ np.array(b["direction"])) >= math.cos(math.radians(5.0)) - 1e-9
                    and np.linalg.norm(p + f * d - np.array(b["aim_mm"])) <= 10.0)
            assert not near, (g, b)
    # What the failed views covered is covered by others or counted as lost: the figures add up.
    uc = pv["usable_coverage"]
    assert 0.0 < uc["first"] <= 1.0 and 0.0 < uc["last"] <= 1.0
    assert uc["last"] == last["usable_coverage"] and uc["first"] == first["usable_coverage"]
    assert math.isclose(uc["lost"], max(0.0, first["usable_coverage_all_regions"] - uc["last"]), abs_tol=2e-6)
    assert "preview on the twin:" in r.output and f"{last['regions']} of {last['regions']} region(s) predicted ok" in r.output

    # Deterministic: the same part, cell and seeds give the same first round (statuses, true errors, coverage).
    again = tmp_path / "again"
    again.mkdir()
    stl2 = _thin_plate(again)
    ws = Workspace(again)
    rp = replan(ws, 3, stl2, cell_geometry(load_workspace_cell(ws)), runs=1, max_rounds=1, mesh_file=stl2,
                area_per_sample_mm2=50.0)
    assert rp.rounds[0].to_dict() == first
    assert not rp.ok  # one round: the failed views are still there
