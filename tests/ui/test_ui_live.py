"""Following a capture in progress in the workbench: each shot appears as captured, then takes its processing status.

The follower (:class:`imgpipe.ui.runs.RunFollow`) is checked on hand-written
journals and manifests; the page is checked on a real sim capture with live
processing (``imgpipe capture --process``'s subscribers), one of whose regions
is quarantined because its calibration image is another region's.
"""

from __future__ import annotations

import shutil
import threading
import time
from collections import Counter

import pytest
from typer.testing import CliRunner

pytest.importorskip("fastapi")

from simcell import flat_ws  # noqa: E402
from workbench import Gate, chromium, sse_events  # noqa: E402

from imgpipe.capture import engine as cap  # noqa: E402
from imgpipe.capture.journal import Journal  # noqa: E402
from imgpipe.capture.shots import ShotService  # noqa: E402
from imgpipe.camera.sim import SimCamera  # noqa: E402
from imgpipe.cli import app  # noqa: E402
from imgpipe.config import load_workspace_cell  # noqa: E402
from imgpipe.dataset import live as live_processing  # noqa: E402
from imgpipe.dataset.records import ShotRecord, Status, read_dataset_manifest, write_dataset_manifest  # noqa: E402
from imgpipe.robot.sim import SimRobot  # noqa: E402
from imgpipe.ui.runs import RunFollow  # noqa: E402
from imgpipe.ui.server import background_server  # noqa: E402
from imgpipe.workspace import set_latest  # noqa: E402

REJECTED = "registration rejected: too few inliers"


def _rec(file, region, status, reason=""):
    return ShotRecord(file=file, region=region, status=Status(status), reason=reason)


def _row(file, region, status, reason=""):
    return {"file": file, "region": region, "status": status, "reason": reason, "output": ""}


def test_follow_gives_each_shot_then_its_status_and_ends_when_processing_is_over(ws):
    j = Journal(ws.capture_dir(2) / "r1")
    man = ws.dataset_dir(2, "r1") / "manifest.csv"
    j.append({"event": "run_start", "part": 2, "run": "r1"})
    f = RunFollow(ws, 2, "r1", quiet_s=60)
    assert [(k, d["event"]) for k, d in f.poll()] == [("record", "run_start")]
    j.append({"event": "shot", "part": 2, "run": "r1", "region": 1, "file": "region_01.jpg"})
    write_dataset_manifest(man, [_rec("region_01.jpg", 1, "ok")])
    got = f.poll()
    # The journal first: a shot's record always comes before its result.
    assert [k for k, _ in got] == ["record", "result"] and got[0][1]["file"] == "region_01.jpg"
    assert got[1][1] == _row("region_01.jpg", 1, "ok")
    assert f.poll() == []
    j.append({"event": "shot", "part": 2, "run": "r1", "region": 2, "file": "region_02.jpg"})
    write_dataset_manifest(man, [_rec("region_01.jpg", 1, "ok"), _rec("region_02.jpg", 2, "quarantined", REJECTED)])
    got = f.poll()
    # Only the new or changed rows.
    assert got[1:] == [("result", _row("region_02.jpg", 2, "quarantined", REJECTED))]
    # An old report (of an earlier pass) does not end it; the run's end alone does not either (processing goes on).
    (man.parent / "report.html").write_text("earlier")
    time.sleep(0.01)
    j.append({"event": "run_end", "part": 2, "run": "r1"})
    f.poll()
    assert not f.done
    # The batch after the run rewrites a row, then the report comes last: done.
    write_dataset_manifest(man, [_rec("region_01.jpg", 1, "flagged", "sharpness 0.41 < 0.5"), _rec("region_02.jpg", 2, "quarantined", REJECTED)])
    assert f.poll() == [("result", _row("region_01.jpg", 1, "flagged", "sharpness 0.41 < 0.5"))] and not f.done
    (man.parent / "report.html").write_text("this run")
    assert f.poll() == [] and f.done and f.why == "processed"
    # "latest" is the run it points at, for the journal and the dataset alike.
    set_latest(ws.capture_dir(2), "r1")
    g = RunFollow(ws, 2, "latest")
    g.poll()
    assert g.done and g.results.rows == f.results.rows


def test_follow_of_a_resumed_run_goes_on_past_the_first_end_and_ends_quietly_without_a_report(ws):
    j = Journal(ws.capture_dir(2) / "r2")
    for ev in ("run_start", "shot", "run_end", "run_start"):
        j.append({"event": ev, "part": 2, "run": "r2", **({"region": 1, "file": "region_01.jpg"} if ev == "shot" else {})})
    write_dataset_manifest(ws.dataset_dir(2, "r2") / "manifest.csv", [_rec("region_01.jpg", 1, "ok")])
    f = RunFollow(ws, 2, "r2", quiet_s=0.3)
    assert [k for k, _ in f.poll()] == ["record"] * 4 + ["result"]
    time.sleep(0.4)
    f.poll()
    assert not f.done  # the second pass is still running
    j.append({"event": "run_end", "part": 2, "run": "r2"})
    f.poll()
    assert not f.done
    time.sleep(0.4)
    f.poll()
    assert f.done and f.why == "manifest.csv unchanged for 0.3 s after the run ended"


