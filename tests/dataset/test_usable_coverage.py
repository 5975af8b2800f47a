"""Usable coverage measured from the twin's truth (issue 24 item 8), against known geometry.

A run is written here as the twin and processing leave it (journal, truth sidecars, manifest.csv) for
views of an L-bracket (tests/shapes.py) whose answers follow from the camera's footprint on its base
plate; then the demo vane on the twin end to end, against the plan's own prediction."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

trimesh = pytest.importorskip("trimesh")

from imgpipe import sim  # noqa: E402
from imgpipe.capture.journal import Journal  # noqa: E402
from imgpipe.dataset.records import Registration, ShotRecord, read_dataset_manifest, write_dataset_manifest  # noqa: E402
from imgpipe.dataset.report import build_report  # noqa: E402
from imgpipe.dataset.usable_coverage import add_usable_coverage, measure_usable_coverage, measured_usable_coverage  # noqa: E402
from imgpipe.geometry.camera import CameraModel  # noqa: E402
from imgpipe.geometry.mesh import load_mesh  # noqa: E402
from imgpipe.robot import kinematics  # noqa: E402
from imgpipe.status import Status  # noqa: E402
from imgpipe.workspace import Workspace  # noqa: E402

from shapes import l_bracket  # noqa: E402

SIZE = (624, 416)
PART, RUN = 3, "r1"
POSE_MM = (450.0, 0.0, 0.0)
CAM = CameraModel(image_px=SIZE)
#: The camera's footprint on a plane at the focus distance, mm (w, h): the sensor scaled by 300 / 70.
FOOT = (CAM.sensor_mm[0] * CAM.focus_mm / CAM.focal_mm, CAM.sensor_mm[1] * CAM.focus_mm / CAM.focal_mm)
#: The bracket's base plate's top face (z = 10 mm): x in [-150, 150], y in [10, 200] mm.
TOP = (-150.0, 150.0, 10.0, 200.0)
TOP_AREA = (TOP[1] - TOP[0]) * (TOP[3] - TOP[2])
N = 40_000  # samples: the standard error of a share near 15 % is then 0.18 %
SIDEWAYS = '[light]\nkind = "on_tool"\ndirection = [1.0, 0.0, 0.0]\nhalf_angle_deg = 10.0\n'


def _down(x_mm: float, y_mm: float) -> np.ndarray:
    """T_camera_part of a camera looking straight down at (x, y) on the plate's top, at the focus distance."""
    return sim.look_at((x_mm, y_mm, 10.0 + CAM.focus_mm), (x_mm, y_mm, 10.0), up=(0.0, 1.0, 0.0))


def _oblique(y_side: float) -> np.ndarray:
    """A view 40 deg off the plate's normal at (0, 60, 10): from the open side (+1) or from behind the wall (-1)."""
    a = math.radians(40.0)
    target = np.array([0.0, 60.0, 10.0])
    eye = target + CAM.focus_mm * np.array([0.0, y_side * math.sin(a), math.cos(a)])
    return sim.look_at(eye, target)


def _tcp(T_camera_part: np.ndarray) -> list[float]:
    """The TCP pose (m, rotation vector rad) of a view, camera_on_arm without a tool offset, the part at POSE_MM."""
    Tp = np.eye(4)
    Tp[:3, 3] = POSE_MM
    M = Tp @ np.linalg.inv(T_camera_part)
    M[:3, 3] /= 1000.0
    return [float(v) for v in kinematics.matrix_to_pose(M)]


