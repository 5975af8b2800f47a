"""Capturing from the workbench's API: start, pause, resume and stop a sim capture, and a real robot's
confirmation (the engine asks the page, as the CLI asks at its prompt), through the CLI's own engine.

The runs are checked against what they left on disk: the journal's shots and faults, the images, the
dataset's manifest.csv. A real robot is a sim robot that says it is real (``is_real``), put where
:func:`imgpipe.capture.devices.devices` makes the robot (``simcell.real_looking_robots``).
"""

from __future__ import annotations

import json
import shutil
import threading
import time
from pathlib import Path

import pytest
from typer.testing import CliRunner

pytest.importorskip("fastapi")

from simcell import flat_ws, real_looking_robots  # noqa: E402
from workbench import page_client  # noqa: E402

from imgpipe.capture import devices as devices_module  # noqa: E402
from imgpipe.capture import engine as cap  # noqa: E402
from imgpipe.capture.journal import Journal, region_states  # noqa: E402
from imgpipe.capture.shots import ShotService  # noqa: E402
from imgpipe.camera.sim import SimCamera  # noqa: E402
from imgpipe.cli import app as cli_app  # noqa: E402
from imgpipe.config import load_workspace_cell  # noqa: E402
from imgpipe.dataset.records import read_dataset_manifest  # noqa: E402
from imgpipe.robot.sim import SimRobot  # noqa: E402
from imgpipe.ui.server import create_app  # noqa: E402
from imgpipe.workspace import Workspace  # noqa: E402

REGIONS = list(range(1, 7))


@pytest.fixture(scope="module")
def calibrated(tmp_path_factory) -> Path:
    """A demo workspace (flat scene, 6 regions, 0.3 s a shot) with its calibration images, made once."""
    root = tmp_path_factory.mktemp("capture-template") / "cell"
    ws = flat_ws(root, REGIONS, delay_s=0.3)
    r = CliRunner().invoke(cli_app, ["calibrate", "--part", "1", "-w", str(ws.root)])
    assert r.exit_code == 0, r.output
    return root


@pytest.fixture
def cws(calibrated, tmp_path) -> Workspace:
    root = tmp_path / "cell"
    shutil.copytree(calibrated, root)
    return Workspace(root)


@pytest.fixture
def plain(tmp_path) -> Workspace:
    """The same workspace without calibration images (enough for what refuses before a run)."""
    return flat_ws(tmp_path / "plain", REGIONS, delay_s=0.3)


@pytest.fixture
def real_robot(monkeypatch):
    """cell.toml's robot replaced by a sim robot that says it is real (the robots made, in order)."""
    return real_looking_robots(monkeypatch)


def _until(client, job: str, test, timeout: float = 120.0) -> dict:
    end = time.monotonic() + timeout
    while True:
        st = client.get(f"/api/captures/{job}").json()
        if test(st):
            return st
        assert time.monotonic() < end, st
        time.sleep(0.05)


def _ended(client, job: str) -> dict:
    return _until(client, job, lambda s: not s["active"])


def _journal(ws: Workspace, run: str) -> list[dict]:
    """The run's journal lines as written."""
    return [json.loads(line) for line in (ws.capture_dir(1) / run / "journal.jsonl").read_text().splitlines() if line.strip()]


def test_state_before_a_capture_names_the_devices_cell_toml_selects(plain):
    with page_client(create_app(plain, warm=False)) as c:
        assert c.get("/api/capture").json() == {
            "devices": {"robot": {"backend": "sim", "simulated": True}, "camera": {"backend": "sim", "simulated": True}},
            "capture": None}


