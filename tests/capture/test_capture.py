"""The capture runner on the sim cell: plan, poses recorded, faults, resume, safety, reshoot."""

from __future__ import annotations

import concurrent.futures as cf
import json
import os
from datetime import datetime, timezone
from pathlib import Path

import numpy as np
import pytest

from imgpipe.dataset.records import ShotRecord, Status
from imgpipe.capture import engine as cap
from imgpipe.capture.events import Moving
from imgpipe.capture.shots import ShotService
from imgpipe.dataset import live as live_processing
from imgpipe.camera.sim import SimCamera
from imgpipe.config import ConfigError, edit_toml
from imgpipe.capture.journal import Journal
from imgpipe.workspace import set_latest
from imgpipe.robot import kinematics as K
from imgpipe.robot.sim import SimRobot
from imgpipe.config import load_workspace_part

from simcell import SIZE, sim_devices, tiny_ws  # noqa: E402




def engine(plan, robot, cam, *, ws=None, processor=None, reshoot=1, progress=None, **options):
    """The engine with an in-process camera; with ``processor``: live processing (and reshoot) through it."""
    e = cap.CaptureEngine(plan, robot=robot, shooter=ShotService(cam), options=cap.RunOptions(**options))
    if progress is not None:
        e.subscribe(progress)
    if processor is not None:
        live_processing.attach(e, workspace=ws, reshoot=reshoot, processor=processor)
    return e


def run(plan, robot, cam, **kw):
    return engine(plan, robot, cam, **kw).run()


class Spy:
    """Wraps a robot: counts moves, records the joints and pose reported, can fake a real arm or a short stop."""

    def __init__(self, robot, *, is_real=False, joint_offset=0.0):
        self._r = robot
        self.is_real = is_real
        self.backend = "spy"
        self.moves = 0
        self.armed = False
        self.reported = []
        self.joint_offset = joint_offset

    def __getattr__(self, name):
        return getattr(self._r, name)

    def arm(self):
        self.armed = True

    def move_joints(self, q, **kw):
        self.moves += 1
        return self._r.move_joints(q, **kw)

    def joints(self):
        q = self._r.joints() + self.joint_offset
        self.reported.append(q.copy())
        return q


def test_run_names_sort_by_time_and_latest_points_at_the_run(tmp_path, monkeypatch):
    a = cap.default_run_name(datetime(2026, 12, 13, 9, 5, 1, tzinfo=timezone.utc))
    b = cap.default_run_name(datetime(2026, 12, 13, 18, 45, 1, tzinfo=timezone.utc))
    assert a == "20261213T090501Z" and sorted([b, a]) == [a, b]
    ws = tiny_ws(tmp_path)
    d = ws.capture_dir(1)
    d.mkdir(parents=True)
    set_latest(d, a)
    assert (d / "latest").is_symlink() and ws.run(1, "latest").name == a
    # No symlinks (e.g. some network shares): a text file holding the name.
    monkeypatch.setattr(os, "symlink", lambda *a, **k: (_ for _ in ()).throw(OSError("no symlinks")))
    set_latest(d, b)
    assert not (d / "latest").is_symlink() and ws.run(1, "latest").name == b
    with pytest.raises(ConfigError, match="run name"):
        cap.plan_capture(ws, 1, run="../evil")


