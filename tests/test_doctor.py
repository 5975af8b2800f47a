"""``imgpipe doctor`` against the stand-ins: a healthy cell is all ok, each fault is one failing item with its fix,
and the arm is never moved (ur_rtde's control interface is never constructed)."""

from __future__ import annotations

import json
import sys
import types
from pathlib import Path

import cv2
import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).parent))
import gphoto2_standin as standin  # noqa: E402
from ur_rtde_standin import FakeController  # noqa: E402

from imgpipe import doctor  # noqa: E402
from imgpipe.config import CameraSettings  # noqa: E402
from imgpipe.robot import kinematics as K  # noqa: E402
from imgpipe.sim import RendererUnavailable  # noqa: E402
from imgpipe.workspace import Workspace  # noqa: E402

HOST = "192.0.2.10"
TOOL = [0.0, 0.0, 0.15, 0.0, 0.0, 0.0]  # the camera 150 mm beyond the flange, m and rad
Q = [0.1, -1.4, 1.5, -1.6, -1.5, 0.2]
REAL_CELL = f"""camera = "gphoto2"
robot = "ur_rtde"
mount = "camera_on_arm"

[ur_rtde]
host = "{HOST}"

[motion]
tcp_offset = {TOOL}
"""
PART = """[part]
id = 1
name = "bracket"

[camera]
aperture = "{aperture}"
shutterspeed = "1/100"
iso = "5000"

[[region]]
id = 1
calibration = "region_01.jpg"
mask = "region_01.png"

[[region]]
id = 2
calibration = "region_02.jpg"
mask = "region_02.png"
"""


def make_workspace(root: Path, cell: str = REAL_CELL, *, aperture: str = "22") -> Workspace:
    ws = Workspace(root)
    root.mkdir(parents=True, exist_ok=True)
    ws.cell_toml.write_text(cell)
    ws.part_dir(1).mkdir(parents=True)
    ws.masks_dir(1).mkdir(parents=True)
    ws.part_toml(1).write_text(PART.format(aperture=aperture))
    img = np.full((32, 48, 3), 128, np.uint8)
    for r in (1, 2):
        cv2.imwrite(str(ws.part_dir(1) / f"region_{r:02d}.jpg"), img)
        cv2.imwrite(str(ws.masks_dir(1) / f"region_{r:02d}.png"), np.full((32, 48), 255, np.uint8))
    return ws


def make_proc(root: Path, *, mem_kb: int = 8_000_000, gvfs: bool = False) -> Path:
    """A /proc with meminfo and, with ``gvfs``, gvfs's gphoto2 monitor as pid 4242."""
    root.mkdir(parents=True, exist_ok=True)
    (root / "meminfo").write_text(f"MemTotal:       16000000 kB\nMemAvailable:   {mem_kb} kB\n")
    (root / "1").mkdir()
    (root / "1" / "comm").write_text("systemd\n")
    if gvfs:
        (root / "4242").mkdir()
        (root / "4242" / "comm").write_text("gvfs-gphoto2-vo\n")
    return root


class Cell:
    """A healthy stand-in cell: a 6D Mark II in M with the lens on MF, a UR in remote control with the camera TCP."""

    def __init__(self, tmp_path: Path):
        self.ws = make_workspace(tmp_path / "ws")
        self.proc = make_proc(tmp_path / "proc")
        self.body = standin.Body()
        self.body.widget("focusmode")._value = "Manual"  # the lens's switch on MF (config.c eos_focusmodes 0x0003)
        self.ctl = FakeController(q=Q)
        self.ctl.tcp_offset = list(TOOL)  # the pendant's TCP is the camera's
        self.ctl.pendant_tcp = list(TOOL)
        self.renderer = lambda: "stand-in renderer, OpenGL 450"

    def run(self, **kw) -> list[doctor.Item]:
        # A healthy disk: 1 MiB in 10 ms, whatever the shared machine's load (the speed's grading has its own test).
        ticks = iter([0.0, 0.01])
        kw.setdefault("clock", lambda: next(ticks))
        return doctor.run(self.ws, gp=standin.make_module(self.body), rtde=self.ctl.rtde, renderer=self.renderer,
                          proc=self.proc, disk_mb=1, **kw)


