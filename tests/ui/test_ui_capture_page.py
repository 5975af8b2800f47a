"""The workbench's capture as a person meets it, in headless Chromium (Playwright): the live list of a
running capture in view, the run's entry counting its shots as they land, every item number readable,
and the capture buttons (start, pause, resume, stop) with the announcement of the devices and, before a
real robot moves, the CLI's confirmation.

Every figure the page shows is checked against the run on disk (journal.jsonl, manifest.csv).
"""

from __future__ import annotations

import json
import threading
import time
from pathlib import Path

import pytest
from typer.testing import CliRunner

pytest.importorskip("fastapi")
sync_api = pytest.importorskip("playwright.sync_api")

from simcell import flat_ws, real_looking_robots  # noqa: E402
from workbench import VIEWPORT, Gate, chromium, open_page as _open  # noqa: E402

from imgpipe.capture import engine as cap  # noqa: E402
from imgpipe.capture.journal import Journal, region_states  # noqa: E402
from imgpipe.capture.shots import ShotService  # noqa: E402
from imgpipe.camera.sim import SimCamera  # noqa: E402
from imgpipe.cli import app as cli_app  # noqa: E402
from imgpipe.config import load_workspace_cell  # noqa: E402
from imgpipe.dataset import live as live_processing  # noqa: E402
from imgpipe.dataset.records import read_dataset_manifest  # noqa: E402
from imgpipe.robot.sim import SimRobot  # noqa: E402
from imgpipe.ui.server import background_server  # noqa: E402

pytestmark = [
    pytest.mark.browser,
    pytest.mark.skipif(chromium() is None, reason="chromium not installed (apt-get install chromium)"),
]


def _workspace(root: Path, regions: list[int], *, calibrate: bool = True, delay_s: float = 0.0):
    ws = flat_ws(root, regions, delay_s=delay_s)
    if calibrate:
        r = CliRunner().invoke(cli_app, ["calibrate", "--part", "1", "-w", str(ws.root)])
        assert r.exit_code == 0, r.output
    return ws


def _journal(ws, run: str) -> list[dict]:
    return [json.loads(x) for x in (ws.capture_dir(1) / run / "journal.jsonl").read_text().splitlines() if x.strip()]


def _shots(ws, run: str) -> int:
    return sum(r["event"] == "shot" for r in _journal(ws, run))


def _run_entry(pg, run: str) -> str:
    return pg.locator("#runs li", has_text=run).inner_text()


#: Per row of #live: (its item number, px from the list's visible left edge to where that number's marker
#: starts: negative = cut off). The marker is "N. " in the row's font, drawn right-aligned before the row.
MARKERS_JS = """(() => {
  const ol = document.querySelector('#live');
  const left = ol.getBoundingClientRect().left + ol.clientLeft;
  const g = document.createElement('canvas').getContext('2d');
  return [...ol.children].map((li, i) => {
    const cs = getComputedStyle(li);
    g.font = `${cs.fontStyle} ${cs.fontWeight} ${cs.fontSize} ${cs.fontFamily}`;
    return [i + 1, li.getBoundingClientRect().left - g.measureText(`${i + 1}. `).width - left];
  });
})()"""


