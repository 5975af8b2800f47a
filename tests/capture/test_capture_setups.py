"""Capture over several fixture set-ups (issue 29 item 3): set-up by set-up, the operator asked to turn the part
between them, each change journaled; the twin renders each region with its set-up's part pose."""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
import pytest

from imgpipe.camera.sim import SimCamera
from imgpipe.capture import engine as cap
from imgpipe.capture.events import Moving
from imgpipe.capture.journal import Journal, SetupRecord, decode, encode
from imgpipe.capture.shots import ShotService
from imgpipe.config import edit_toml, load_workspace_cell, load_workspace_part
from imgpipe.workspace import Workspace

from simcell import sim_devices, tiny_ws  # noqa: E402

ROOT = Path(__file__).resolve().parents[2]
POSES = [((-500.0, -130.0, 50.0), (0.0, 0.0, 0.0)), ((-480.0, -120.0, 60.0), (3.141593, 0.0, 0.0))]


def _with_setups(ws: Workspace, part_id: int, setups: dict[int, int]) -> None:
    """Give part ``part_id`` the two [[part.setup]] poses and each listed region its set-up."""
    import tomlkit

    with edit_toml(ws.part_toml(part_id)) as doc:
        aot = tomlkit.aot()
        for pos, rot in POSES:
            t = tomlkit.table()
            t["position_mm"], t["rotvec_rad"] = list(pos), list(rot)
            aot.append(t)
        doc["part"]["setup"] = aot
        for r in doc["region"]:
            if r["id"] in setups:
                r["setup"] = setups[r["id"]]




def _run(plan, robot, cam, log, **options):
    e = cap.CaptureEngine(plan, robot=robot, shooter=ShotService(cam), options=cap.RunOptions(**options))
    e.subscribe(lambda ev: log.append(("move", ev.region)) if isinstance(ev, Moving) else None)
    return e.run()


def test_regions_are_shot_setup_by_setup_with_a_prompt_between(tmp_path):
    ws = tiny_ws(tmp_path, 4)
    _with_setups(ws, 1, {1: 1, 2: 2, 3: 1, 4: 2})
    cell, robot, cam = sim_devices(ws)
    plan = cap.plan_capture(ws, 1, cell=cell, run="s")
    assert plan.regions == [1, 3, 2, 4] and [s.setup for s in plan.steps] == [1, 1, 2, 2]
    log: list = []

    def turn(p, setup, previous, pose):
        log.append(("turn", setup, previous, pose.position_mm))
        return True

    res = _run(plan, robot, cam, log, turn=turn)
    assert res.ok
    assert log == [("move", 1), ("move", 3), ("turn", 2, 1, POSES[1][0]), ("move", 2), ("move", 4)]
    recs = Journal(plan.run_dir).read(SetupRecord)
    assert [(r.setup, r.previous, r.confirmed_by, r.region) for r in recs] == [(1, None, "run start", 1), (2, 1, "operator", 2)]
    assert recs[1].position_mm == list(POSES[1][0]) and recs[1].rotvec_rad == list(POSES[1][1])
    # Set-up records come between the shots of the set-ups they separate.
    events = [(d["event"], d.get("region")) for d in Journal(plan.run_dir).records() if d["event"] in ("shot", "setup")]
    assert events == [("setup", 1), ("shot", 1), ("shot", 3), ("setup", 2), ("shot", 2), ("shot", 4)]
    assert decode(encode(recs[1])) == recs[1]


def test_an_unanswered_turn_stops_the_run_and_resume_with_yes_goes_on(tmp_path):
    ws = tiny_ws(tmp_path, 4)
    _with_setups(ws, 1, {1: 1, 2: 1, 3: 2, 4: 2})
    cell, robot, cam = sim_devices(ws)
    plan = cap.plan_capture(ws, 1, cell=cell, run="t")
    log: list = []
    res = _run(plan, robot, cam, log)  # nobody to ask, no --yes
    assert res.fault["kind"] == "setup_not_confirmed" and "set-up 2" in res.fault["message"]
    assert res.missing == [3, 4] and log == [("move", 1), ("move", 2)]
    plan2 = cap.plan_capture(ws, 1, cell=cell, resume="t")
    assert plan2.regions == [3, 4]
    log2: list = []
    res2 = _run(plan2, robot, cam, log2, yes=True, turn=lambda *a: pytest.fail("--yes answers the prompt"))
    assert res2.ok and log2 == [("move", 3), ("move", 4)]
    recs = Journal(plan.run_dir).read(SetupRecord)
    # The resumed run knew the part was still in set-up 1, so the change was asked for (and --yes answered).
    assert [(r.setup, r.previous, r.confirmed_by) for r in recs] == [(1, None, "run start"), (2, 1, "--yes")]