def by_check(items: list[doctor.Item]) -> dict[str, doctor.Item]:
    out: dict[str, doctor.Item] = {}
    for i in items:
        assert i.check not in out or i.check.startswith("workspace"), f"two items for {i.check}"
        out.setdefault(i.check, i)
    return out


@pytest.fixture
def cell(tmp_path) -> Cell:
    return Cell(tmp_path)


# ---------------------------------------------------------------- healthy


def test_a_healthy_standin_cell_is_all_ok(cell):
    items = cell.run()
    bad = [i for i in items if i.status != doctor.OK]
    assert not bad, bad
    checks = [i.check for i in items]
    assert checks == ["workspace cell", "workspace part 1", "camera usb", "camera claim", "camera mode", "camera lens",
                      "camera exposure", "camera target", "camera space", "robot link", "robot polyscope",
                      "robot remote", "robot tcp", "robot safety", "robot program", "twin egl", "disk write"]
    got = by_check(items)
    assert "Canon EOS 6d Mark II at usb:001,004" in got["camera usb"].message
    assert got["camera usb"].message.startswith("REAL") and got["robot link"].message.startswith("REAL")
    assert "Internal RAM" in got["camera target"].message
    assert "7812 MB" in got["camera space"].message  # 8,000,000 kB from the stand-in's meminfo
    assert "PolyScope 5.11.1.108318" == got["robot polyscope"].message
    assert "read-only" in got["robot link"].message and "stops a running program" in got["robot link"].message
    assert doctor.exit_code(items) == 0
    # The exposure was set on the body and read back: the stand-in's defaults were f/5.6, 1/60 s, ISO Auto.
    assert [cell.body.value(k) for k in ("aperture", "shutterspeed", "iso")] == ["22", "1/100", "5000"]


def test_the_parts_exposure_is_used_with_part(cell):
    cell.ws.part_toml(1).write_text(PART.format(aperture="16"))
    assert doctor.exit_code(cell.run(part=1)) == 0
    assert cell.body.value("aperture") == "16"
    with pytest.raises(doctor.ConfigError, match="no such part"):
        cell.run(part=7)


# ---------------------------------------------------------------- faults: one failing item each, with its fix


def _mode_av(c: Cell) -> None:
    c.body.widget("autoexposuremode")._value = "AV"


def _lens_af(c: Cell) -> None:
    c.body.widget("focusmode")._value = "One Shot"


def _claimed(c: Cell) -> None:
    c.body.claimed_elsewhere = True  # init answers -53


def _no_camera(c: Cell) -> None:
    c.body.present = False


def _unreachable(c: Cell) -> None:
    c.ctl.reachable = False


def _polyscope_54(c: Cell) -> None:
    c.ctl.polyscope = "5.4.3.77585"


def _local(c: Cell) -> None:
    c.ctl.remote = False


def _tcp_mismatch(c: Cell) -> None:
    c.ctl.tcp_offset = [0.0] * 6  # the pendant's TCP left at the flange
    c.ctl.pendant_tcp = [0.0] * 6


def _protective_stop(c: Cell) -> None:
    c.ctl.protective_stop()


def _emergency_stop(c: Cell) -> None:
    c.ctl.safety_mode = 7


def _power_off(c: Cell) -> None:
    c.ctl.robot_mode = 3


def _low_ram(c: Cell) -> None:
    make_proc(c.proc.parent / "proc-low", mem_kb=100_000)
    c.proc = c.proc.parent / "proc-low"


def _card_full(c: Cell) -> None:
    c.ws.part_toml(1).write_text(PART.format(aperture="22").replace('iso = "5000"', 'iso = "5000"\n'
                                                                     'capturetarget = "Memory card"'))
    c.body.widget("availableshots")._value = "0"


