"""The whole flow on the sim cell, through the command line.

Record waypoints in freedrive, calibrate, capture with --process, a fault
mid-run then --resume, capture through the daemon, process; the sim's known
pose errors must be recovered by registration (mean corner error, px).
"""

from __future__ import annotations

import json
import threading

import numpy as np
import pytest
from typer.testing import CliRunner

from imgpipe.dataset.records import read_dataset_manifest
from imgpipe import demo
from imgpipe.dataset.summary import ground_truth_errors
from imgpipe.sim import flat
from imgpipe.capture import waypoints as wp
from imgpipe.cli import app
from imgpipe.config import edit_toml
from imgpipe.capture.journal import Journal
from imgpipe.robot.sim import SimRobot
from imgpipe.config import load_workspace_part, load_workspace_cell

SIZE = (780, 520)
N = 4
#: Registration must recover the sim's pose error to this, mean corner error in px at 780 px width
#: (the pose errors themselves move the corners by about 5-15 px here).
MAX_CORNER_ERR_PX = 0.6


def cli(*args):
    r = CliRunner().invoke(app, [str(a) for a in args])
    return r


@pytest.fixture
def flow_ws(tmp_path):
    ws = demo.write_workspace(tmp_path / "cell", size=SIZE, regions=list(range(1, N + 1)))
    with edit_toml(ws.part_toml(1)) as doc:  # start without waypoints: the operator records them
        for t in doc["region"]:
            del t["waypoint"]
            del t["tcp_pose"]
    return ws


def _check_ground_truth(ws, run, expect_regions):
    errs = ground_truth_errors(ws, 1, run)
    assert sorted(errs) == expect_regions
    # Not trivially zero: the shots really were off their nominal pose.
    from imgpipe import synth

    chosen = {r["region"]: r for r in Journal(ws.capture_dir(1) / run).records("shot")}
    moved = [synth.corner_error(np.array(json.loads(r["exif"]["sim_H"])), np.eye(3), SIZE) for r in chosen.values()]
    assert min(moved) > 1.0
    assert max(errs.values()) < MAX_CORNER_ERR_PX, errs


def test_whole_flow_on_the_sim_cell(flow_ws):
    ws = flow_ws
    w = ("-w", ws.root)
    assert cli("waypoints", "validate", "--part", 1, *w).exit_code == 2

    # 1. Record: the operator pushes the arm to each region and presses Enter.
    cell = load_workspace_cell(ws)
    robot = SimRobot(cell.sim_robot)
    robot.connect()
    targets = [q for q, _ in flat.waypoints()[:N]]
    keys = iter(targets + ["q"])

    def read(prompt):
        k = next(keys)
        if isinstance(k, str):
            return k
        robot.push_to(k)
        return ""

    wp.record(load_workspace_part(ws, 1), robot, read=read, say=lambda s: None)
    assert cli("waypoints", "validate", "--part", 1, *w).exit_code == 0

    # 2. Calibrate.
    r = cli("calibrate", "--part", 1, *w)
    assert r.exit_code == 0, r.output
    assert all((ws.part_dir(1) / f"region_{i:02d}.jpg").is_file() for i in range(1, N + 1))

    # 3. Capture with --process; a protective stop on the 3rd move.
    with edit_toml(ws.cell_toml) as doc:
        doc["sim_robot"]["faults"] = {"protective_stop": [2]}
    r = cli("capture", "--part", 1, "--run", "r1", "--process", "--no-daemon", "--json", *w)
    assert r.exit_code == 1, r.output
    out = json.loads(r.stdout.strip().splitlines()[-1])
    assert out["fault"]["kind"] == "protective_stop" and out["missing"] == [3, 4]
    assert "--resume r1" in r.output
    # 4. The cause is cleared; resume shoots only regions 3 and 4.
    with edit_toml(ws.cell_toml) as doc:
        doc["sim_robot"]["faults"] = {}
    r = cli("capture", "--part", 1, "--resume", "latest", "--process", "--no-daemon", "--json", *w)
    assert r.exit_code == 0, r.output
    out = json.loads(r.stdout.strip().splitlines()[-1])
    assert [s["region"] for s in out["shots"]] == [3, 4]
    shots = Journal(ws.capture_dir(1) / "r1").records("shot")
    assert [s["region"] for s in shots] == [1, 2, 3, 4]
    recs = {x.region: x for x in _records(ws, "r1")}
    assert sorted(recs) == [1, 2, 3, 4] and all(x.status.written for x in recs.values())
    _check_ground_truth(ws, "r1", [1, 2, 3, 4])