def test_capture_records_the_actual_pose_at_each_shot(tmp_path):
    ws = tiny_ws(tmp_path, 3)
    cell, robot, cam = sim_devices(ws)
    spy = Spy(robot)
    plan = cap.plan_capture(ws, 1, cell=cell, run="r1")
    res = run(plan, spy, cam)
    assert res.ok and res.missing == [] and spy.moves == 3
    shots = Journal(plan.run_dir).records("shot")
    part = load_workspace_part(ws, 1)
    assert [s["region"] for s in shots] == [1, 2, 3]
    for s, q_seen in zip(shots, spy.reported):
        wp = np.array(part.region(s["region"]).waypoint)
        # Joints recorded = what the arm reported at the shot; nominal = FK of the waypoint.
        np.testing.assert_allclose(s["joints"], q_seen, atol=1e-12)
        np.testing.assert_allclose(K.pose_to_matrix(s["nominal_tcp"]), K.fk(wp), atol=1e-6)
        # The joints arrive; the TCP lands off the nominal pose (the sim's repeatability error),
        # and the recorded pose is that actual one.
        np.testing.assert_allclose(q_seen, wp, atol=cell.motion.joint_tol_rad)
        assert np.linalg.norm(np.array(s["tcp_pose"][:3]) - s["nominal_tcp"][:3]) > 1e-5
        # The sim camera rendered from exactly these poses.
        from imgpipe import synth

        H = synth.camera_homography(s["nominal_tcp"], s["tcp_pose"], size=SIZE)
        np.testing.assert_allclose(json.loads(s["exif"]["sim_H"]), H, atol=1e-9)
        assert (plan.run_dir / s["file"]).is_file()
    man = json.loads((plan.run_dir / "manifest.json").read_text())
    assert [m["region"] for m in man["shots"]] == [1, 2, 3] and all(m["joints"] for m in man["shots"])
    assert ws.run(1, "latest").name == "r1"
    with pytest.raises(ConfigError, match="already exists"):
        cap.plan_capture(ws, 1, cell=cell, run="r1")


def test_protective_stop_keeps_shots_and_resume_shoots_only_the_missing(tmp_path):
    ws = tiny_ws(tmp_path, 4, faults={"protective_stop": [2]})
    cell, robot, cam = sim_devices(ws)
    plan = cap.plan_capture(ws, 1, cell=cell, run="f")
    res = run(plan, robot, cam)
    assert res.fault["kind"] == "protective_stop" and res.fault["region"] == 3
    assert res.missing == [3, 4] and not res.ok
    recs = Journal(plan.run_dir).records()
    assert [r["region"] for r in recs if r["event"] == "shot"] == [1, 2]
    assert any(r["event"] == "fault" and r["kind"] == "protective_stop" for r in recs)
    assert [m["region"] for m in res.manifest["shots"]] == [1, 2]
    before = {p.name: p.stat().st_mtime_ns for p in plan.run_dir.glob("region_*.jpg")}

    # The operator clears the cause; a fresh robot connection without the fault.
    with edit_toml(ws.cell_toml) as doc:
        doc["sim_robot"]["faults"] = {}
    cell, robot, cam = sim_devices(ws)
    plan2 = cap.plan_capture(ws, 1, cell=cell, resume="latest")
    assert plan2.run == "f" and plan2.regions == [3, 4] and plan2.done == [1, 2]
    spy = Spy(robot)
    res2 = run(plan2, spy, cam)
    assert res2.ok and spy.moves == 2
    assert [m["region"] for m in res2.manifest["shots"]] == [1, 2, 3, 4]
    after = {p.name: p.stat().st_mtime_ns for p in plan.run_dir.glob("region_*.jpg")}
    assert all(after[k] == v for k, v in before.items())  # shots kept, not re-taken
    assert cap.plan_capture(ws, 1, cell=cell, resume="f").steps == []


def test_a_wrong_exposure_stops_the_run_and_the_shot_is_not_used(tmp_path):
    ws = tiny_ws(tmp_path, 3)
    cell, robot, _ = sim_devices(ws)
    # The body silently shoots region 2 at ISO 6400 (mode dial off M): the EXIF check must catch it.
    cam = SimCamera(cell.sim_camera.model_copy(update={"faults": {"wrong_exposure": [1]}}))
    cam.open()
    plan = cap.plan_capture(ws, 1, cell=cell)
    res = run(plan, robot, cam)
    assert res.fault["kind"] == "camera_settings" and "iso" in res.fault["message"]
    assert res.missing == [2, 3]
    rej = Journal(plan.run_dir).records("reject")
    assert [r["file"] for r in rej] == ["region_02.jpg"] and (plan.run_dir / "region_02.jpg").is_file()
    assert [m["region"] for m in res.manifest["shots"] if not m["rejected"]] == [1]
    assert cap.plan_capture(ws, 1, cell=cell, resume=plan.run).regions == [2, 3]


