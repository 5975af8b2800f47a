"""``imgpipe capture --process --inspect``: each ok shot scored as its verdict comes, the run scored at its end.

Checked against ``imgpipe inspect score`` on the same run (the same inspect.csv and anomaly maps,
byte for byte), and against the order of events (a shot's row is in inspect.csv before the next
shot's verdict).
"""

from __future__ import annotations

import base64
import dataclasses
import json
import re
import shutil
from pathlib import Path

import cv2
import numpy as np
import pytest
from typer.testing import CliRunner

from simcell import flat_ws

from imgpipe.camera.sim import SimCamera
from imgpipe.capture import engine as cap
from imgpipe.capture.events import Verdict
from imgpipe.capture.shots import ShotService
from imgpipe.cli import app
from imgpipe.config import ConfigError, load_workspace_cell
from imgpipe.inspect import live as live_inspect
from imgpipe.inspect import load_model, save_model
from imgpipe.inspect.run import read_inspect_csv
from imgpipe.robot.sim import SimRobot
from imgpipe.workspace import INSPECT_NAME, Workspace, anomaly_name

SIZE = (390, 260)
GOOD = ["g1", "g2", "g3", "g4", "g5"]


def _cli(ws: Workspace, *args: str):
    return CliRunner().invoke(app, [*args, "-w", str(ws.root)])


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    """A calibrated three-region sim cell, five good runs processed and a model per region trained on them."""
    ws = flat_ws(tmp_path_factory.mktemp("live_inspect") / "cell", [1, 2, 3], size=SIZE)
    assert _cli(ws, "calibrate", "--part", "1").exit_code == 0
    for run in GOOD:
        r = _cli(ws, "capture", "--part", "1", "--run", run, "--process", "--yes")
        assert r.exit_code in (0, 1), r.output
    r = _cli(ws, "inspect", "train", "--part", "1", *GOOD)
    assert r.exit_code == 0, r.output
    return ws


@pytest.fixture()
def ws(trained, tmp_path):
    root = tmp_path / "ws"
    shutil.copytree(trained.root, root, symlinks=True)  # the runs' latest pointer stays a link
    return Workspace(root)


def test_inspect_needs_process(tmp_path):
    ws = flat_ws(tmp_path / "cell", [1], size=SIZE)
    r = _cli(ws, "capture", "--part", "1", "--inspect", "--yes")
    assert r.exit_code == 2 and "--inspect scores the outputs of --process" in r.output


def test_inspect_without_models_is_refused_before_anything_moves(tmp_path):
    ws = flat_ws(tmp_path / "cell", [1, 2], size=SIZE)
    assert _cli(ws, "calibrate", "--part", "1").exit_code == 0
    r = _cli(ws, "capture", "--part", "1", "--process", "--inspect", "--yes", "--run", "r1")
    assert r.exit_code == 2, r.output
    assert "no defect model for any region of part 1" in r.output and "imgpipe inspect train --part 1" in r.output
    assert not (ws.capture_dir(1) / "r1").exists()
    with pytest.raises(ConfigError, match="models"):
        live_inspect.check_models(ws, 1, [1, 2])
    assert live_inspect.check_models(ws, 1, []) == []