def test_live_list_is_in_view_counts_shots_as_they_land_and_shows_two_digit_items_whole(tmp_path, browser):
    regions = list(range(1, 13))
    ws = _workspace(tmp_path / "cell", regions)
    cell = load_workspace_cell(ws)
    plan = cap.plan_capture(ws, 1, cell=cell, run="watch1")
    robot = SimRobot(cell.sim_robot)
    robot.connect()
    camera = SimCamera(cell.sim_camera)
    camera.open()
    engine = cap.CaptureEngine(plan, robot=robot, shooter=ShotService(camera), options=cap.RunOptions())
    live = live_processing.attach(engine, workspace=ws)
    gate = Gate(live, last=regions[-1])  # held at its last shot until the page has been looked at
    engine.subscribe(gate)
    result: dict = {}

    def run():
        try:
            result["res"] = engine.run()
        except BaseException as e:  # noqa: BLE001 - reported below
            result["error"] = e

    errors: list = []
    with background_server(ws) as url:
        pg = _open(browser, f"{url}/?part=1", errors)
        t = threading.Thread(target=run, daemon=True)
        t.start()
        try:
            for _ in range(400):
                if (ws.capture_dir(1) / "watch1" / "journal.jsonl").is_file():
                    break
                time.sleep(0.05)
            pg.click("#runs-refresh")
            pg.locator("#runs li", has_text="watch1").locator("button").click()
            assert gate.held.wait(120), result
            n = _shots(ws, "watch1")
            assert n == len(regions)
            # The run's entry counts the shots that landed (the run is still going: it is held).
            pg.wait_for_function(f"document.querySelector('#runs').textContent.includes('{n} shots')", timeout=15000)
            during = _run_entry(pg, "watch1")
            assert "capturing" in during and "in progress?" not in during, during
            # The live list is where someone watching looks: above the regions, whole, without scrolling.
            pg.wait_for_function(f"document.querySelectorAll('#live li[data-file]').length === {n}", timeout=15000)
            box = pg.locator("#live").bounding_box()
            regions_box = pg.locator("#regions").bounding_box()
            aside_top = pg.locator("aside").bounding_box()["y"]
            assert box["y"] < regions_box["y"], (box, regions_box)
            assert aside_top <= box["y"] and box["y"] + box["height"] <= VIEWPORT["height"], (aside_top, box)
        finally:
            gate.shown.set()
            t.join(120)
        assert not t.is_alive() and "error" not in result, result
        pg.wait_for_function("wb.live.done", timeout=60000)
        rows = pg.evaluate("document.querySelectorAll('#live li').length")
        markers = pg.evaluate(MARKERS_JS)
        pg.wait_for_function("!document.querySelector('#runs li .counts.live')", timeout=10000)
        after = _run_entry(pg, "watch1")
    assert rows >= 10 + 2  # run started, 12 shots, the end notes: two-digit items
    # Every item number, two-digit ones included, starts inside the list's visible box.
    cut = [(i, round(x, 1)) for i, x in markers if x < -0.5]
    assert not cut, cut
    # At the end: the shots the journal holds and manifest.csv's counts.
    final = read_dataset_manifest(ws.dataset_dir(1, "watch1"))
    ok = sum(r.status.value == "ok" for r in final)
    assert f"{_shots(ws, 'watch1')} shots: " in after and (f"{ok} ok" in after if ok else True), after
    assert errors == []


def test_capture_buttons_start_pause_and_resume_a_sim_capture(tmp_path, browser):
    regions = list(range(1, 9))
    ws = _workspace(tmp_path / "cell", regions, delay_s=0.4)
    errors: list = []
    with background_server(ws) as url:
        pg = _open(browser, f"{url}/?part=1", errors)
        # Announced before anything opens: what cell.toml selects, loudly.
        assert [x.strip() for x in pg.locator("#devices .dev").all_inner_texts()] == ["SIMULATED ROBOT", "SIMULATED CAMERA"]
        assert pg.locator("#cap-pause").is_disabled() and pg.locator("#cap-stop").is_disabled()
        pg.click("#cap-start")
        pg.wait_for_function("wb.capture && wb.capture.state === 'running' && wb.live && wb.live.counts.shots >= 1", timeout=60000)
        # What opened, as the CLI announces it: the sim's own descriptions.
        devices = pg.locator("#devices").inner_text()
        assert "simulated UR5e" in devices and "backend=sim" in devices and "390x260 px" in devices, devices
        assert pg.locator("#devices .dev.sim").count() == 2 and pg.locator("#cap-start").is_disabled()
        run = pg.evaluate("wb.capture.run")
        pg.click("#cap-pause")
        pg.wait_for_function("wb.capture && wb.capture.state === 'paused'", timeout=60000)
        n = _shots(ws, run)
        assert 1 <= n < len(regions)
        assert [r["kind"] for r in _journal(ws, run) if r["event"] == "fault"] == ["interrupted"]
        status = pg.inner_text("#cap-status")
        assert "paused" in status and f"{n} shot{'' if n == 1 else 's'} taken" in status, status
        assert pg.locator("#cap-resume").is_visible() and pg.inner_text("#cap-resume") == "Resume"
        missing = len(regions) - n
        assert pg.get_attribute("#cap-resume", "title") == f"resume run {run}: shoot the {missing} region(s) still missing"
        pg.click("#cap-resume")
        pg.wait_for_function("wb.capture && wb.capture.resume && !wb.capture.active", timeout=120000)
        assert pg.evaluate("wb.capture.state") == "done", pg.inner_text("#cap-status")
        pg.wait_for_function("wb.live && wb.live.done", timeout=60000)
        listed = pg.evaluate("Object.keys(wb.live.shots).sort()")
    states = region_states(Journal(ws.capture_dir(1) / run).read())
    assert sorted(k for k, v in states.items() if v.kept) == regions
    # The live list of the resumed run shows every shot of the run, as manifest.csv lists them.
    assert listed == sorted(r.file for r in read_dataset_manifest(ws.dataset_dir(1, run)))
    assert errors == []