def test_arrival_is_checked_against_the_joint_tolerance(tmp_path):
    ws = tiny_ws(tmp_path, 2)
    cell, robot, cam = sim_devices(ws)
    tol = cell.motion.joint_tol_rad
    spy = Spy(robot, joint_offset=1.5 * tol)  # the arm stopped short of every waypoint
    plan = cap.plan_capture(ws, 1, cell=cell)
    res = run(plan, spy, cam)
    assert res.fault["kind"] == "not_arrived" and res.missing == [1, 2]
    assert Journal(plan.run_dir).records("shot") == []


def test_a_real_robot_moves_only_after_confirmation(tmp_path, monkeypatch):
    ws = tiny_ws(tmp_path, 2)
    cell, robot, cam = sim_devices(ws)
    plan = cap.plan_capture(ws, 1, cell=cell)
    real = Spy(robot, is_real=True)
    with pytest.raises(cap.NotConfirmed):
        run(plan, real, cam)
    with pytest.raises(cap.NotConfirmed):
        run(plan, real, cam, confirm=lambda p: False)
    assert real.moves == 0 and not real.armed and not plan.run_dir.exists()
    # The CLI's prompt refuses when stdin is not a terminal.
    from imgpipe.cli import capture as cli

    monkeypatch.setattr("sys.stdin.isatty", lambda: False)
    assert cli._confirm(plan) is False
    res = run(plan, real, cam, yes=True)
    assert res.ok and real.armed and real.moves == 2


def test_dry_run_prints_the_plan_and_moves_nothing(tmp_path):
    from typer.testing import CliRunner

    from imgpipe.cli import app

    ws = tiny_ws(tmp_path, 3)
    r = CliRunner().invoke(app, ["capture", "--part", "1", "--dry-run", "--json", "-w", str(ws.root)])
    assert r.exit_code == 0, r.output
    plan = json.loads(r.stdout.strip().splitlines()[-1])
    assert [s["region"] for s in plan["steps"]] == [1, 2, 3] and plan["motion"]["speed_rad_s"] == 0.25
    assert not ws.capture_dir(1).exists()


def test_calibrate_dry_run_and_nothing_to_do_print_json(tmp_path):
    # Issue 27 item 12: `calibrate --dry-run --json` printed nothing on stdout.
    from typer.testing import CliRunner

    from imgpipe.cli import app

    ws = tiny_ws(tmp_path, 3)
    r = CliRunner().invoke(app, ["calibrate", "--part", "1", "--dry-run", "--json", "-w", str(ws.root)])
    assert r.exit_code == 0, r.output
    plan = json.loads(r.stdout)
    assert plan["kind"] == "calibrate" and [s["region"] for s in plan["steps"]] == [1, 2, 3]
    assert not plan["run_dir"].startswith(str(ws.capture_dir(1)))
    # Nothing to do (every calibration image there, --only-missing): still one object, saying so.
    args = ["calibrate", "--part", "1", "--only-missing", "--json", "-w", str(ws.root)]
    r = CliRunner().invoke(app, args)
    assert r.exit_code == 0, r.output
    doc = json.loads(r.stdout)
    assert doc["nothing_to_do"] is False and doc["installed"] == [1, 2, 3]
    r = CliRunner().invoke(app, args)
    assert r.exit_code == 0, r.output
    doc = json.loads(r.stdout)
    assert doc["nothing_to_do"] is True and doc["installed"] == [] and doc["part"] == 1


class FakeProcessor:
    """Stands in for the background worker: quarantines chosen (region, attempt) shots."""

    def __init__(self, bad):
        self.bad = set(bad)
        self.seen = []

    def submit(self, path, region, prefetch=None):
        attempt = 1 if "_a" not in Path(path).stem else int(Path(path).stem.rsplit("_a", 1)[1])
        self.seen.append((region, attempt))
        f = cf.Future()
        status = Status.QUARANTINED if (region, attempt) in self.bad else Status.OK
        f.set_result(ShotRecord(file=Path(path).name, region=region, status=status,
                                reason="registration rejected: too few inliers" if status != Status.OK else ""))
        return f

    def close(self):
        pass


