"""The rehearsal's forecast beside part.toml: written, read back, stale once the part changes, one line when bad."""

from __future__ import annotations

import json

import pytest

from imgpipe.capture.forecast import SIDECAR, inputs_sha256, read_forecast, write_forecast
from imgpipe.capture.rehearsal import RegionForecast, Rehearsal
from imgpipe.workspace import Workspace


def _ws(tmp_path) -> Workspace:
    ws = Workspace(tmp_path)
    ws.part_dir(4).mkdir(parents=True)
    ws.part_toml(4).write_text('[part]\nname = "bracket"\n\n[[region]]\nid = 1\n\n[[region]]\nid = 2\n')
    ws.masks_dir(4).mkdir(parents=True)
    (ws.masks_dir(4) / "region_01.png").write_bytes(b"mask one")
    return ws


def _rehearsal(ws: Workspace) -> Rehearsal:
    r = Rehearsal(4, ws, runs=["rehearsal-1", "rehearsal-2"], inputs_sha256=inputs_sha256(ws, 4))
    r.regions[1] = RegionForecast(1, "ok", "", ["ok", "ok"], [0.41, 0.52])
    r.regions[2] = RegionForecast(2, "quarantined", "pose warp not pinned down by the patches", ["ok", "quarantined"],
                                  [0.8, None])
    return r


def test_a_rehearsals_forecast_reads_back_per_region_and_is_fresh_until_the_part_changes(tmp_path):
    ws = _ws(tmp_path)
    path = write_forecast(ws, 4, _rehearsal(ws).forecast())
    assert path == ws.part_dir(4) / SIDECAR
    got, stale, problem = read_forecast(ws, 4)
    assert (stale, problem) == (False, "")
    assert got == {1: {"status": "ok", "reason": "", "statuses": ["ok", "ok"], "true_p95_px": [0.41, 0.52]},
                   2: {"status": "quarantined", "reason": "pose warp not pinned down by the patches",
                       "statuses": ["ok", "quarantined"], "true_p95_px": [0.8, None]}}
    # The same rehearsal writes the same bytes (no paths, no times).
    before = path.read_bytes()
    write_forecast(ws, 4, _rehearsal(ws).forecast())
    assert path.read_bytes() == before
    # An edited part.toml, or a mask file changed, makes it stale; restoring the part makes it fresh again.
    toml = ws.part_toml(4).read_text()
    ws.part_toml(4).write_text(toml + "# a note\n")
    assert read_forecast(ws, 4)[1] is True
    ws.part_toml(4).write_text(toml)
    assert read_forecast(ws, 4)[1] is False
    (ws.masks_dir(4) / "region_01.png").write_bytes(b"mask one, redrawn")
    assert read_forecast(ws, 4)[1] is True


def test_no_forecast_is_no_problem_and_a_bad_one_is_one_line_naming_the_file(tmp_path):
    ws = _ws(tmp_path)
    assert read_forecast(ws, 4) == ({}, False, "")
    side = ws.part_dir(4) / SIDECAR
    for body in ("{not json", json.dumps({"regions": [{"region": "one", "status": "ok"}]}), json.dumps({"part": 4}),
                 json.dumps({"regions": [{"region": True, "status": "ok"}]})):
        side.write_text(body)
        got, stale, problem = read_forecast(ws, 4)
        assert got == {} and "\n" not in problem
        assert str(side) in problem and "imgpipe rehearse --part 4" in problem, problem


@pytest.mark.parametrize("bad", [float("nan"), float("inf"), -1.0, "0.3", True])
def test_a_true_error_that_is_not_a_finite_distance_reads_as_unknown(tmp_path, bad):
    ws = _ws(tmp_path)
    doc = _rehearsal(ws).forecast()
    doc["regions"][0]["true_p95_px"] = [bad, 0.5]
    (ws.part_dir(4) / SIDECAR).write_text(json.dumps(doc))  # json writes NaN and Infinity, as a hand edit could
    got, _, problem = read_forecast(ws, 4)
    assert problem == "" and got[1]["true_p95_px"] == [None, 0.5]