def _records(ws, run):
    return read_dataset_manifest(ws.dataset_dir(1, run))


def test_capture_through_the_daemon_then_process(flow_ws):
    from imgpipe.capture.daemon import CaptureDaemon

    ws = flow_ws
    w = ("-w", ws.root)
    # Waypoints from the demo part; calibration first (in-process camera).
    wp.write(load_workspace_part(ws, 1), [wp.Waypoint(tuple(q), tuple(p)) for q, p in flat.waypoints()[:N]])
    assert cli("calibrate", "--part", 1, *w).exit_code == 0
    d = CaptureDaemon(ws, port=0, log=lambda m: None)
    d.start()
    t = threading.Thread(target=d.serve_forever, daemon=True)
    t.start()
    try:
        r = cli("capture", "--part", 1, "--run", "viad", "--json", *w)
        assert r.exit_code == 0, r.output
    finally:
        d.request_stop()
        t.join(10)
    run_dir = ws.capture_dir(1) / "viad"
    recs = Journal(run_dir).records()
    shots = [x for x in recs if x["event"] == "shot"]
    assert [s["region"] for s in shots] == [1, 2, 3, 4] and all(s["source"] == "daemon" for s in shots)
    poses = {x["file"]: x for x in recs if x["event"] == "pose"}
    man = json.loads((run_dir / "manifest.json").read_text())
    for m in man["shots"]:
        # The daemon journaled the shot, the runner its pose: the manifest has both.
        # (The daemon got the poses over its text protocol: equal to 1e-9.)
        assert m["joints"] == poses[m["file"]]["joints"]
        np.testing.assert_allclose(m["tcp_pose"], poses[m["file"]]["tcp_pose"], atol=1e-9)
        np.testing.assert_allclose(m["nominal_tcp"], poses[m["file"]]["nominal_tcp"], atol=1e-9)
    assert cli("process", run_dir, *w).exit_code in (0, 1)
    _check_ground_truth(ws, "viad", [1, 2, 3, 4])


def test_demo_command_calibrates_captures_processes_and_summarises(tmp_path):
    ws = demo.write_workspace(tmp_path / "d", size=SIZE, regions=[1, 2, 3])
    r = cli("demo", "--json", "-w", ws.root)
    assert r.exit_code == 0, r.output
    out = json.loads(r.stdout.strip().splitlines()[-1])
    assert out["counts"].get("ok", 0) + out["counts"].get("flagged", 0) == 3
    assert sorted(out["gt_error_px"]) == ["1", "2", "3"] and max(out["gt_error_px"].values()) < MAX_CORNER_ERR_PX
    assert "where everything is" in r.output and (ws.root / out["dataset"] / "manifest.csv").is_file()
    # A second run finds the calibration images and does not shoot them again.
    before = sorted(p.stat().st_mtime_ns for p in ws.part_dir(1).glob("region_*.jpg"))
    assert cli("demo", "-w", ws.root).exit_code == 0
    assert sorted(p.stat().st_mtime_ns for p in ws.part_dir(1).glob("region_*.jpg")) == before
    # A folder that is neither a workspace nor empty is left alone.
    (tmp_path / "other").mkdir()
    (tmp_path / "other" / "notes.txt").write_text("mine")
    r = cli("demo", "-w", tmp_path / "other")
    assert r.exit_code == 2 and sorted(p.name for p in (tmp_path / "other").iterdir()) == ["notes.txt"]