FAULTS = [
    # (fault, check, status, in the message, in the fix)
    (_mode_av, "camera mode", "fail", "'AV', not M", "turn the mode dial to M"),
    (_lens_af, "camera lens", "fail", "'One Shot'", "focus switch to MF"),
    (_claimed, "camera claim", "fail", "-53", "gvfs-gphoto2-volume-monitor"),
    (_no_camera, "camera usb", "fail", "none detected on USB", "USB cable"),
    (_unreachable, "robot link", "fail", f"{HOST}: not reachable over RTDE", "ping it"),
    (_polyscope_54, "robot remote", "warn", "PolyScope 5.4.3.77585 cannot report remote control", "Remote Control"),
    (_local, "robot remote", "fail", "Local control", "switch to Remote Control"),
    (_tcp_mismatch, "robot tcp", "fail", "150 mm", "Installation > General > TCP"),
    (_protective_stop, "robot safety", "fail", "protective stop (safety PROTECTIVE_STOP)", "unlock the protective stop"),
    (_emergency_stop, "robot safety", "fail", "emergency stop (safety ROBOT_EMERGENCY_STOP)", "release the e-stop"),
    (_power_off, "robot safety", "fail", "robot mode POWER_OFF", "power it on"),
    (_low_ram, "camera space", "fail", "98 MB of RAM free", "close other programs"),
    (_card_full, "camera space", "fail", "0 shots left", "empty, unlocked card"),
]


@pytest.mark.parametrize("fault,check,status,message,fix", FAULTS, ids=[f[0].__name__.strip("_") for f in FAULTS])
def test_each_fault_is_its_own_item_with_the_fix(cell, fault, check, status, message, fix):
    fault(cell)
    items = cell.run(part=1 if fault is _card_full else None)
    not_ok = [i for i in items if i.status != doctor.OK]
    assert [(i.check, i.status) for i in not_ok] == [(check, status)], not_ok  # exactly this one, nothing else
    assert message in not_ok[0].message and fix in not_ok[0].fix, not_ok[0]
    assert doctor.exit_code(items) == (1 if status == "fail" else 0)


def test_checks_that_depend_on_a_failed_one_are_left_out(cell):
    _no_camera(cell)
    _unreachable(cell)
    checks = [i.check for i in cell.run()]
    assert not [c for c in checks if c.startswith("camera") and c != "camera usb"]
    assert not [c for c in checks if c.startswith("robot") and c != "robot link"]
    c2 = Cell(cell.ws.root.parent / "again")
    _mode_av(c2)  # outside M the body takes no exposure: no second item for it
    assert "camera exposure" not in [i.check for i in c2.run()]


def test_a_permission_error_and_gvfs_are_reported_with_what_to_do(cell, tmp_path):
    cell.proc = make_proc(tmp_path / "proc-gvfs", gvfs=True)
    got = by_check(cell.run())
    assert got["camera claim"].status == "warn" and "pid 4242" in got["camera claim"].message
    cell.body.fail("init", standin._gp.GP_ERROR_IO, times=2)  # the device node is not ours: -7 at init
    got = by_check(cell.run())
    assert got["camera claim"].status == "fail" and "-7 at init" in got["camera claim"].message
    assert "udev" in got["camera claim"].fix


def test_an_exposure_the_lens_does_not_offer_fails_with_the_choices(cell):
    cell.ws.part_toml(1).write_text(PART.format(aperture="1.4"))  # the EF 100 mm Macro opens to f/2.8
    got = by_check(cell.run(part=1))
    assert got["camera exposure"].status == "fail" and "aperture = '1.4' is not offered" in got["camera exposure"].message
    assert "imgpipe camera config" in got["camera exposure"].fix


def _drop_widget(body: standin.Body, name: str) -> None:
    parent = body.widget(name).get_parent()
    parent._children = [c for c in parent._children if c.get_name() != name]


def test_what_the_body_does_not_report_is_a_warning_not_a_pass(cell):
    _drop_widget(cell.body, "focusmode")
    got = by_check(cell.run())
    assert got["camera lens"].status == "warn" and "no focus mode" in got["camera lens"].message
    cell.ws.part_toml(1).write_text(PART.format(aperture="22").replace('iso = "5000"', 'iso = "5000"\n'
                                                                       'capturetarget = "Memory card"'))
    cell.body.widget("availableshots")._value = "n/a"
    got = by_check(cell.run(part=1))
    assert got["camera space"].status == "warn" and "does not report available shots" in got["camera space"].message
    cell.body.widget("availableshots")._value = "12"
    got = by_check(cell.run(part=1))
    assert got["camera space"].status == "warn" and "holds 12 more shots" in got["camera space"].message
    assert "written to the card" in got["camera target"].message


