"""The sim camera: renders the region at the actual pose, deterministic, EXIF exposure, injected faults."""

import hashlib
import json

import cv2
import numpy as np
import pytest

from imgpipe import synth
from imgpipe.camera import CameraError, ShotView, capture_with_retries, make_camera
from imgpipe.camera.exif import exposure_problems, read_exposure
from imgpipe.camera.sim import SimCamera
from imgpipe.config import CameraSettings, Cell, SimCameraOptions

W, H = 192, 128
NOMINAL = [0.40, -0.10, 0.30, 0.0, 3.1416, 0.0]
# 4 mm / 3 mm off and 0.6 deg about the optical axis: a repeatability miss, exaggerated
ACTUAL = [0.404, -0.097, 0.301, 0.0, 3.1416, 0.0105]


def _cam(**kw):
    c = SimCamera(SimCameraOptions(width=W, height=H, **kw))
    c.open()
    c.apply_settings(CameraSettings())
    return c


def _decode(path):
    return cv2.imdecode(np.fromfile(str(path), np.uint8), cv2.IMREAD_COLOR)


def test_shot_is_the_region_seen_from_the_actual_pose(tmp_path):
    cam = _cam(seed=3)
    shot = cam.capture(tmp_path, "region_02", view=ShotView(1, 2, NOMINAL, ACTUAL))
    H_true = synth.camera_homography(NOMINAL, ACTUAL, size=(W, H))
    H_rec = np.array(json.loads(shot.exif["sim_H"]))
    np.testing.assert_allclose(H_rec, H_true, rtol=1e-9, atol=1e-12)
    assert np.abs(H_true - np.eye(3)).max() > 1e-3  # the pose error really moves the view
    img = _decode(shot.primary.path).astype(np.float32)
    seen = synth.render_view(1, 2, size=(W, H), H=H_true, seed=3).astype(np.float32)
    calib = synth.render_view(1, 2, size=(W, H), seed=3).astype(np.float32)
    err_seen = np.abs(img - seen).mean()
    err_calib = np.abs(img - calib).mean()
    assert err_seen < 4.0  # only sensor noise and JPEG loss
    assert err_calib > 2 * err_seen  # it is not the calibration view


def test_no_pose_renders_the_calibration_view(tmp_path):
    shot = _cam().capture(tmp_path, "r", view=ShotView(1, 1))
    np.testing.assert_array_equal(np.array(json.loads(shot.exif["sim_H"])), np.eye(3))
    calib = synth.render_view(1, 1, size=(W, H), seed=0).astype(np.float32)
    assert np.abs(_decode(shot.primary.path).astype(np.float32) - calib).mean() < 4.0


def test_deterministic_under_seed(tmp_path):
    view = ShotView(1, 1, NOMINAL, ACTUAL)
    a = _cam(seed=7).capture(tmp_path / "a", "s", view=view)
    b = _cam(seed=7).capture(tmp_path / "b", "s", view=view)
    c = _cam(seed=8).capture(tmp_path / "c", "s", view=view)
    assert a.primary.sha256 == b.primary.sha256
    assert (tmp_path / "a" / "s.jpg").read_bytes() == (tmp_path / "b" / "s.jpg").read_bytes()
    assert c.primary.sha256 != a.primary.sha256


def test_file_handed_over_intact_with_exif_exposure(tmp_path):
    cam = _cam()
    cam.apply_settings(CameraSettings(aperture="16", shutterspeed="1/125", iso="3200"))
    shot = cam.capture(tmp_path, "region_01")
    data = shot.primary.path.read_bytes()
    assert shot.primary.sha256 == hashlib.sha256(data).hexdigest()
    assert shot.primary.size == len(data)
    assert shot.primary.path.name == "region_01.jpg"
    exif = read_exposure(data)
    assert (exif["aperture"], exif["shutterspeed"], exif["iso"]) == ("16", "1/125", "3200")
    assert {k: shot.exif[k] for k in ("aperture", "shutterspeed", "iso")} == {k: exif[k] for k in ("aperture", "shutterspeed", "iso")}
    assert shot.settings["iso"] == "3200"
    assert list(tmp_path.glob(".*.tmp")) == []
    assert exposure_problems(shot.exif, CameraSettings(aperture="16", shutterspeed="1/125", iso="3200")) == []
    assert len(exposure_problems(shot.exif, CameraSettings())) == 3  # vs F/22 1/100 ISO 5000


def test_refuses_to_shoot_before_exposure_applied(tmp_path):
    cam = SimCamera(SimCameraOptions(width=W, height=H))
    cam.open()
    with pytest.raises(CameraError) as e:
        cam.capture(tmp_path, "x")
    assert e.value.code == "settings"
    assert not any(tmp_path.iterdir())


def test_default_size_is_the_real_sensor():
    o = SimCameraOptions()
    assert (o.width, o.height) == (6240, 4160)
    assert SimCamera(o).size == (6240, 4160)


def test_per_shot_delay(tmp_path, monkeypatch):
    import imgpipe.camera.sim as sim

    slept = []
    monkeypatch.setattr(sim.time, "sleep", lambda s: slept.append(s))
    cam = _cam(delay_s=1.25)
    cam.capture(tmp_path, "a")
    cam.capture(tmp_path, "b")
    assert slept == [1.25, 1.25]