def _write_run(root, views, *, light: str = SIDEWAYS, statuses=None, matrices=None, masks=None, truth: bool = True):
    """A workspace with the bracket as part 3 (only its plate's top selected) and run r1: one chosen shot per view
    (region k = views[k-1], a T_camera_part), each with its truth at the nominal pose, a manifest row ``ok`` (or
    ``statuses[k]``) whose matrix is the identity (or ``matrices[k]``), and a whole-image mask (or ``masks[k]``,
    a rect [x, y, w, h] px)."""
    ws = Workspace(root)
    pdir = ws.part_dir(PART)
    pdir.mkdir(parents=True)
    (pdir / "bracket.stl").write_bytes(l_bracket().export(file_type="stl"))
    m = load_mesh(pdir / "bracket.stl").mesh
    c = m.triangles_center
    top = np.flatnonzero((m.face_normals[:, 2] > 0.99) & (np.abs(c[:, 2] - 10.0) < 1e-6))
    (pdir / "top.json").write_text(json.dumps({"faces": top.tolist()}))
    regions = ""
    for k, T in enumerate(views, start=1):
        rect = (masks or {}).get(k, (0, 0, SIZE[0], SIZE[1]))
        regions += (f'\n[[region]]\nid = {k}\ncalibration = "region_{k:02d}.jpg"\nmask = {{ rect = {list(rect)} }}\n'
                    f"tcp_pose = {json.dumps(_tcp(T))}\n")
    (pdir / "part.toml").write_text(f'[part]\nid = {PART}\nmesh = "bracket.stl"\nselect = "top.json"\n'
                                    f"pose = {{ position_mm = {list(POSE_MM)} }}\n{regions}")
    ws.cell_toml.write_text('camera = "sim"\nrobot = "sim"\nmount = "camera_on_arm"\n[motion]\n'
                            f"tcp_offset = [0.0, 0.0, 0.0, 0.0, 0.0, 0.0]\n{light}")
    run_dir = ws.capture_dir(PART) / RUN
    run_dir.mkdir(parents=True)
    journal, rows = Journal(run_dir), []
    K = sim.intrinsics(CAM, SIZE)
    for k, T in enumerate(views, start=1):
        name = f"region_{k:02d}.jpg"
        journal.append({"event": "shot", "run": RUN, "part": PART, "region": k, "file": name, "attempt": 1})
        if truth:
            sim.write_truth(run_dir / name, sim.make_truth(K, T, SIZE, extra={"pose": {"mount": "camera_on_arm",
                                                                                          "tcp": _tcp(T)}}))
        H = np.asarray((matrices or {}).get(k, np.eye(3)), float)
        rows.append(ShotRecord(file=name, region=k, status=(statuses or {}).get(k, Status.OK),
                               registration=Registration("homography", 100, 100, 1.0, 0.1, tuple(map(tuple, H)))))
    out = ws.dataset_dir(PART, RUN)
    out.mkdir(parents=True)
    write_dataset_manifest(out / "manifest.csv", rows)
    return ws


def _share(x0, x1, y0, y1) -> float:
    """The share of the plate's top that the rectangle [x0, x1] x [y0, y1] (mm) covers."""
    w = max(0.0, min(x1, TOP[1]) - max(x0, TOP[0]))
    h = max(0.0, min(y1, TOP[3]) - max(y0, TOP[2]))
    return w * h / TOP_AREA


def test_one_view_straight_down_covers_its_footprint_on_the_selected_face(tmp_path):
    ws = _write_run(tmp_path, [_down(0.0, 105.0)])
    u = measure_usable_coverage(ws, PART, RUN, samples=N, predicted=True)
    expected = _share(-FOOT[0] / 2, FOOT[0] / 2, 105.0 - FOOT[1] / 2, 105.0 + FOOT[1] / 2)  # 27.9 %
    assert u.samples == N  # every sample on the selected face, none on the table
    assert u.fraction == pytest.approx(expected, abs=0.01), (u.fraction, expected)
    assert u.predicted == u.fraction  # the truth's pose is the nominal one, the matrix the identity
    assert u.area_per_sample_mm2 == pytest.approx(TOP_AREA / N)
    assert measure_usable_coverage(ws, PART, RUN, samples=N).fraction == u.fraction  # seeded: the same every time