def test_a_running_program_and_polyscope_54_are_warnings(cell):
    cell.ctl.user_program = True
    cell.ctl.loaded_program = "/programs/pick.urp"
    _polyscope_54(cell)
    items = cell.run()
    got = by_check(items)
    assert got["robot program"].status == "warn" and "PLAYING /programs/pick.urp" in got["robot program"].message
    assert "stops it when it connects" in got["robot program"].message
    assert got["robot polyscope"].status == "ok" and got["robot remote"].status == "warn"
    assert doctor.exit_code(items) == 0


# ---------------------------------------------------------------- the arm is never moved


def test_doctor_never_moves_the_arm_nor_constructs_the_control_interface(cell, monkeypatch):
    from imgpipe.robot.ur import URRobot

    cell.ctl.user_program = True  # a program the control interface's constructor would stop

    def forbidden(*a, **k):
        raise AssertionError("doctor constructed RTDEControlInterface (its constructor stops a running program)")

    cell.ctl.rtde.RTDEControlInterface = forbidden
    for verb in ("connect", "arm", "move_joints", "move_path", "move_tcp", "freedrive", "stop"):
        monkeypatch.setattr(URRobot, verb, lambda self, *a, _v=verb, **k: pytest.fail(f"doctor called URRobot.{_v}"))
    q_before = list(cell.ctl.q)
    items = cell.run()
    assert doctor.exit_code(items) == 0  # the checks ran: a vacuous pass would not reach the robot at all
    assert [c for c in cell.ctl.calls if c[0] == "control"] == []
    assert cell.ctl.motion_calls() == [] and cell.ctl.library("stop running program") == []
    assert cell.ctl.library("upload") == [] and cell.ctl.user_program
    assert cell.ctl.q == q_before
    assert {c[:2] for c in cell.ctl.calls} >= {("receive", "__init__"), ("receive", "disconnect"),
                                                ("dashboard", "connect"), ("dashboard", "programState")}


def test_the_readonly_robot_refuses_every_motion_verb():
    from imgpipe.config import URRtdeOptions
    from imgpipe.robot import RobotFault
    from imgpipe.robot.ur import URRobot

    ctl = FakeController(q=Q)
    r = URRobot(URRtdeOptions(host=HOST), rtde=ctl.rtde, notify=lambda m: None)
    r.connect_readonly()
    assert r.inspect()["q"] == Q
    for call in (r.arm, lambda: r.move_joints(Q, speed=0.1, accel=0.1), r.check, r.status):
        with pytest.raises(RobotFault, match="not connected|not confirmed"):
            call()
    r.close()
    assert ctl.motion_calls() == [] and not [c for c in ctl.calls if c[0] == "control"]


# ---------------------------------------------------------------- the rest


def test_the_tcp_estimate_recovers_the_active_tcp():
    tool = [0.01, -0.02, 0.15, 0.1, -0.2, 0.3]
    pose = K.matrix_to_pose(K.fk(Q, tool=tool))
    np.testing.assert_allclose(doctor.tcp_estimate(Q, pose), tool, atol=1e-9)
    d, a = doctor.pose_distance(tool, [0.01, -0.02, 0.16, 0.1, -0.2, 0.3])
    assert d == pytest.approx(0.01) and a == pytest.approx(0.0, abs=1e-9)
    turned = K.matrix_to_pose(K.pose_to_matrix(tool) @ K.pose_to_matrix([0, 0, 0, 0, 0, 0.05]))
    d, a = doctor.pose_distance(tool, turned)
    assert d == pytest.approx(0.0, abs=1e-12) and a == pytest.approx(0.05)


def test_the_disk_check_writes_durably_removes_its_file_and_grades_the_speed(tmp_path):
    it = doctor.disk_check(tmp_path, mb=2)
    assert it.status == "ok" and list(tmp_path.iterdir()) == []
    speed = float(it.message.split(" MB/s")[0])
    assert speed > 0
    ticks = iter([0.0, 1.0])  # 2 MiB in 1 s: 2.1 MB/s, slower than a shot arrives over USB
    slow = doctor.disk_check(tmp_path, mb=2, clock=lambda: next(ticks))
    assert slow.status == "warn" and slow.message.startswith("2 MB/s") and "SSD" in slow.fix
    gone = doctor.disk_check(tmp_path / "missing", mb=1)
    assert gone.status == "fail" and "cannot write" in gone.message