class InspectAtVerdicts:
    """At each verdict the engine hears, the regions inspect.csv holds (subscribed after live scoring)."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self.seen: list[tuple[int, list[int]]] = []

    def __call__(self, ev) -> None:
        if isinstance(ev, Verdict):
            rows = read_inspect_csv(self.path) if self.path.is_file() else []
            self.seen.append((ev.region, [r["region"] for r in rows]))


def test_live_scoring_writes_each_row_as_its_verdict_comes_and_ends_as_inspect_score(ws):
    cell = load_workspace_cell(ws)
    plan = cap.plan_capture(ws, 1, cell=cell, run="live1")
    robot = SimRobot(cell.sim_robot)
    robot.connect()
    camera = SimCamera(cell.sim_camera)
    camera.open()
    engine = cap.CaptureEngine(plan, robot=robot, shooter=ShotService(camera), options=cap.RunOptions())
    lines: list[str] = []
    scoring = live_inspect.attach(engine, workspace=ws, reshoot=0, notify=lines.append)
    watch = InspectAtVerdicts(ws.dataset_dir(1, "live1") / INSPECT_NAME)
    engine.subscribe(watch)
    engine.run()

    ok = [r.region for r in scoring.live.processed.records if r.status.value == "ok"]
    assert len(ok) >= 2 and scoring.problem is None
    # every ok shot's row was on disk when its verdict reached the next subscriber
    for region, regions in watch.seen:
        if region in ok:
            assert region in regions
    assert len(lines) == len(ok) and all(("good" in x or "defect" in x) for x in lines)
    out = ws.dataset_dir(1, "live1")
    live_csv = (out / INSPECT_NAME).read_bytes()
    live_maps = {k: (out / anomaly_name(k)).read_bytes() for k in ok}
    assert sorted(r["region"] for r in scoring.scores.rows) == sorted(ok)

    r = _cli(ws, "inspect", "score", "--part", "1", "live1")
    assert r.exit_code in (0, 1), r.output
    assert (out / INSPECT_NAME).read_bytes() == live_csv
    assert {k: (out / anomaly_name(k)).read_bytes() for k in ok} == live_maps


def test_capture_process_inspect_from_the_command_line(ws):
    r = _cli(ws, "capture", "--part", "1", "--run", "c1", "--process", "--inspect", "--yes", "--json")
    assert r.exit_code in (0, 1), r.output
    rows = read_inspect_csv(ws.dataset_dir(1, "c1") / INSPECT_NAME)
    counts = {}
    for row in rows:
        counts[row["verdict"]] = counts.get(row["verdict"], 0) + 1
    assert rows and "inspect: " in r.output and f"-> {ws.dataset_dir(1, 'c1') / INSPECT_NAME}" in r.output
    assert all(f"inspect region {row['region']:2d}: {row['verdict']}" in r.output for row in rows)
    out = json.loads(r.output.strip().splitlines()[-1])
    assert out["inspect"]["counts"] == counts and out["inspect"]["problem"] is None


def test_an_output_made_with_other_settings_stops_scoring_with_one_warning(ws):
    """A model trained on outputs of other settings (another params fingerprint) is named once; the capture goes on."""
    m = load_model(ws.model_path(1, 1))
    save_model(ws.model_path(1, 1), dataclasses.replace(m, meta={**m.meta, "params": "0123456789abcdef"}))
    r = _cli(ws, "capture", "--part", "1", "--run", "o1", "--process", "--inspect", "--yes")
    assert r.exit_code in (0, 1), r.output
    assert r.output.count("defect scoring stopped") == 1 and "retrain: imgpipe inspect train" in r.output
    assert "params 0123456789abcdef" in r.output
    assert (ws.dataset_dir(1, "o1") / "manifest.csv").is_file()  # processing went on


# --------------------------------------------------------------------------- the report shows the defects


def _card(html: str, region: int) -> str:
    start = html.index(f'id="sheet-{region}"')
    return html[start:html.index('<div class="card"', start) if '<div class="card"' in html[start:] else len(html)]


def _card_image(card: str) -> np.ndarray:
    b64 = re.search(r'src="data:image/jpeg;base64,([^"]+)"', card).group(1)
    return cv2.imdecode(np.frombuffer(base64.b64decode(b64), np.uint8), cv2.IMREAD_COLOR)


def _redness(img: np.ndarray) -> np.ndarray:
    return img[..., 2].astype(int) - np.maximum(img[..., 0], img[..., 1]).astype(int)


def test_defect_thumbnail_tints_and_outlines_the_blob_and_nothing_else():
    from imgpipe.dataset.report.thumbs import SHEET_PX, defect_thumbnail

    out = np.full((500, 500, 3), 128, np.uint8)
    anomaly = np.zeros((500, 500), np.uint8)
    anomaly[300:312, 100:112] = 200  # an 12 px blob at 3x the threshold
    img = cv2.imdecode(np.frombuffer(defect_thumbnail(out, anomaly), np.uint8), cv2.IMREAD_COLOR)
    s = SHEET_PX / 500
    red = _redness(img)
    assert img.shape[:2] == (SHEET_PX, SHEET_PX)
    assert red[int(306 * s), int(106 * s)] > 60  # on the blob
    far = red.copy()
    far[int(300 * s) - 5:int(312 * s) + 5, int(100 * s) - 5:int(112 * s) + 5] = 0
    assert far.max() < 25  # nowhere else
    with pytest.raises(ValueError, match="not the output"):
        defect_thumbnail(out, anomaly[:100])


def test_the_report_shows_each_outputs_verdict_and_draws_its_defects(ws):
    """A scored run's report: each card says its verdict and score from inspect.csv; a defect's blob is red on the
    card where the anomaly map has it; `inspect score` writes the report again."""
    from imgpipe.dataset.report import write_report
    from imgpipe.dataset.scores import inspect_csv

    r = _cli(ws, "capture", "--part", "1", "--run", "rep1", "--process", "--inspect", "--yes")
    assert r.exit_code in (0, 1), r.output
    out = ws.dataset_dir(1, "rep1")
    rows = read_inspect_csv(out / INSPECT_NAME)
    html = (out / "report.html").read_text()
    assert "inspect: " in html
    for row in rows:
        assert f"inspect: <b>{row['verdict']}</b> (score {row['score']:.2f}" in _card(html, row["region"])
    # a defect, drawn into region 1's map and row as the detector would write them
    anomaly = np.zeros((500, 500), np.uint8)
    anomaly[240:252, 380:392] = 255
    cv2.imwrite(str(out / anomaly_name(1)), anomaly)
    rows = [dict(r, verdict="defect", score=4.0, defects=[{"area_px": 144, "centre_px": [385.5, 245.5], "score": 4.0,
                                                             "centre_mm": None}]) if r["region"] == 1 else r for r in rows]
    (out / INSPECT_NAME).write_text(inspect_csv(rows))
    write_report(out)
    card = _card((out / "report.html").read_text(), 1)
    assert "inspect: <b>defect</b> (score 4.00, 1 blob)" in card
    img = _card_image(card)
    s = img.shape[1] / 500
    assert _redness(img)[int(246 * s), int(386 * s)] > 60
    # the scorer itself rewrites the report with the real verdicts
    r = _cli(ws, "inspect", "score", "--part", "1", "rep1")
    assert r.exit_code in (0, 1), r.output
    html = (out / "report.html").read_text()
    real = read_inspect_csv(out / INSPECT_NAME)
    assert all(f"inspect: <b>{row['verdict']}</b>" in _card(html, row["region"]) for row in real)