def test_the_mask_is_read_in_calibration_px_through_the_rows_matrix(tmp_path):
    w, h = SIZE
    T = _down(150.0, 105.0)  # over the plate's +x edge: the shot's left half (part x < 150) is on the face
    assert T[0, 0] > 0.99  # the camera's x runs along the part's +x
    shift = np.array([[1.0, 0.0, w / 2], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]])  # shot px -> calibration px: w/2 right
    left, right = (0, 0, w // 2, h), (w // 2, 0, w - w // 2, h)
    expected = _share(150.0 - FOOT[0] / 2, 150.0, 105.0 - FOOT[1] / 2, 105.0 + FOOT[1] / 2)
    got = {}
    for name, H, mask in (("same", np.eye(3), left), ("same_right", np.eye(3), right), ("moved", shift, right),
                          ("moved_left", shift, left)):
        ws = _write_run(tmp_path / name, [T], matrices={1: H}, masks={1: mask})
        got[name] = measured_usable_coverage(ws, PART, RUN, samples=N)
    # Without a move the left mask keeps the shot's left half (on the face), the right one its right half (off it);
    # moved by the matrix, the shot's left half lands on the calibration image's right half.
    assert got["same"] == pytest.approx(expected, abs=0.008) and got["moved"] == got["same"], (got, expected)
    assert got["same_right"] == 0.0 and got["moved_left"] == 0.0, got


def test_a_region_not_ok_drops_the_coverage_by_its_exclusive_share(tmp_path):
    views = [_down(-40.0, 105.0), _down(40.0, 105.0)]
    y = (105.0 - FOOT[1] / 2, 105.0 + FOOT[1] / 2)
    both = _write_run(tmp_path / "ok", views)
    one = _write_run(tmp_path / "q", views, statuses={2: Status.QUARANTINED})
    u, v = (measure_usable_coverage(ws, PART, RUN, samples=N) for ws in (both, one))
    union = _share(-40.0 - FOOT[0] / 2, 40.0 + FOOT[0] / 2, *y)
    exclusive = _share(-40.0 + FOOT[0] / 2, 40.0 + FOOT[0] / 2, *y)  # what only region 2 sees: 14.4 %
    assert u.fraction == pytest.approx(union, abs=0.01)
    assert u.fraction - v.fraction == pytest.approx(exclusive, abs=0.01), (u.fraction - v.fraction, exclusive)
    assert u.regions[2].exclusive == pytest.approx(u.fraction - v.fraction, abs=1e-9)  # the detail says the same
    assert v.regions[2].status == "quarantined" and v.regions[2].exclusive == 0.0
    assert v.regions[2].share == pytest.approx(_share(40.0 - FOOT[0] / 2, 40.0 + FOOT[0] / 2, *y), abs=0.01)


def test_what_the_wall_hides_is_not_usable(tmp_path):
    ws = _write_run(tmp_path, [_oblique(-1.0), _oblique(+1.0)])
    u = measure_usable_coverage(ws, PART, RUN, samples=N)
    # The same view of the plate from either side: from behind the wall every ray to the camera crosses it.
    assert u.regions[1].share == 0.0
    assert u.regions[2].share > 0.03 and u.fraction == u.regions[2].share


def test_glare_from_a_light_on_the_tool_is_not_usable(tmp_path):
    # A ring light along the optical axis: the plate mirrors it within 10 deg of the axis, a disc of radius
    # 300 tan(10 deg) = 52.9 mm around the view's centre (the twin's glare condition).
    ring = '[light]\nkind = "on_tool"\ndirection = [0.0, 0.0, -1.0]\nhalf_angle_deg = 10.0\n'
    ws = _write_run(tmp_path, [_down(0.0, 105.0)], light=ring)
    got = measured_usable_coverage(ws, PART, RUN, samples=N)
    r = CAM.focus_mm * math.tan(math.radians(10.0))
    gx, gy = np.meshgrid(np.linspace(-FOOT[0] / 2, FOOT[0] / 2, 801), np.linspace(-FOOT[1] / 2, FOOT[1] / 2, 601))
    clear = float((np.hypot(gx, gy) > r).mean())  # the footprint's share outside the disc
    expected = clear * _share(-FOOT[0] / 2, FOOT[0] / 2, 105.0 - FOOT[1] / 2, 105.0 + FOOT[1] / 2)
    assert 0.05 < expected < 0.2
    assert got == pytest.approx(expected, abs=0.008), (got, expected)


def test_a_real_run_without_truth_is_not_measured(tmp_path):
    ws = _write_run(tmp_path, [_down(0.0, 105.0)], truth=False)
    u = measure_usable_coverage(ws, PART, RUN)
    assert u.fraction is None and "real run" in u.reason and "\n" not in u.reason
    assert measured_usable_coverage(ws, PART, RUN) is None
    runs = [{"run": RUN}]
    assert add_usable_coverage(ws, PART, runs).fraction is None and runs[0]["usable_coverage"] is None
    assert build_report(ws.dataset_dir(PART, RUN), workspace=ws.root, part=PART).usable is None


def test_the_report_of_a_simulated_run_shows_its_usable_coverage(tmp_path):
    from imgpipe.dataset.report.html import render

    ws = _write_run(tmp_path, [_down(0.0, 105.0)])
    d = build_report(ws.dataset_dir(PART, RUN), workspace=ws.root, part=PART)
    u = measure_usable_coverage(ws, PART, RUN, predicted=True)
    assert d.usable == u.to_dict() and d.usable["measured"] == round(u.fraction, 4)
    assert f"Usable coverage {100 * u.fraction:.1f}%</b> of the selected surface" in render(d)
    rows = read_dataset_manifest(ws.dataset_dir(PART, RUN))
    assert [r.status for r in rows] == [Status.OK]


@pytest.fixture(scope="module")
def vane_demo(tmp_path_factory):
    """The demo's manual cell on the twin (the vane in the gripper, regions 1-3 at 624 x 416 px): planned here
    with the library functions the demo calls (to keep the plan's own prediction), captured by the demo."""
    from simcell import twin_renderer

    twin_renderer()
    from imgpipe import demo
    from imgpipe.config import cell_geometry, load_workspace_cell
    from imgpipe.plan.cell import plan_for_cell, write_cell_plan

    vane = sim.VaneParams(n_chord=64, n_span=32)
    ws = demo.write_workspace(tmp_path_factory.mktemp("vane"), scene="mesh", size=SIZE, regions=[1, 2, 3], vane=vane,
                              area_per_sample_mm2=200.0)
    cp = plan_for_cell(ws.part_dir(1) / demo.MESH_NAME, cell_geometry(load_workspace_cell(ws), part_toml=ws.part_toml(1)),
                       seed=0, area_per_sample_mm2=200.0)
    cp.regions = cp.regions[:3]
    info = write_cell_plan(cp, ws.part_toml(1), 1, force=True)  # the demo's plan again (seeded): the same regions
    return ws, cp, info, demo.run_demo(ws, yes=True, reshoot=0)


def test_the_twins_measured_coverage_agrees_with_the_plans_prediction(vane_demo):
    from imgpipe.plan.replan import usable_coverage as planned_usable

    ws, cp, info, res = vane_demo
    run = res.capture.plan.run
    rows = read_dataset_manifest(ws.dataset_dir(1, run))
    ok = sorted(r.region for r in rows if r.status == Status.OK)
    assert ok, [(r.region, r.status, r.reason) for r in rows]
    # On the plan's own samples (its inspectable ones), of the regions that came out ok: the plan's figure.
    plan_pred = planned_usable(cp, info, ok)
    # The plan's headline is the same figure on its fresh verification samples (more of them, drawn apart).
    on_all = planned_usable(cp, info, [1, 2, 3])
    n_fresh = cp.result.fresh.counted
    assert n_fresh >= 10_000
    assert abs(info["usable_coverage"] - on_all) <= 3 * math.sqrt(on_all * (1 - on_all) / int(cp.result.inspectable.sum())) + 0.005
    res_ = cp.result
    on_plan = measure_usable_coverage(ws, 1, run, samples=res_.samples.subset(res_.inspectable))
    n = int(res_.inspectable.sum())
    # The robot's repeatability moves each view from the pose its mask was drawn for: a sample or two per region
    # near a mask's edge may change sides (1 sample = 100 / n %).
    assert abs(on_plan.fraction - plan_pred) <= 2.5 * len(ok) / n + 1e-9, (on_plan.fraction, plan_pred, n)
    # On fresh samples: the demo's figure, next to part.toml's prediction on the same samples.
    u = res.usable
    assert u.fraction is not None and u.predicted is not None and u.samples > 10_000
    assert res.runs[-1]["usable_coverage"] == round(u.fraction, 4)
    assert abs(u.fraction - u.predicted) < 0.015, (u.fraction, u.predicted)
    assert sorted(k for k, r in u.regions.items() if r.status == "ok") == ok
    assert u.to_dict() == measure_usable_coverage(ws, 1, run, predicted=True).to_dict()  # deterministic


def test_the_demo_command_shows_the_usable_coverage_at_80_columns_and_in_its_json(vane_demo):
    from typer.testing import CliRunner

    from imgpipe.cli import app

    ws = vane_demo[0]
    r = CliRunner().invoke(app, ["demo", "--yes", "--json", "-w", str(ws.root)], terminal_width=80)
    assert r.exit_code in (0, 1), r.output
    j = json.loads(r.stdout.strip().splitlines()[-1])
    u = j["usable_coverage"]
    assert 0 < u["measured"] <= 1 and 0 < u["predicted"] <= 1 and u["samples"] > 10_000
    assert j["runs"][-1]["usable_coverage"] == u["measured"]
    lines = r.output.splitlines()  # the table goes to stderr with --json
    table = [line for line in lines[next(i for i, line in enumerate(lines) if "where everything is" in line):]
             if not line.startswith("{")]
    assert max(len(line) for line in table) <= 80, "\n".join(table)
    flat = " ".join(" ".join(line.replace("│", " ").split()) for line in table)
    assert f"usable coverage measured {100 * u['measured']:.1f}%, predicted {100 * u['predicted']:.1f}%" in flat, flat