def test_egl_is_a_failure_only_where_the_twin_renders(cell):
    def no_egl():
        raise RendererUnavailable("sim renderer: no EGL context")

    cell.renderer = no_egl
    got = by_check(cell.run())
    assert got["twin egl"].status == "warn" and "only the twin needs it" in got["twin egl"].message
    from imgpipe.config import load_cell

    (cell.ws.root / "sim.toml").write_text('camera = "sim"\nrobot = "sim"\nmount = "camera_on_arm"\n'
                                           '[sim_camera]\nscene = "mesh"\n[motion]\ntcp_offset = [0, 0, 0.15, 0, 0, 0]\n')
    it = doctor.twin_check(load_cell(cell.ws.root / "sim.toml"), renderer=no_egl)
    assert it.status == "fail" and "libegl1" in it.fix


def test_the_workspace_layout_names_each_missing_file(cell):
    (cell.ws.masks_dir(1) / "region_02.png").unlink()
    (cell.ws.part_dir(1) / "region_01.jpg").unlink()
    got = [i for i in cell.run() if i.check.startswith("workspace part")]
    assert [(i.status, i.message.split(" (")[0]) for i in got] == [
        ("fail", "mask images missing for region 2"), ("warn", "calibration images missing for region 1")]
    cell.ws.part_toml(1).write_text("[part]\nid = 1\n[[region]]\nid = 0\n")
    got = [i for i in cell.run() if i.check == "workspace part 1"]
    assert len(got) == 1 and got[0].status == "fail" and "part.toml" in got[0].message


def test_without_cell_toml_only_the_rest_is_checked(cell):
    cell.ws.cell_toml.unlink()
    items = cell.run()
    assert items[0].check == "workspace cell" and items[0].status == "fail" and "not found" in items[0].message
    assert not [i for i in items if i.check.startswith(("camera", "robot"))]
    assert doctor.exit_code(items) == 1


def test_a_sim_cell_runs_what_makes_sense_and_says_simulated(tmp_path):
    ws = make_workspace(tmp_path / "ws", 'camera = "sim"\nrobot = "sim"\n')
    items = doctor.run(ws, renderer=lambda: "stand-in", proc=make_proc(tmp_path / "proc"), disk_mb=1)
    got = by_check(items)
    devices = [i for i in items if i.check.startswith(("camera", "robot"))]
    assert [i.check for i in devices] == ["camera", "camera exposure", "robot", "robot safety"]
    assert all("SIMULATED" in i.message for i in devices) and doctor.exit_code(items) == 0
    assert "f/22, 1/100 s, ISO 5000" in got["camera exposure"].message


# ---------------------------------------------------------------- the command


@pytest.fixture
def cli(cell, monkeypatch):
    """`imgpipe doctor` with the stand-ins where the real modules are imported."""
    monkeypatch.setitem(sys.modules, "gphoto2", standin.make_module(cell.body))
    rt = cell.ctl.rtde
    monkeypatch.setitem(sys.modules, "rtde_control", types.SimpleNamespace(RTDEControlInterface=rt.RTDEControlInterface))
    monkeypatch.setitem(sys.modules, "rtde_receive", types.SimpleNamespace(RTDEReceiveInterface=rt.RTDEReceiveInterface))
    monkeypatch.setitem(sys.modules, "dashboard_client", types.SimpleNamespace(DashboardClient=rt.DashboardClient))
    from typer.testing import CliRunner

    from imgpipe.cli import app

    return lambda *args: CliRunner().invoke(app, ["doctor", "-w", str(cell.ws.root), *args], terminal_width=80)


def test_the_command_prints_one_entry_per_item_at_80_columns(cell, cli):
    _protective_stop(cell)
    _lens_af(cell)
    r = cli()
    assert r.exit_code == 1, r.output
    lines = r.output.rstrip("\n").splitlines()
    assert lines and max(map(len, lines)) <= 80, [ln for ln in lines if len(ln) > 80]
    heads = [ln for ln in lines if not ln.startswith(" ")][:-1]  # the last line is the summary
    assert [h.split()[0] for h in heads if h.split()[0] != "OK"] == ["FAIL", "FAIL"]
    text = " ".join(ln.strip() for ln in lines)
    assert "fix: set the lens's focus switch to MF" in text and "fix: check the cell is clear" in text
    assert lines[-1].startswith("doctor: ") and "2 failed" in lines[-1]