def test_start_pause_and_resume_a_sim_capture(cws):
    with page_client(create_app(cws, warm=False)) as c:
        st = c.post("/api/parts/1/capture", json={"process": True})
        assert st.status_code == 202, st.text
        job, run = st.json()["job"], st.json()["run"]
        st = _until(c, job, lambda s: s["shots"] >= 1)
        # Announced as the CLI announces: both devices, simulated, with their descriptions.
        assert [(d["kind"], d["backend"], d["simulated"]) for d in st["devices"]] == [("robot", "sim", True), ("camera", "sim", True)]
        assert "simulated UR5e" in st["devices"][0]["detail"] and "390x260 px" in st["devices"][1]["detail"]
        # Another start while this one runs is refused: one robot.
        assert c.post("/api/parts/1/capture", json={}).status_code == 409
        assert c.post(f"/api/captures/{job}/pause").json()["state"] == "pausing"
        st = _ended(c, job)
        recs = _journal(cws, run)
        shots = [r for r in recs if r["event"] == "shot"]
        # Paused after the step in flight: some regions shot, the rest missing, journaled as an interrupt.
        assert st["state"] == "paused" and 1 <= len(shots) < len(REGIONS), (st, len(shots))
        assert st["shots"] == len(shots) and st["result"]["missing"] == REGIONS[len(shots):]
        assert [r["kind"] for r in recs if r["event"] == "fault"] == ["interrupted"]
        assert "paused from the workbench" in st["result"]["fault"]["message"]
        assert all((cws.capture_dir(1) / run / r["file"]).is_file() for r in shots)
        # Resume: the same run, only the missing regions.
        st = c.post("/api/parts/1/capture", json={"resume": run}).json()
        assert st["run"] == run and st["resume"] and st["done_before"] == REGIONS[:len(shots)]
        assert st["planned"] == len(REGIONS) - len(shots)
        st = _ended(c, st["job"])
        assert st["state"] == "done" and st["result"]["ok"], st
        states = region_states(Journal(cws.capture_dir(1) / run).read())
        assert sorted(k for k, v in states.items() if v.kept) == REGIONS
        # Processed as each shot landed, as `imgpipe capture --process`: every region in manifest.csv.
        rows = read_dataset_manifest(cws.dataset_dir(1, run) / "manifest.csv")
        assert sorted(r.region for r in rows) == REGIONS
        listed = c.get("/api/parts/1/runs").json()
        assert [(r["run"], r["captured"]["shots"], r["ended"]) for r in listed] == [(run, len(REGIONS), True)]


def test_stop_ends_the_run_at_once_and_keeps_its_shots(plain):
    cws = plain
    with page_client(create_app(cws, warm=False)) as c:
        st = c.post("/api/parts/1/capture", json={"process": False}).json()
        job, run = st["job"], st["run"]
        _until(c, job, lambda s: s["shots"] >= 1)
        assert c.post(f"/api/captures/{job}/stop").json()["state"] == "stopping"
        st = _ended(c, job)
        shots = [r for r in _journal(cws, run) if r["event"] == "shot"]
        assert st["state"] == "stopped" and len(shots) < len(REGIONS) and st["result"]["fault"]["kind"] == "interrupted"
        assert "stopped from the workbench" in st["result"]["fault"]["message"]
        assert not (cws.dataset_dir(1, run) / "manifest.csv").exists()  # process: false
        # Ended: nothing left to pause or stop.
        r = c.post(f"/api/captures/{job}/pause")
        assert r.status_code == 409 and r.json()["error"] == f"capture {job}: has ended (stopped); nothing to pause"
        assert c.post(f"/api/captures/{job}/stop").status_code == 409


def test_a_real_robot_waits_for_the_page_and_a_no_moves_nothing(plain, real_robot):
    cws = plain
    with page_client(create_app(cws, warm=False)) as c:
        st = c.post("/api/parts/1/capture", json={}).json()
        job, run = st["job"], st["run"]
        st = _until(c, job, lambda s: s["state"] == "confirm")
        plan = cap.plan_capture(cws, 1, run="shown")
        # The CLI's confirmation: the plan's table, the number of moves of a REAL robot, "Move the robot?".
        assert st["confirm"]["rows"] == plan.rows() and st["confirm"]["moves"] == len(REGIONS)
        assert st["confirm"]["text"] == f"{len(REGIONS)} moves of a REAL robot. Make sure the cell is clear."
        assert st["confirm"]["question"] == "Move the robot?" and st["confirm"]["robot"] == "ur_rtde"
        assert st["devices"][0] == {"kind": "robot", "backend": "ur_rtde", "detail": "stand-in for a real UR5e (tests)",
                                    "simulated": False}
        time.sleep(0.5)
        assert real_robot[0].moves == 0 and not (cws.capture_dir(1) / run).exists()
        # A bad answer is refused and answers nothing.
        assert c.post(f"/api/captures/{job}/confirm", json={"move": "yes"}).status_code == 400
        assert c.post(f"/api/captures/{job}/confirm", json={"move": False}).status_code == 200
        st = _ended(c, job)
        assert st["state"] == "refused" and st["message"] == "not confirmed: nothing moved"
        assert real_robot[0].moves == 0 and not (cws.capture_dir(1) / run).exists()
        assert c.post(f"/api/captures/{job}/confirm", json={"move": True}).status_code == 409  # no longer asking
        # Asked again, and confirmed: the robot moves and the run is shot.
        job = c.post("/api/parts/1/capture", json={"process": False}).json()["job"]
        _until(c, job, lambda s: s["state"] == "confirm")
        assert c.post(f"/api/captures/{job}/confirm", json={"move": True}).json()["state"] in ("opening", "running")
        st = _ended(c, job)
        assert st["state"] == "done" and real_robot[1].moves == len(REGIONS)


def test_stop_while_asking_is_a_no(plain, real_robot):
    cws = plain
    with page_client(create_app(cws, warm=False)) as c:
        st = c.post("/api/parts/1/capture", json={}).json()
        _until(c, st["job"], lambda s: s["state"] == "confirm")
        c.post(f"/api/captures/{st['job']}/stop")
        st = _ended(c, st["job"])
        assert st["state"] == "refused" and real_robot[0].moves == 0 and not (cws.capture_dir(1) / st["run"]).exists()