def test_injected_faults_raise_the_backend_codes(tmp_path):
    cam = _cam(faults={"busy": [1], "usb_reset": [2], "timeout": [4], "disconnect": [5], "wrong_exposure": [6]})
    cam.capture(tmp_path, "s0")
    codes = []
    for i in range(1, 7):
        try:
            shot = cam.capture(tmp_path, f"s{i}")
            codes.append(("ok", exposure_problems(shot.exif, CameraSettings())))
        except CameraError as e:
            codes.append(e.code)
            if e.code in ("usb", "disconnect"):
                # closed until re-opened
                with pytest.raises(CameraError) as again:
                    cam.capture(tmp_path, "closed")
                assert again.value.code == "disconnect"
                cam.open()
    # a call on the closed camera is refused before it reaches the body, so it takes no shot index
    assert codes[:2] == ["busy", "usb"]
    assert codes[2] == ("ok", [])
    assert codes[3:5] == ["timeout", "disconnect"]
    assert codes[5][0] == "ok" and [p.split(":")[0] for p in codes[5][1]] == ["iso"]
    saved = sorted(p.name for p in tmp_path.glob("*.jpg"))
    assert "s1.jpg" not in saved and "s2.jpg" not in saved  # faulted shots leave no file


def test_capture_with_retries_rides_over_faults(tmp_path):
    cam = _cam(faults={"busy": [0], "usb_reset": [1]})
    seen = []
    slept = []
    shot = capture_with_retries(cam, tmp_path, "region_01", retries=3, backoff_s=0.5,
                                on_fault=lambda e, n: seen.append((e.code, n)), sleep=slept.append)
    assert seen == [("busy", 0), ("usb", 1)]
    assert slept == [0.5, 1.0]
    assert shot.retries == 2
    assert shot.primary.path.is_file()


def test_retries_exhausted_raise(tmp_path):
    cam = _cam(faults={"timeout": [0, 1, 2]})
    with pytest.raises(CameraError) as e:
        capture_with_retries(cam, tmp_path, "r", retries=2, backoff_s=0, sleep=lambda s: None)
    assert e.value.code == "timeout"


def test_unknown_fault_name_refused():
    with pytest.raises(ValueError, match="usb_rest"):
        SimCamera(SimCameraOptions(faults={"usb_rest": [1]}))


def test_make_camera_picks_the_named_backend():
    cell = Cell(camera="sim", robot="sim", sim_camera=SimCameraOptions(width=W, height=H, seed=5))
    cam = make_camera(cell)
    assert cam.backend == "sim" and cam.options.seed == 5


def _cli_workspace(tmp_path):
    root = tmp_path / "ws"
    (root / "calibration" / "part_1").mkdir(parents=True)
    (root / "cell.toml").write_text(f'camera = "sim"\nrobot = "sim"\n[sim_camera]\nwidth = {W}\nheight = {H}\n')
    (root / "calibration" / "part_1" / "part.toml").write_text(
        '[part]\nid = 1\n[camera]\naperture = "16"\nshutterspeed = "1/125"\niso = 3200\n'
        '[[region]]\nid = 1\ncalibration = "region_01.jpg"\nmask = {rect = [0, 0, 10, 10]}\n')
    return root


def _cli():
    import typer

    from imgpipe.cli import camera as cli_camera

    app = typer.Typer()
    cli_camera.register(app)
    return app


def test_cli_shoot_uses_the_part_exposure(tmp_path):
    from typer.testing import CliRunner

    root = _cli_workspace(tmp_path)
    out = tmp_path / "test.jpg"
    r = CliRunner().invoke(_cli(), ["camera", "shoot", str(out), "-w", str(root), "--json"])
    assert r.exit_code == 0, r.output
    doc = json.loads(r.stdout.strip().splitlines()[-1])
    assert doc["backend"] == "sim" and doc["problems"] == []
    assert (doc["exif"]["aperture"], doc["exif"]["shutterspeed"], doc["exif"]["iso"]) == ("16", "1/125", "3200")
    assert doc["files"][0]["sha256"] == hashlib.sha256(out.read_bytes()).hexdigest()


def test_cli_config_shows_current_and_wanted(tmp_path):
    from typer.testing import CliRunner

    root = _cli_workspace(tmp_path)
    r = CliRunner().invoke(_cli(), ["camera", "config", "-w", str(root), "--json"])
    assert r.exit_code == 0, r.output
    doc = json.loads(r.stdout.strip().splitlines()[-1])
    assert doc["wanted"]["iso"] == "3200" and doc["widgets"]["iso"]["value"] == "100"  # not applied by 'config'


def test_unwritable_destination_is_a_disk_fault_not_retried(tmp_path):
    blocker = tmp_path / "capture"
    blocker.write_text("a file where the run folder should be")
    cam = _cam()
    calls = []
    with pytest.raises(CameraError) as e:
        capture_with_retries(cam, blocker / "run1", "region_01", retries=3, backoff_s=0,
                             on_fault=lambda err, n: calls.append(err.code), sleep=lambda s: None)
    assert e.value.code == "disk" and "run1" in str(e.value)
    assert calls == ["disk"]  # reported once, not retried