def test_the_command_json_and_exit_codes(cell, cli):
    r = cli("--json")
    assert r.exit_code == 0, r.output
    items = json.loads(r.stdout)
    assert isinstance(items, list) and all(set(i) == {"check", "status", "message", "fix"} for i in items)
    # the renderer here is the machine's own: without EGL it warns, which is not the point of this test
    assert {i["status"] for i in items if i["check"] != "twin egl"} == {"ok"}
    _tcp_mismatch(cell)
    r = cli("--json")
    assert r.exit_code == 1
    assert [i["check"] for i in json.loads(r.stdout) if i["status"] == "fail"] == ["robot tcp"]
    r = cli("--part", "9")
    assert r.exit_code == 2 and "no such part" in r.output
    from typer.testing import CliRunner

    from imgpipe.cli import app

    r = CliRunner().invoke(app, ["doctor", "-w", str(cell.ws.root / "nowhere")])
    assert r.exit_code == 2 and "no such folder" in r.output


def test_default_settings_are_the_briefs():
    s = CameraSettings()
    assert (s.aperture, s.shutterspeed, s.iso) == ("22", "1/100", "5000")


# ---------------------------------------------------------------- the real cell (-m hardware)


@pytest.mark.hardware
def test_real_robot_doctor_reads_only_and_its_tcp_estimate_matches_gettcpoffset(tmp_path):
    """Runs doctor's robot checks against IMGPIPE_UR_HOST with the control interface forbidden, then checks
    the receive-side TCP estimate against getTCPOffset within doctor.TCP_TOL_M / TCP_TOL_RAD (the nominal
    DH model against the controller's calibrated one). That second half constructs RTDEControlInterface,
    which stops a running program (as test_robot_ur's hardware tests do); it never moves the arm."""
    import os

    from imgpipe.config import load_cell
    from imgpipe.extras import MissingExtraError
    from imgpipe.robot.ur import _RealRtde

    host = os.environ.get("IMGPIPE_UR_HOST")
    if not host:
        pytest.skip("set IMGPIPE_UR_HOST=<robot IP> to run against a real UR")
    real = _RealRtde()
    try:
        rtde = types.SimpleNamespace(RTDEReceiveInterface=real.RTDEReceiveInterface,
                                     DashboardClient=real.DashboardClient,
                                     RTDEControlInterface=lambda *a, **k: pytest.fail("doctor opened the control interface"))
        control = real.RTDEControlInterface
    except MissingExtraError as e:
        pytest.skip(str(e))
    (tmp_path / "cell.toml").write_text(f'camera = "sim"\nrobot = "ur_rtde"\n[ur_rtde]\nhost = "{host}"\n')
    items = doctor.robot_checks(load_cell(tmp_path / "cell.toml"), rtde=rtde)
    if items[0].status != doctor.OK:
        pytest.skip(f"no robot reachable at {host}: {items[0].message}")
    assert all(i.fix for i in items if i.status != doctor.OK), items
    r = real.RTDEReceiveInterface(host)
    c = control(host)
    try:
        est = doctor.tcp_estimate(r.getActualQ(), r.getActualTCPPose())
        d, a = doctor.pose_distance(est, c.getTCPOffset())
    finally:
        c.stopScript()
        c.disconnect()
        r.disconnect()
    assert d <= doctor.TCP_TOL_M and a <= doctor.TCP_TOL_RAD, (d, a)


@pytest.mark.hardware
def test_real_camera_doctor_checks_and_releases_the_camera(tmp_path):
    """Runs doctor's camera checks on the attached body (skips when none): every problem has a fix, and the
    camera is free again afterwards (it can be opened). Sets the default exposure; never releases the shutter."""
    from imgpipe.camera.gphoto2 import Gphoto2Camera
    from imgpipe.config import load_cell

    try:
        import gphoto2  # noqa: F401
    except ImportError:
        pytest.skip("python-gphoto2 is not installed")
    ws = make_workspace(tmp_path / "ws", 'camera = "gphoto2"\nrobot = "sim"\n')
    items = doctor.camera_checks(load_cell(ws.cell_toml), ws, CameraSettings())
    if items[0].status != doctor.OK:
        pytest.skip(f"no camera: {items[0].message}")
    assert all(i.fix for i in items if i.status != doctor.OK), items
    cam = Gphoto2Camera()
    cam.open()
    cam.close()