def test_a_reshoot_pass_starts_in_the_setup_the_part_is_in(tmp_path):
    from imgpipe.capture.events import PassEnded

    ws = tiny_ws(tmp_path, 4)
    _with_setups(ws, 1, {1: 1, 2: 1, 3: 2, 4: 2})
    cell, robot, cam = sim_devices(ws)
    plan = cap.plan_capture(ws, 1, cell=cell, run="r")
    e = cap.CaptureEngine(plan, robot=robot, shooter=ShotService(cam), options=cap.RunOptions(yes=True))
    log: list = []
    e.subscribe(lambda ev: log.append(ev.region) if isinstance(ev, Moving) else None)

    def again(ev):
        if isinstance(ev, PassEnded) and ev.round == 0:
            for region in (1, 4, 2):
                e.enqueue(plan.step_for(region, 2))

    e.subscribe(again)
    assert e.run().fault is None
    assert log == [1, 2, 3, 4, 4, 1, 2]  # the part is in set-up 2 after the pass: region 4 first, then one turn
    recs = Journal(plan.run_dir).read(SetupRecord)
    assert [(r.setup, r.previous) for r in recs] == [(1, None), (2, 1), (1, 2)]


def test_a_part_without_setups_is_captured_as_before(tmp_path):
    ws = tiny_ws(tmp_path, 3)
    cell, robot, cam = sim_devices(ws)
    plan = cap.plan_capture(ws, 1, cell=cell, run="u")
    log: list = []
    assert _run(plan, robot, cam, log).ok and [m for _, m in log] == [1, 2, 3]
    assert Journal(plan.run_dir).read(SetupRecord) == []


def test_the_twin_renders_each_region_at_its_setups_part_pose(tmp_path):
    pytest.importorskip("trimesh")
    from imgpipe import sim
    from imgpipe.camera.base import ShotView
    from imgpipe.dataset import twin

    root = tmp_path / "ws"
    root.mkdir()
    # The shipped twin (mesh scene, part 1 with its mesh), the camera moved onto the arm.
    (root / "cell.toml").write_text((ROOT / "cell.toml").read_text()
                                 .replace('mount = "part_in_gripper"', 'mount = "camera_on_arm"')
                                 .replace("[motion]\n", "[motion]\ntcp_offset = [0.0, 0.0, 0.15, 0.0, 0.0, 0.0]\n"))
    shutil.copytree(ROOT / "calibration", root / "calibration")
    ws = Workspace(root)
    _with_setups(ws, 1, {2: 2})
    with edit_toml(ws.part_toml(1)) as doc:
        doc["part"]["pose"] = {"position_mm": list(POSES[0][0]), "rotvec_rad": list(POSES[0][1])}
    part = load_workspace_part(ws, 1)
    cell = load_workspace_cell(ws)
    cam = SimCamera(cell.sim_camera, workspace=ws, cell=cell)
    own = part.pose or cell.part_pose
    for rid, pose in ((1, own), (2, part.setup[1])):
        tcp = part.region(rid).tcp_pose
        want = sim.camera_part_transform(cell.mount, tcp, part_pose_mm=(pose.position_mm, pose.rotvec_rad))
        T, _ = cam._T_camera_part(part, ShotView(part=1, region=rid, nominal_tcp=tcp, actual_tcp=tcp))
        np.testing.assert_allclose(T, want, atol=1e-9)
        np.testing.assert_allclose(twin.cell_camera_part(sim, cell, part, tcp, rid), want, atol=1e-9)
    # Region 2 is seen from another pose than [part.pose] gives.
    other = sim.camera_part_transform(cell.mount, part.region(2).tcp_pose,
                                      part_pose_mm=(own.position_mm, own.rotvec_rad))
    assert not np.allclose(twin.cell_camera_part(sim, cell, part, part.region(2).tcp_pose, 2), other)


def test_the_arm_goes_home_before_the_part_is_turned(tmp_path):
    from imgpipe.capture.waypoints import HOME_Q

    ws = tiny_ws(tmp_path, 4)
    _with_setups(ws, 1, {1: 1, 2: 1, 3: 2, 4: 2})
    cell, robot, cam = sim_devices(ws)
    plan = cap.plan_capture(ws, 1, cell=cell, run="h")
    last = np.asarray(plan.step_for(2, 0).waypoint, float)
    assert np.abs(last - np.asarray(HOME_Q)).max() > 0.05  # the last waypoint of set-up 1 is not home
    at_prompt: list = []

    def turn(p, setup, previous, pose):
        at_prompt.append(np.asarray(robot.joints(), float))
        return True

    log: list = []
    assert _run(plan, robot, cam, log, turn=turn).ok
    assert len(at_prompt) == 1
    # The sim arm lands within its repeatability (well under 2 mrad) of the commanded joints.
    assert np.abs(at_prompt[0] - np.asarray(HOME_Q)).max() < 2e-3, at_prompt[0]
    assert [m for k, m in log if k == "move"] == [1, 2, 3, 4]
