"""Capture run speed on the sim cell (issue 4). Nothing here asserts a timing.

1. ``test_process_lag_after_last_shot``: a sim capture of part 1 (23 regions,
   6240x4160) with ``--process`` at a realistic per-shot delay. Lag = end of
   processing (dataset complete, manifest.csv written) minus the last shot.
   Target: <= 2 s. Reported with the per-shot period measured in the same run.
2. ``test_runner_overhead_per_waypoint``: everything the runner does per
   waypoint except motion, settle and exposure (state check, arrival check,
   poses, the fsynced journal record). Target: <= 50 ms. Reported as a ratio
   to one fsynced journal append measured in the same run (the floor).

Run: ``.venv/bin/pytest benchmarks/bench_capture.py -s``. The first takes a few minutes.
"""

from __future__ import annotations

import statistics
import time

import pytest

from imgpipe import demo
from imgpipe.capture import calibrate
from imgpipe.capture import engine as capture
from imgpipe.capture.devices import devices
from imgpipe.capture.journal import Journal
from imgpipe.config import edit_toml
from imgpipe.dataset import live as live_processing
from imgpipe.config import load_workspace_cell

#: s per shot of a Canon EOS 6D Mark II over USB: exposure, card/RAM write, JPEG download.
REALISTIC_DELAY_S = 1.5
LAG_TARGET_S = 2.0
OVERHEAD_TARGET_S = 0.050


@pytest.fixture(scope="module")
def full_ws(tmp_path_factory):
    ws = demo.write_workspace(tmp_path_factory.mktemp("cell"), delay_s=0.0)
    cell = load_workspace_cell(ws)
    with devices(cell, ws, use_daemon=False) as dev:
        calibrate.run_calibration(ws, 1, robot=dev.robot, camera=dev.camera, cell=cell)
    with edit_toml(ws.cell_toml) as doc:
        doc["sim_camera"]["delay_s"] = REALISTIC_DELAY_S
    return ws


def test_process_lag_after_last_shot(benchmark, full_ws):
    ws = full_ws
    cell = load_workspace_cell(ws)
    out = {}

    def run():
        with devices(cell, ws, use_daemon=False) as dev:
            plan = capture.plan_capture(ws, 1, cell=cell)
            engine = capture.CaptureEngine(plan, robot=dev.robot, shooter=dev.shooter())
            out["live"] = live_processing.attach(engine, workspace=ws, reshoot=0)
            out["res"] = engine.run()

    benchmark.pedantic(run, rounds=1, iterations=1)
    res, live = out["res"], out["live"]
    assert live.processed is not None and len(live.processed.records) == 23
    lag = live.processed_t - res.last_shot_t
    shoot = statistics.median(s.timing["shoot"] for s in res.steps)
    benchmark.extra_info.update({
        "lag_s": lag, "lag_target_s": LAG_TARGET_S, "lag_over_target": lag / LAG_TARGET_S,
        "shot_period_s": shoot, "lag_over_shot_period": lag / shoot, "delay_s": REALISTIC_DELAY_S,
        "statuses": {k: sum(1 for r in live.processed.records if r.status.value == k)
                     for k in ("ok", "flagged", "quarantined")},
    })
    print(f"\nprocessing done {lag:.2f} s after the last shot (target {LAG_TARGET_S} s) = "
          f"{lag / shoot:.2f}x one shot period ({shoot:.2f} s)")


def test_runner_overhead_per_waypoint(benchmark, tmp_path):
    ws = demo.write_workspace(tmp_path / "small", size=(390, 260))
    cell = load_workspace_cell(ws)
    # Reference: one fsynced journal append on the same disk.
    j = Journal(tmp_path / "ref")
    t = []
    for i in range(20):
        t0 = time.perf_counter()
        j.append({"event": "pose", "region": i, "run": "ref", "part": 1, "joints": [0.0] * 6})
        t.append(time.perf_counter() - t0)
    ref = statistics.median(t)
    overheads = []

    def run():
        with devices(cell, ws, use_daemon=False) as dev:
            plan = capture.plan_capture(ws, 1, cell=cell)
            res = capture.CaptureEngine(plan, robot=dev.robot, shooter=dev.shooter()).run()
        overheads.extend(s.overhead_s for s in res.steps)

    benchmark.pedantic(run, rounds=3, iterations=1, warmup_rounds=1)
    med, worst = statistics.median(overheads), max(overheads)
    benchmark.extra_info.update({
        "overhead_median_s": med, "overhead_max_s": worst, "target_s": OVERHEAD_TARGET_S,
        "median_over_target": med / OVERHEAD_TARGET_S, "journal_append_s": ref, "ratio": med / ref,
    })
    print(f"\nrunner overhead per waypoint: median {med * 1e3:.1f} ms, worst {worst * 1e3:.1f} ms "
          f"(target {OVERHEAD_TARGET_S * 1e3:.0f} ms) = {med / ref:.1f}x one fsynced journal append ({ref * 1e3:.2f} ms)")