def test_reshoot_retakes_a_quarantined_region_and_the_manifest_uses_the_retake(tmp_path):
    ws = tiny_ws(tmp_path, 3)
    cell, robot, cam = sim_devices(ws)
    spy = Spy(robot)
    plan = cap.plan_capture(ws, 1, cell=cell, run="rs")
    proc = FakeProcessor({(2, 1)})
    res = run(plan, spy, cam, ws=ws, processor=proc, reshoot=1)
    assert res.ok and spy.moves == 4 and proc.seen == [(1, 1), (2, 1), (3, 1), (2, 2)]
    recs = Journal(plan.run_dir).records()
    assert [(r["region"], r["attempt"]) for r in recs if r["event"] == "shot"] == [(1, 1), (2, 1), (3, 1), (2, 2)]
    assert [r["file"] for r in recs if r["event"] == "reject"] == ["region_02.jpg"]
    man = {m["region"]: m for m in res.manifest["shots"]}
    assert man[2]["file"] == "region_02_a2.jpg" and man[2]["attempt"] == 2 and man[1]["file"] == "region_01.jpg"


def test_reshoot_gives_up_after_k_attempts(tmp_path):
    ws = tiny_ws(tmp_path, 2)
    cell, robot, cam = sim_devices(ws)
    plan = cap.plan_capture(ws, 1, cell=cell)
    proc = FakeProcessor({(1, a) for a in range(1, 5)})
    res = run(plan, robot, cam, ws=ws, processor=proc, reshoot=2)
    assert proc.seen == [(1, 1), (2, 1), (1, 2), (1, 3)]
    assert res.quarantined == [1] and res.missing == [] and not res.ok
    # The manifest still lists the region (its last attempt), flagged as rejected.
    m = {s["region"]: s for s in res.manifest["shots"]}
    assert m[1]["file"] == "region_01_a3.jpg" and m[1]["rejected"] is True


def test_cli_refuses_to_move_a_real_robot_without_a_terminal_or_yes(tmp_path, monkeypatch):
    from typer.testing import CliRunner

    from imgpipe.cli import app

    ws = tiny_ws(tmp_path, 2)
    made = []

    def make_robot(cell, connect=True, **kw):
        made.append(Spy(SimRobot(cell.sim_robot), is_real=True))
        return made[-1]

    monkeypatch.setattr("imgpipe.capture.devices.make_robot", make_robot)
    r = CliRunner().invoke(app, ["capture", "--part", "1", "-w", str(ws.root)], input="y\n")
    assert r.exit_code == 1 and "nothing moved" in r.output and "REAL ROBOT" in r.output
    assert made[0].moves == 0 and not made[0].armed
    r = CliRunner().invoke(app, ["capture", "--part", "1", "--yes", "-w", str(ws.root)])
    assert r.exit_code == 0, r.output
    assert made[1].moves == 2 and made[1].armed


def test_sigterm_finishes_the_step_in_flight_then_stops_resumably(tmp_path):
    import signal

    ws = tiny_ws(tmp_path, 4)
    cell, robot, cam = sim_devices(ws)
    plan = cap.plan_capture(ws, 1, cell=cell, run="t")

    def progress(ev):
        if isinstance(ev, Moving) and ev.region == 2:  # mid-step: the move to region 2 is under way
            os.kill(os.getpid(), signal.SIGTERM)

    outside = []

    def handler(*_):  # stands in for the default (which would kill pytest) if the runner installs none
        outside.append(1)

    before = signal.signal(signal.SIGTERM, handler)
    try:
        res = run(plan, robot, cam, progress=progress)
        assert signal.getsignal(signal.SIGTERM) is handler and not outside  # the runner's own, then restored
    finally:
        signal.signal(signal.SIGTERM, before)
    assert res.fault["kind"] == "interrupted" and "SIGTERM" in res.fault["message"]
    recs = Journal(plan.run_dir).records()
    assert [r["region"] for r in recs if r["event"] == "shot"] == [1, 2]  # region 2 was finished, not cut off
    assert any(r["event"] == "fault" and r["kind"] == "interrupted" for r in recs)
    assert res.missing == [3, 4]
    cell, robot, cam = sim_devices(ws)
    res2 = run(cap.plan_capture(ws, 1, cell=cell, resume="t"), robot, cam)
    assert res2.ok and [m["region"] for m in res2.manifest["shots"]] == [1, 2, 3, 4]