def test_events_stream_carries_results(client, ws):
    j = Journal(ws.capture_dir(2) / "r3")
    j.append({"event": "run_start", "part": 2, "run": "r3"})
    j.append({"event": "shot", "part": 2, "run": "r3", "region": 1, "file": "region_01.jpg"})
    man = ws.dataset_dir(2, "r3") / "manifest.csv"
    write_dataset_manifest(man, [_rec("region_01.jpg", 1, "quarantined", REJECTED)])
    j.append({"event": "run_end", "part": 2, "run": "r3"})
    (man.parent / "report.html").write_text("r3")
    with client.stream("GET", "/api/parts/2/runs/r3/events") as r:
        ev = sse_events("".join(r.iter_text()))
    assert [k for k, _ in ev] == ["record", "record", "record", "result", "end"]
    assert ev[3][1] == _row("region_01.jpg", 1, "quarantined", REJECTED)
    assert ev[4][1] == {"why": "processed", "counts": {"quarantined": 1}, "files": ["region_01.jpg"], "manifest_error": ""}


# --------------------------------------------------------------------------- the page, on a real sim capture

@pytest.mark.browser
@pytest.mark.skipif(chromium() is None, reason="chromium not installed (apt-get install chromium)")
def test_page_follows_a_capture_with_live_processing(tmp_path, browser):
    ws = flat_ws(tmp_path / "cell", [1, 2, 3])
    r = CliRunner().invoke(app, ["calibrate", "--part", "1", "-w", str(ws.root)])
    assert r.exit_code == 0, r.output
    # Region 2's calibration image is region 3's: none of its shots can register (quarantined, re-shot once, again).
    shutil.copy(ws.part_dir(1) / "region_03.jpg", ws.part_dir(1) / "region_02.jpg")
    cell = load_workspace_cell(ws)
    plan = cap.plan_capture(ws, 1, cell=cell, run="live1")
    robot = SimRobot(cell.sim_robot)
    robot.connect()
    camera = SimCamera(cell.sim_camera)
    camera.open()
    engine = cap.CaptureEngine(plan, robot=robot, shooter=ShotService(camera), options=cap.RunOptions())
    live = live_processing.attach(engine, workspace=ws)  # as `imgpipe capture --process`: reshoot once, report
    gate = Gate(live, last=3)
    engine.subscribe(gate)
    result: dict = {}

    def run():
        try:
            result["res"] = engine.run()
        except BaseException as e:  # noqa: BLE001 - reported by the test below
            result["error"] = e

    errors: list = []
    with background_server(ws) as url:
        pg = browser.new_page()
        try:
            pg.on("pageerror", lambda e: errors.append(str(e)))
            pg.goto(f"{url}/?part=1")
            pg.wait_for_function("window.wb && window.wb.ready", timeout=30000)
            t = threading.Thread(target=run, daemon=True)
            t.start()
            for _ in range(200):
                if (ws.capture_dir(1) / "live1" / "journal.jsonl").is_file():
                    break
                time.sleep(0.05)
            pg.click("#runs-refresh")
            pg.locator("#runs li", has_text="live1").locator("button").click()
            # While the run is held before its last shot, regions 1 and 2 show their statuses: live.
            assert gate.held.wait(120), result
            pg.wait_for_function("['region_01.jpg', 'region_02.jpg'].every(f => wb.live.shots[f] && wb.live.shots[f].status !== 'captured')",
                                 timeout=60000)
            during = pg.evaluate("Object.fromEntries(Object.values(wb.live.shots).map(s => [s.file, [s.status, s.reason]]))")
            ended_then = pg.evaluate("wb.live.ended")
            on_disk = {x.file: x for x in read_dataset_manifest(ws.dataset_dir(1, "live1"))}
            gate.shown.set()
            t.join(120)
            assert not t.is_alive() and "error" not in result, result
            pg.wait_for_function("wb.live.done", timeout=60000)
            end = pg.evaluate("wb.live.end")
            shown = pg.evaluate("Object.fromEntries(Object.values(wb.live.shots).map(s => [s.file, {status: s.status, reason: s.reason, seen: s.seen}]))")
            texts = pg.evaluate("Object.fromEntries(Array.from(document.querySelectorAll('#live li[data-file]')).map(li => [li.dataset.file, [li.textContent, li.title]]))")
        finally:
            pg.close()
    assert not ended_then and set(during) == {"region_01.jpg", "region_02.jpg", "region_03.jpg"}
    # What the page showed mid-run is what live processing had saved by then (manifest.csv, as each result landed).
    for f in ("region_01.jpg", "region_02.jpg"):
        assert during[f] == [on_disk[f].status.value, on_disk[f].reason]
    assert during["region_02.jpg"][0] == "quarantined" and "registration rejected" in during["region_02.jpg"][1]
    assert during["region_03.jpg"][0] == "captured"
    # At the end: exactly the run's manifest.csv, status and reason, for every shot it lists.
    final = read_dataset_manifest(ws.dataset_dir(1, "live1"))
    assert sorted(x.region for x in final) == [1, 2, 3]
    for x in final:
        assert shown[x.file]["status"] == x.status.value and shown[x.file]["reason"] == x.reason, (x, shown[x.file])
        text, title = texts[x.file]
        assert x.status.value in text and title == x.reason  # the list shows the reason after the shot's path
        assert x.reason.split(f"{x.file}: ", 1)[-1] in text
        assert shown[x.file]["seen"][0] == "captured"  # each shot appeared as captured first
    q = [x for x in final if x.status == Status.QUARANTINED]
    assert [x.region for x in q] == [2] and q[0].file == "region_02_a2.jpg" and "registration rejected" in q[0].reason
    assert all(x.status.written for x in final if x.region != 2)
    # The first attempt of region 2 (re-shot) keeps the status it had when it was processed, marked re-shot;
    # the counts shown at the end are manifest.csv's.
    assert shown["region_02.jpg"]["status"] == "quarantined" and "(re-shot)" in texts["region_02.jpg"][0]
    assert end["counts"] == dict(sorted(Counter(x.status.value for x in final).items()))
    assert end["files"] == [x.file for x in final]
    assert errors == []
