"""Issue 30: a calibration run and a capture run are different exposures even when their
time-stamped names coincide (a small demo calibrates and captures within one second). When the
sensor noise was seeded by the run's name alone, the two images shared their noise, SIFT matched
the noise where it lies instead of the part where it moved, and a whole visit failed the inlier
ratio (0.01-0.21 < 0.20 on region 2 of the small demo in 5 of 8 draws)."""

from __future__ import annotations

import shutil

import pytest

from imgpipe.camera import ShotView
from imgpipe.camera.sim import variation
from imgpipe.config import SimCameraOptions, edit_toml, load_workspace_cell


def test_same_named_calibration_and_capture_runs_draw_their_own_noise_over_many_seeds():
    for seed in (0, 1, 7, 2**40 + 3):
        o = SimCameraOptions(seed=seed)
        for k in range(100):
            name = f"20261224T{163000 + k:06d}Z"
            for region in (1, 2):
                cal = variation(o, ShotView(1, region, run=name, attempt=1, specimen="calibration"), 0)
                shot = variation(o, ShotView(1, region, run=name, attempt=1), 0)
                assert cal.noise_seed != shot.noise_seed, (seed, name, region)
                # The same second's panel: the light is the run's, whoever the part is.
                assert cal.light == shot.light


@pytest.fixture(scope="module")
def small_demo(tmp_path_factory):
    pytest.importorskip("moderngl")
    from imgpipe import sim

    try:
        sim.renderer_info()
    except sim.RendererUnavailable as e:
        pytest.skip(str(e))
    from imgpipe import demo

    # Region 2 of the small demo: the low-texture view on which shared noise broke SIFT.
    return demo.write_workspace(tmp_path_factory.mktemp("base"), scene="mesh", size=(624, 416), regions=[2],
                                vane=sim.VaneParams(n_chord=64, n_span=32), area_per_sample_mm2=200.0)


@pytest.mark.parametrize("draw", range(5))
def test_a_capture_named_like_its_calibration_registers(small_demo, tmp_path, monkeypatch, draw):
    from imgpipe.capture import calibrate
    from imgpipe.capture import engine as capture
    from imgpipe.capture.devices import devices
    from imgpipe.dataset import live as live_processing
    from imgpipe.workspace import Workspace

    root = tmp_path / "ws"
    shutil.copytree(small_demo.root, root)
    with edit_toml(root / "cell.toml") as doc:
        doc["sim_camera"]["individual_share"] = 0.0  # identical parts: only the visit differs
    ws = Workspace(root)
    cell = load_workspace_cell(ws)
    name = f"20261224T16{draw:04d}Z"
    monkeypatch.setattr(calibrate, "default_run_name", lambda: name)  # both runs in the same second
    with devices(cell, ws, use_daemon=False) as dev:
        calibrate.run_calibration(ws, 1, robot=dev.robot, camera=dev.camera, daemon=None, cell=cell, yes=True)
        plan = capture.plan_capture(ws, 1, cell=cell, run=name)
        engine = capture.CaptureEngine(plan, robot=dev.robot, shooter=dev.shooter(), options=capture.RunOptions(yes=True))
        live = live_processing.attach(engine, workspace=ws, reshoot=0, report=False)
        engine.run()
    (rec,) = live.processed.records
    assert rec.registration is not None and rec.registration.inlier_ratio > 0.5, (rec.registration, rec.reason)