def test_claim_fault_on_open():
    cam = SimCamera(SimCameraOptions(width=W, height=H, faults={"claim": [0]}))
    with pytest.raises(CameraError) as e:
        cam.open()
    assert e.value.code == "claim" and "another program" in str(e.value)
    cam.open()  # the other program let go
    assert cam.apply_settings(CameraSettings())["iso"] == "5000"


def test_sim_lists_the_bodys_choices_and_refuses_others():
    """issue 14: `imgpipe camera config` on the sim listed no choices."""
    from imgpipe.camera.sim import CHOICES

    cam = SimCamera(SimCameraOptions(width=64, height=64))
    cam.open()
    widgets = cam.exposure_widgets()
    for k in ("aperture", "shutterspeed", "iso"):
        assert widgets[k]["choices"] == CHOICES[k] and widgets[k]["value"] in CHOICES[k]
    assert "22" in CHOICES["aperture"] and "1/100" in CHOICES["shutterspeed"] and "5000" in CHOICES["iso"]
    got = cam.apply_settings(CameraSettings(aperture="22", shutterspeed="1/100", iso="5000"))
    assert (got["aperture"], got["shutterspeed"], got["iso"]) == ("22", "1/100", "5000")
    with pytest.raises(CameraError, match="iso = '5001' is not a choice"):
        cam.apply_settings(CameraSettings(iso="5001"))
    assert cam.read_settings()["iso"] == "5000"  # nothing changed


def test_cli_list_shows_the_simulated_camera(tmp_path):
    # Issue 27 item 12: with camera = "sim" the list had no camera at all.
    from typer.testing import CliRunner

    from imgpipe.cli import app

    root = _cli_workspace(tmp_path)
    r = CliRunner().invoke(app, ["camera", "list", "-w", str(root), "--json"])
    assert r.exit_code == 0, r.output
    doc = json.loads(r.stdout)
    assert doc["backend"] == "sim"
    sim_cams = [c for c in doc["cameras"] if c["simulated"]]
    assert [(c["model"], c["port"]) for c in sim_cams] == [("Canon EOS 6D Mark II", "sim")]
    assert sim_cams[0]["describe"].startswith(f"sim Canon EOS 6D Mark II, {W}x{H} px")
    assert all(c["simulated"] is False for c in doc["cameras"][1:])
    r = CliRunner().invoke(app, ["camera", "list", "-w", str(root)])
    assert r.exit_code == 0 and "Canon EOS 6D Mark II" in r.output and "SIMULATED" in r.output


def _shipped_workspace(tmp_path):
    """A copy of the repository's own workspace (the README's commands run there)."""
    import shutil
    from pathlib import Path

    repo = Path(__file__).resolve().parents[2]
    root = tmp_path / "shipped"
    shutil.copytree(repo / "calibration" / "part_1", root / "calibration" / "part_1",
                    ignore=shutil.ignore_patterns("*.jpg", "runs", ".incoming-*", "backup-*"))
    shutil.copy(repo / "cell.toml", root / "cell.toml")
    if (repo / "masks").is_dir():
        shutil.copytree(repo / "masks", root / "masks")
    return root


def test_cli_test_shot_works_in_the_shipped_workspace(tmp_path):
    # Issue 27 item 12: `camera shoot test.jpg --json` in the shipped workspace (the twin's mesh scene) exited 1
    # with no JSON: the shot had no robot pose. It renders the first region at its taught pose, as calibration does.
    from typer.testing import CliRunner

    from imgpipe.cli import app
    from imgpipe.config import load_workspace_part
    from imgpipe.workspace import Workspace

    root = _shipped_workspace(tmp_path)
    out = tmp_path / "test.jpg"
    r = CliRunner().invoke(app, ["camera", "shoot", str(out), "-w", str(root), "--json"])
    assert r.exit_code == 0, r.output
    doc = json.loads(r.stdout)
    assert doc["backend"] == "sim" and doc["part"] == 1 and doc["region"] == 1 and doc["problems"] == []
    assert doc["files"][0]["sha256"] == hashlib.sha256(out.read_bytes()).hexdigest()
    truth = json.loads(out.with_suffix(".truth.json").read_text())
    taught = load_workspace_part(Workspace(root), 1).region(1).tcp_pose
    assert truth["pose"]["from"] == "region tcp_pose" and np.allclose(truth["pose"]["tcp"], taught)
    img = cv2.imread(str(out), cv2.IMREAD_GRAYSCALE)
    assert img.std() > 10  # the part, not an empty frame
    # Errors under --json are one JSON object too: a region the part does not have is bad input.
    r = CliRunner().invoke(app, ["camera", "shoot", str(out), "-w", str(root), "--json", "--region", "99"])
    assert r.exit_code == 2
    err = json.loads(r.stdout)
    assert err["ok"] is False and err["exit_code"] == 2 and "--region 99: the part has no such region" in err["error"]