def test_a_real_robot_moves_only_after_the_page_confirms_and_stop_stops_it(tmp_path, browser, monkeypatch):
    regions = list(range(1, 7))
    ws = _workspace(tmp_path / "cell", regions, calibrate=False, delay_s=0.4)
    made = real_looking_robots(monkeypatch)
    errors: list = []
    with background_server(ws) as url:
        pg = _open(browser, f"{url}/?part=1", errors)
        pg.uncheck("#cap-process")
        pg.click("#cap-start")
        dialog = pg.locator("#confirm-move")
        dialog.wait_for(state="visible", timeout=30000)
        # The CLI's confirmation: the plan's table (one row a move), the moves of a REAL robot, the question.
        plan = cap.plan_capture(ws, 1, run="shown")
        cells = pg.evaluate("[...document.querySelectorAll('#confirm-table tr')].slice(1).map(tr => [...tr.cells].map(c => c.textContent))")
        assert [(int(c[0]), c[1]) for c in cells] == [(r["region"], r["file"]) for r in plan.rows()]
        assert [[float(v) for v in c[2].split()] for c in cells] == [r["joints_deg"] for r in plan.rows()]
        assert pg.inner_text("#confirm-text") == f"{len(regions)} moves of a REAL robot. Make sure the cell is clear."
        assert pg.inner_text("#confirm-question") == "Move the robot?"
        assert "REAL ROBOT" in pg.inner_text("#devices") and pg.locator("#devices .dev.real").count() == 1
        run = pg.evaluate("wb.capture.run")
        # No: nothing moves, nothing is written.
        dialog.locator("button[value=no]").click()
        pg.wait_for_function("wb.capture && wb.capture.state === 'refused'", timeout=30000)
        assert "not confirmed: nothing moved" in pg.inner_text("#cap-status")
        assert made[0].moves == 0 and not (ws.capture_dir(1) / run).exists()
        # Asked again: yes moves it; stop stops it now, the shots taken kept.
        pg.click("#cap-start")
        dialog.wait_for(state="visible", timeout=30000)
        dialog.locator("#confirm-yes").click()
        pg.wait_for_function("wb.capture && wb.capture.state === 'running' && wb.capture.shots >= 1", timeout=60000)
        run = pg.evaluate("wb.capture.run")
        pg.click("#cap-stop")
        pg.wait_for_function("wb.capture && wb.capture.state === 'stopped'", timeout=60000)
        status = pg.inner_text("#cap-status")
    n = _shots(ws, run)
    assert 1 <= n < len(regions) and made[1].moves == n, (n, made[1].moves)
    assert "stopped" in status
    assert [r["kind"] for r in _journal(ws, run) if r["event"] == "fault"] == ["interrupted"]
    assert errors == []