@pytest.mark.timeout(120)
def test_sigterm_during_a_huge_settle_stops_at_the_deadline_without_shooting(tmp_path):
    import signal
    import time

    ws = tiny_ws(tmp_path, 2)
    cell, robot, cam = sim_devices(ws)
    plan = cap.plan_capture(ws, 1, cell=cell, run="long")
    plan.motion = plan.motion.model_copy(update={"settle_s": 3600.0})  # an hour's settle: a typo in cell.toml

    def progress(ev):
        if isinstance(ev, Moving) and ev.region == 1:
            os.kill(os.getpid(), signal.SIGTERM)

    before = signal.signal(signal.SIGTERM, lambda *_: None)
    try:
        t0 = time.monotonic()
        res = run(plan, robot, cam, progress=progress, stop_grace_s=0.5)
        took = time.monotonic() - t0
    finally:
        signal.signal(signal.SIGTERM, before)
    assert took < 30  # the deadline (0.5 s after SIGTERM), not the hour
    assert res.fault["kind"] == "interrupted" and "did not finish within 0.5 s" in res.fault["message"]
    recs = Journal(plan.run_dir).records()
    assert [r for r in recs if r["event"] == "shot"] == []  # never shot an unsettled arm
    assert any(r["event"] == "fault" and r["kind"] == "interrupted" for r in recs)
    assert res.missing == [1, 2] and cap.plan_capture(ws, 1, cell=cell, resume="long").regions == [1, 2]


def test_in_process_camera_retries_are_journaled_like_the_daemons(tmp_path):
    ws = tiny_ws(tmp_path, 3)
    cell, robot, _ = sim_devices(ws)
    # shot indices: 0 busy (retried), 1 ok, 2 ok, then 3 4 5 time out: region 3 fails after 2 retries
    cam = SimCamera(cell.sim_camera.model_copy(update={"faults": {"busy": [0], "timeout": [3, 4, 5]}}))
    cam.open()
    plan = cap.plan_capture(ws, 1, cell=cell, run="rt")
    res = cap.CaptureEngine(plan, robot=robot, shooter=ShotService(cam, backoff_s=0.0)).run()
    assert res.fault["kind"] == "camera_timeout" and res.missing == [3]
    recs = Journal(plan.run_dir).records()
    retries = [(r["region"], r["code"], r["retry"], r["attempt"]) for r in recs if r["event"] == "fault" and "code" in r]
    assert retries == [(1, "busy", 0, 1), (3, "timeout", 0, 1), (3, "timeout", 1, 1), (3, "timeout", 2, 1)]
    shots = {r["region"]: r for r in recs if r["event"] == "shot"}
    assert shots[1]["retries"] == 1 and shots[2]["retries"] == 0


def test_run_name_latest_is_refused_and_no_folder_is_made(tmp_path):
    from typer.testing import CliRunner

    from imgpipe.cli import app

    ws = tiny_ws(tmp_path, 2)
    with pytest.raises(ConfigError, match="reserved"):
        cap.plan_capture(ws, 1, run="latest")
    r = CliRunner().invoke(app, ["capture", "--part", "1", "--run", "latest", "--yes", "-w", str(ws.root)])
    assert r.exit_code == 2 and "reserved" in r.output
    assert not (ws.capture_dir(1) / "latest").exists()
    # and a normal capture afterwards is fine
    r = CliRunner().invoke(app, ["capture", "--part", "1", "--run", "ok1", "--yes", "-w", str(ws.root)])
    assert r.exit_code == 0, r.output
    assert ws.run(1, "latest").name == "ok1"