def test_stop_while_the_devices_open_moves_nothing(plain, monkeypatch):
    cws = plain
    opening, go = threading.Event(), threading.Event()
    made = real_looking_robots(monkeypatch)
    real_make = devices_module.make_robot

    def slow(cell, **kw):  # a robot that takes its time to connect
        opening.set()
        go.wait(30)
        return real_make(cell, **kw)

    monkeypatch.setattr(devices_module, "make_robot", slow)
    with page_client(create_app(cws, warm=False)) as c:
        st = c.post("/api/parts/1/capture", json={}).json()
        assert opening.wait(30) and st["state"] == "opening"
        assert c.post(f"/api/captures/{st['job']}/stop").json()["state"] == "stopping"
        go.set()
        st = _ended(c, st["job"])
        assert st["state"] == "stopped" and st["message"] == "before anything moved", st
        assert made[0].moves == 0 and not (cws.capture_dir(1) / st["run"]).exists()


def test_capture_requests_from_another_site_or_without_the_page_token_are_refused(plain):
    cws = plain
    a = create_app(cws, warm=False)
    with page_client(a) as c:
        r = c.post("/api/parts/1/capture", json={}, headers={"Origin": "http://evil.example"})
        assert r.status_code == 403 and "not this workbench" in r.json()["error"]
        r = c.post("/api/parts/1/capture", json={}, headers={"Sec-Fetch-Site": "cross-site"})
        assert r.status_code == 403
        r = c.post("/api/parts/1/capture", json={}, headers={"X-Imgpipe-Page": "stale"})
        assert r.status_code == 403 and "page token" in r.json()["error"]
        assert c.get("/api/capture").json()["capture"] is None and not cws.capture_dir(1).exists()


@pytest.mark.parametrize("body, status, says", [
    ({"process": "yes"}, 400, "process 'yes': expected true or false"),
    ({"yes": True}, 400, "capture options: expected"),
    ({"resume": "nosuchrun"}, 400, "nothing to resume"),
    ({"run": "../x"}, 400, "run"),
    ([1], 400, "capture options: expected"),
])
def test_bad_capture_options_are_refused_before_anything_opens(plain, body, status, says):
    cws = plain
    with page_client(create_app(cws, warm=False)) as c:
        r = c.post("/api/parts/1/capture", json=body)
        assert r.status_code == status and says in r.json()["error"], r.text
        assert c.get("/api/capture").json()["capture"] is None and not cws.capture_dir(1).exists()
        assert c.post("/api/parts/99/capture", json={}).status_code == 404
        assert c.get("/api/captures/capture-0000").status_code == 404
        assert c.post("/api/captures/capture-0000/pause").status_code == 404


def test_engine_stop_with_no_grace_says_so(plain):
    cws = plain
    cell = load_workspace_cell(cws)
    plan = cap.plan_capture(cws, 1, cell=cell, run="g0")
    robot = SimRobot(cell.sim_robot)
    robot.connect()
    camera = SimCamera(cell.sim_camera)
    camera.open()
    engine = cap.CaptureEngine(plan, robot=robot, shooter=ShotService(camera))
    engine.subscribe(lambda ev: ev.name == "shot" and engine.request_stop("stopped from a test", grace_s=0))
    res = engine.run()
    assert res.fault["kind"] == "interrupted" and res.fault["message"].startswith("stopped from a test")
    assert len(res.steps) == 1 and res.missing == REGIONS[1:]
    # A pause after a stop does not put the deadline back.
    engine2 = cap.CaptureEngine(cap.plan_capture(cws, 1, cell=cell, resume="g0"), robot=robot, shooter=ShotService(camera))
    engine2.request_stop("now", grace_s=0)
    engine2.request_stop("later")
    assert engine2._stop_reason == "now" and engine2._stop_deadline <= time.monotonic()


def test_a_server_going_down_pauses_its_capture_and_waits_for_it(plain):
    cws = plain
    a = create_app(cws, warm=False)
    with page_client(a) as c:
        st = c.post("/api/parts/1/capture", json={"process": False}).json()
        _until(c, st["job"], lambda s: s["shots"] >= 1)
        a.state.captures.shutdown()
        job = a.state.captures.current
        assert not job.thread.is_alive() and job.state == "paused", job.status()
        recs = _journal(cws, st["run"])
        # Journaled to its end (resumable), not cut off with the process.
        assert recs[-1]["event"] == "run_end" and [r["kind"] for r in recs if r["event"] == "fault"] == ["interrupted"]
        assert len([r for r in recs if r["event"] == "shot"]) < len(REGIONS)