def test_reshoot_without_process_is_refused(tmp_path):
    from typer.testing import CliRunner

    from imgpipe.cli import app

    ws = tiny_ws(tmp_path, 2)
    r = CliRunner().invoke(app, ["capture", "--part", "1", "--reshoot", "2", "--yes", "-w", str(ws.root)])
    assert r.exit_code == 2
    lines = [x for x in r.output.splitlines() if x.strip()]
    assert len(lines) == 1 and "--reshoot" in lines[0] and "--process" in lines[0], r.output
    assert not ws.capture_dir(1).exists()  # nothing moved, nothing shot


def test_the_robot_protocol_declares_every_verb_the_engine_uses():
    from imgpipe.robot.base import Robot

    for verb in ("backend", "is_real", "arm", "state", "move_joints", "joints", "tcp_pose", "nominal_tcp", "stop"):
        assert hasattr(Robot, verb) or verb in Robot.__annotations__, verb
    from imgpipe.config import SimRobotOptions

    assert isinstance(SimRobot(SimRobotOptions()), Robot)


def test_progress_bar_counts_shots_and_estimates_the_time_left_at_80_columns():
    import io
    from pathlib import Path as P

    from rich.console import Console

    from imgpipe.capture.events import Reshooting, RunEnded, RunStarted, ShotSaved
    from imgpipe.cli import capture as cli

    now = [0.0]
    out = io.StringIO()
    con = Console(file=out, width=80, force_terminal=False, color_system=None)
    bar = cli._RunProgress(out=con, get_time=lambda: now[0])

    def shown():
        c = Console(file=io.StringIO(), width=80, color_system=None, record=True)
        c.print(bar.progress.get_renderable())
        return c.export_text().strip()

    with bar:
        bar(RunStarted("r1", 1, "capture", 4, (), "in-process", P("/x"), (1, 2, 3, 4)))
        for k in (1, 2):
            now[0] += 10.0  # one shot every 10 s
            bar(ShotSaved(k, 1, f"region_0{k}.jpg", P("/x"), 1.0))
        line = shown()
        assert "2/4" in line and "elapsed 0:00:20" in line
        assert "ETA 0:00:20" in line  # two shots left at 10 s each
        bar(Reshooting(2, 2, 1))  # a reshoot adds a shot to do
        assert "2/5" in shown()
        bar(RunEnded((), (), None))
    assert all(len(x) <= 80 for x in shown().splitlines())


def test_capture_and_calibrate_show_a_progress_bar(tmp_path):
    import re

    from typer.testing import CliRunner

    from imgpipe.cli import app

    ws = tiny_ws(tmp_path, 3)
    for args in (["calibrate", "--part", "1"], ["capture", "--part", "1", "--run", "p1"]):
        r = CliRunner().invoke(app, [*args, "--yes", "-w", str(ws.root)], env={"COLUMNS": "80"})
        assert r.exit_code == 0, r.output
        bars = [x for x in r.output.splitlines() if re.search(r"3/3 elapsed \d:\d\d:\d\d ETA \d:\d\d:\d\d", x)]
        assert len(bars) == 1 and bars[0].startswith(args[0][:7]), r.output
        assert all(len(x) <= 80 for x in r.output.splitlines()), r.output


def test_request_stop_pauses_after_the_step_in_flight_and_the_run_resumes(tmp_path):
    ws = tiny_ws(tmp_path, 3)
    cell, robot, cam = sim_devices(ws)
    plan = cap.plan_capture(ws, 1, cell=cell, run="pz")
    e = engine(plan, robot, cam)
    e.subscribe(lambda ev: e.request_stop("operator pause") if isinstance(ev, Moving) and ev.region == 2 else None)
    res = e.run()
    assert res.fault["kind"] == "interrupted" and res.fault["message"].startswith("operator pause")
    assert [r["region"] for r in Journal(plan.run_dir).records("shot")] == [1, 2] and res.missing == [3]
    cell, robot, cam = sim_devices(ws)
    res2 = run(cap.plan_capture(ws, 1, cell=cell, resume="pz"), robot, cam)
    assert res2.ok and [m["region"] for m in res2.manifest["shots"]] == [1, 2, 3]
