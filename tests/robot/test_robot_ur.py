"""ur_rtde backend against the stand-in: exact calls, confirmation, fault mapping, reconnects."""

from __future__ import annotations

import os
import threading

import numpy as np
import pytest

from imgpipe.config import Cell, ConfigError, MotionOptions, URRtdeOptions, load_cell
from imgpipe.robot import RobotFault, make_robot
from imgpipe.robot import kinematics as K
from imgpipe.robot.base import Robot
from imgpipe.robot.ur import URRobot
from ur_rtde_standin import HOME, FakeController

HOST = "192.0.2.10"
Q1 = [0.1, -1.4, 1.5, -1.6, -1.5, 0.2]
Q2 = [-0.3, -1.2, 1.3, -1.8, -1.6, 0.5]
V, A = 0.25, 0.5


class FakeClock:
    """Monotonic time that moves on by ``step`` s at every reading (no test waits for real time)."""

    def __init__(self, step: float = 0.05):
        self.t, self.step = 0.0, step

    def __call__(self) -> float:
        self.t += self.step
        return self.t


def _robot(ctl: FakeController, *, attempts: int = 3, dashboard: bool = True, tool=None, arm: bool = True, motion=None,
           clock_step: float = 0.05):
    slept: list[float] = []
    notices: list[str] = []

    def notify(msg: str) -> None:
        notices.append(msg)
        ctl.calls.append(("notice", msg, ()))

    r = URRobot(
        URRtdeOptions(host=HOST, reconnect_attempts=attempts, reconnect_backoff_s=0.5, dashboard=dashboard),
        motion=motion or MotionOptions(joint_tol_rad=0.002),
        tool=tool,
        rtde=ctl.rtde,
        sleep=slept.append,
        clock=FakeClock(clock_step),
        poll=lambda dt: None,
        notify=notify,
    )
    r.slept = slept  # type: ignore[attr-defined]
    r.notices = notices  # type: ignore[attr-defined]
    r.connect()
    if arm:
        r.arm()
    return r


def test_protocol_and_connect_calls():
    ctl = FakeController()
    r = _robot(ctl, arm=False)
    assert isinstance(r, Robot) and r.is_real and r.backend == "ur_rtde"
    assert HOST in r.describe() and "REAL" in r.describe()
    assert ctl.calls[:3] == [
        ("receive", "__init__", (HOST, 500.0)),
        ("dashboard", "connect", ()),
        ("dashboard", "isInRemoteControl", ()),
    ]
    assert ("control", "__init__", (HOST, 500.0)) in ctl.calls
    assert ctl.motion_calls() == []
    np.testing.assert_allclose(r.joints(), HOME)
    st = r.status()
    assert st["safety_mode"] == "NORMAL" and st["robot_mode"] == "RUNNING" and st["remote_control"]
    ctl.protective_stop()
    assert r.status()["safety_mode"] == "PROTECTIVE_STOP" and not r.status()["program_running"]


def test_no_motion_without_confirmation():
    ctl = FakeController()
    r = _robot(ctl, arm=False)
    for verb, target in (("move_joints", Q1), ("move_tcp", ctl.tcp()), ("move_path", [Q1, Q2])):
        with pytest.raises(RobotFault) as ei:
            getattr(r, verb)(target, speed=0.1, accel=0.5)
        assert ei.value.kind == "not_armed" and "confirm" in str(ei.value)
    assert ctl.motion_calls() == []
    np.testing.assert_allclose(ctl.q, HOME)
    # A fresh connection is never armed either.
    r.arm()
    r.close()
    r2 = _robot(ctl, arm=False)
    with pytest.raises(RobotFault):
        r2.move_joints(Q1, speed=V, accel=A)
    assert ctl.motion_calls() == []


def test_move_joints_exact_call_and_arrival():
    ctl = FakeController()
    r = _robot(ctl)
    r.move_joints(Q1, speed=V, accel=A, blend=0.0)
    # Sent asynchronously (the last True) and polled by imgpipe.
    assert ctl.motion_calls() == [("control", "moveJ", (Q1, V, A, True))]
    np.testing.assert_allclose(r.joints(), Q1)
    np.testing.assert_allclose(r.nominal_tcp(), K.matrix_to_pose(K.fk(Q1)), atol=1e-12)
    assert r.state().ok


def test_nominal_tcp_uses_the_pendant_tcp_when_none_is_set():
    ctl = FakeController()
    ctl.tcp_offset = [0.0, 0.0, 0.2, 0.0, 0.0, 0.0]  # set on the pendant
    r = _robot(ctl)
    assert not any(c[1] == "setTcp" for c in ctl.calls)
    r.move_joints(Q1, speed=V, accel=A)
    np.testing.assert_allclose(r.nominal_tcp(), r.tcp_pose(), atol=1e-12)


def test_move_path_blends_all_but_last():
    ctl = FakeController()
    r = _robot(ctl)
    r.move_path([Q1, Q2], speed=V, accel=A, blend=0.02)
    (call,) = ctl.motion_calls()
    assert call[1] == "moveJ"
    assert call[2][0] == [[*Q1, V, A, 0.02], [*Q2, V, A, 0.0]]
    np.testing.assert_allclose(ctl.q, Q2)


def test_move_tcp_with_camera_tcp():
    tool = [0.0, 0.05, 0.12, 0.0, 0.0, 0.0]
    ctl = FakeController()
    r = _robot(ctl, tool=tool)
    assert ("control", "setTcp", (tool,)) in ctl.calls
    target = K.matrix_to_pose(K.fk(Q2, tool=tool))
    r.move_tcp(target, speed=0.1, accel=0.5)
    assert ctl.motion_calls()[0][:2] == ("control", "moveL")
    np.testing.assert_allclose(ctl.motion_calls()[0][2][0], target)
    np.testing.assert_allclose(r.tcp_pose(), target, atol=1e-9)
    np.testing.assert_allclose(r.joints(), Q2, atol=1e-9)


def test_limits_refused_before_any_call():
    ctl = FakeController()
    r = _robot(ctl)
    bad = list(Q1)
    bad[0] = 7.0
    for q, v in ((bad, V), (Q1, 5.0), (Q1, 0.0), (Q1[:5], V)):
        r.arm()
        with pytest.raises(RobotFault) as ei:
            r.move_joints(q, speed=v, accel=A)
        assert ei.value.kind == "limits"
    assert ctl.motion_calls() == []


@pytest.mark.parametrize(
    "setup,kind,hint",
    [
        (lambda c: c.protective_stop(), "protective_stop", "unlock"),
        (lambda c: setattr(c, "safety_mode", 7), "emergency_stop", "e-stop"),
        (lambda c: setattr(c, "safety_mode", 5), "safeguard_stop", "reset"),
        (lambda c: setattr(c, "safety_mode", 9), "safety_fault", "log"),
        (lambda c: setattr(c, "robot_mode", 5), "power_off", "brakes"),
        (lambda c: setattr(c, "program_running", False), "not_remote", "Remote Control"),
        (lambda c: setattr(c, "remote", False), "not_remote", "Remote Control"),
    ],
)
def test_state_checked_between_waypoints(setup, kind, hint):
    ctl = FakeController()
    r = _robot(ctl)
    r.move_joints(Q1, speed=V, accel=A)
    setup(ctl)
    assert not r.state().ok
    with pytest.raises(RobotFault) as ei:
        r.move_joints(Q2, speed=V, accel=A)
    assert ei.value.kind == kind and hint in str(ei.value)
    assert len(ctl.motion_calls()) == 1  # the second move was never sent
    assert not r.armed  # a fault needs a new confirmation


def test_protective_stop_during_move():
    ctl = FakeController()
    ctl.protective_stop_on = {1}
    r = _robot(ctl)
    r.move_joints(Q1, speed=V, accel=A)
    with pytest.raises(RobotFault) as ei:
        r.move_joints(Q2, speed=V, accel=A)
    assert ei.value.kind == "protective_stop"
    assert "unlock the protective stop on the pendant" in str(ei.value)
    st = r.state()
    assert st.protective_stop and not st.ok
    assert not r.armed
    with pytest.raises(RobotFault) as ei:
        r.move_joints(Q2, speed=V, accel=A)
    assert ei.value.kind == "not_armed"
    assert len(ctl.motion_calls()) == 2


def test_refused_and_not_arrived():
    ctl = FakeController()
    ctl.refuse_on = {0}
    ctl.short_on = {1}
    r = _robot(ctl)
    with pytest.raises(RobotFault) as ei:
        r.move_joints(Q1, speed=V, accel=A)
    assert ei.value.kind == "refused"
    r.arm()
    with pytest.raises(RobotFault) as ei:
        r.move_joints(Q1, speed=V, accel=A)
    assert ei.value.kind == "not_arrived" and "0.0100 rad" in str(ei.value)


@pytest.mark.parametrize("attempts", [0, 2])
def test_lost_connection_bounded(attempts):
    ctl = FakeController()
    ctl.drop_on = {0}
    ctl.reconnect_failures = 100
    r = _robot(ctl, attempts=attempts)
    with pytest.raises(RobotFault) as ei:
        r.move_joints(Q1, speed=V, accel=A)
    assert ei.value.kind == "connection_lost"
    assert HOST in str(ei.value) and "resume" in str(ei.value)
    reconnects = [c for c in ctl.calls if c[1] == "reconnect"]
    assert len(reconnects) == attempts
    assert len(r.slept) == attempts
    assert len(ctl.motion_calls()) == 1


def test_reads_never_return_stale_values_after_a_drop():
    ctl = FakeController()
    r = _robot(ctl, attempts=1)
    ctl.drop_link()
    ctl.reconnect_failures = 5
    with pytest.raises(RobotFault) as ei:
        r.joints()
    assert ei.value.kind == "connection_lost"
    st = r.state()  # never raises
    assert not st.ok and "connection" in st.message
    ctl.reconnect_failures = 0
    np.testing.assert_allclose(r.joints(), HOME)  # reconnects on the next read


def test_freedrive():
    ctl = FakeController()
    r = _robot(ctl)
    r.freedrive(True)
    assert ctl.teach and ("control", "teachMode", ()) in ctl.calls
    with pytest.raises(RobotFault) as ei:
        r.move_joints(Q1, speed=V, accel=A)
    assert ei.value.kind == "freedrive"
    ctl.q = list(Q2)  # pushed by hand
    np.testing.assert_allclose(r.joints(), Q2)
    r.freedrive(False)
    assert not ctl.teach
    r.arm()
    r.move_joints(Q1, speed=V, accel=A)
    assert len(ctl.motion_calls()) == 1


def test_connect_failures_are_explained():
    with pytest.raises(RobotFault) as ei:
        _robot(FakeController(reachable=False))
    assert ei.value.kind == "connection_lost" and HOST in str(ei.value) and "IP" in str(ei.value)
    local = FakeController(remote=False)
    with pytest.raises(RobotFault) as ei:
        _robot(local)
    assert ei.value.kind == "not_remote"
    assert ("receive", "disconnect", ()) in local.calls  # nothing left open
    # Without the dashboard, ur_rtde's own refusal is mapped the same way.
    with pytest.raises(RobotFault) as ei:
        _robot(FakeController(remote=False), dashboard=False)
    assert ei.value.kind == "not_remote" and "Remote Control" in str(ei.value)


def test_make_robot_ur_no_fallback():
    cell = Cell(camera="sim", robot="ur_rtde", ur_rtde={"host": HOST})
    with pytest.raises(RobotFault) as ei:
        make_robot(cell, rtde=FakeController(reachable=False).rtde)
    assert ei.value.kind == "connection_lost" and HOST in str(ei.value)
    ctl = FakeController()
    r = make_robot(cell, rtde=ctl.rtde)
    assert isinstance(r, URRobot) and r.is_real and not r.armed
    r.stop()
    assert ("control", "stopJ", (2.0, False)) in ctl.calls
    r.close()
    assert ("control", "stopScript", ()) in ctl.calls


# ---------------------------------------------------------------------------- issue 31 item 8: connection loss


def _stops_after(ctl: FakeController, name: str) -> bool:
    """True when imgpipe sent stopJ after the last library event ``name``."""
    last = max(i for i, c in enumerate(ctl.calls) if c[0] == "library" and c[1] == name)
    return any(c[1] == "stopJ" for c in ctl.calls[last:])


def test_library_resend_after_a_drop_is_stopped_and_disarms():
    # rtde_control_interface.cpp, sendCommand: the failed send is caught, reconnect() runs and the
    # same command is sent again by the library itself; the receive interface stays disconnected
    # (rtde_receive_interface.cpp, receiveCallback: disconnects and stops, no reconnect).
    ctl = FakeController()
    ctl.drop_on = {0}
    r = _robot(ctl)
    with pytest.raises(RobotFault) as ei:
        r.move_joints(Q1, speed=V, accel=A)
    assert ei.value.kind == "connection_lost" and "confirm again" in str(ei.value)
    assert ctl.library("auto-resend") and _stops_after(ctl, "auto-resend")
    assert len(ctl.motion_calls()) == 1 and not r.armed
    # The link is back, but moving again needs a fresh confirmation.
    with pytest.raises(RobotFault) as ei:
        r.move_joints(Q1, speed=V, accel=A)
    assert ei.value.kind == "connection_lost" and "fresh confirmation" in str(ei.value)
    assert len(ctl.motion_calls()) == 1
    r.arm()
    r.move_joints(Q1, speed=V, accel=A)
    np.testing.assert_allclose(ctl.q, Q1)


def test_failed_library_reconnect_is_never_followed_by_a_resend():
    # rtde_control_interface.cpp, sendCommand: when its own reconnect() throws, the exception reaches Python.
    ctl = FakeController()
    ctl.drop_on = {0}
    ctl.reconnect_failures = 1  # the library's attempt fails, imgpipe's first one works
    r = _robot(ctl, attempts=3)
    with pytest.raises(RobotFault) as ei:
        r.move_joints(Q1, speed=V, accel=A)
    assert ei.value.kind == "connection_lost" and "did not re-send" in str(ei.value)
    assert len(ctl.motion_calls()) == 1  # imgpipe never sent the move again
    np.testing.assert_allclose(ctl.q, HOME)
    assert r.reconnects == 1 and r.slept == [0.5] and not r.armed
    assert r.state().ok  # connected again, only disarmed


def test_drop_mid_move_stops_the_arm_and_disarms():
    # rtde_control_interface.cpp, receiveCallback: the control interface reconnects in the background
    # and re-uploads its script (the move in flight stops); the receive link stays down.
    ctl = FakeController()
    ctl.drop_during = {0}
    r = _robot(ctl)
    with pytest.raises(RobotFault) as ei:
        r.move_joints(Q1, speed=V, accel=A)
    assert ei.value.kind == "connection_lost"
    assert _stops_after(ctl, "auto-reconnect") and not r.armed
    assert ("receive", "reconnect", ()) in ctl.calls  # imgpipe brought the receive link back
    assert len(ctl.motion_calls()) == 1


def test_a_read_after_a_drop_reconnects_but_motion_needs_a_new_confirmation():
    # rtde_receive_interface.cpp, receiveCallback: after a drop it disconnects and stops (reads keep the
    # last values) until reconnect(); imgpipe's policy: any loss disarms.
    ctl = FakeController()
    r = _robot(ctl)
    ctl.drop_link()
    np.testing.assert_allclose(r.joints(), HOME)  # reads go on after the reconnect
    assert not r.armed
    with pytest.raises(RobotFault) as ei:
        r.move_joints(Q1, speed=V, accel=A)
    assert ei.value.kind == "connection_lost" and "--yes" in str(ei.value)
    assert ctl.motion_calls() == []


def test_a_drop_found_by_the_reads_before_a_move_keeps_the_move_unsent():
    # rtde_receive_interface.cpp, isConnected: False after a drop until reconnect() (imgpipe reconnects).
    ctl = FakeController()
    r = _robot(ctl)
    ctl.drop_link()  # found by the joint reads that precede the command
    with pytest.raises(RobotFault) as ei:
        r.move_joints(Q1, speed=V, accel=A)
    assert ei.value.kind == "connection_lost" and "fresh confirmation" in str(ei.value)
    assert ctl.motion_calls() == [] and r.reconnects == 1


def test_a_stale_finished_right_after_the_command_is_not_taken_for_the_end():
    # rtde_control.script, process_cmd / move_thread: an async move's thread writes "started" to the
    # progress register only once it runs; the first read may still hold the last operation's end.
    ctl = FakeController()
    ctl.progress_lag = 3
    r = _robot(ctl)
    r.move_joints(Q1, speed=V, accel=A)
    np.testing.assert_allclose(ctl.q, Q1)
    ctl.short_on = {1}  # a move that really ends short is still reported as such
    with pytest.raises(RobotFault) as ei:
        r.move_joints(Q2, speed=V, accel=A)
    assert ei.value.kind == "not_arrived"


def test_ctrl_c_mid_move_sends_stopj():
    # rtde_control.script, stop_async_move / exec_stopl_stopj: stopJ kills the move thread of an async move.
    ctl = FakeController()
    ctl.stall_on = {0}  # the move is still running at every poll
    r = _robot(ctl)

    def ctrl_c(dt):
        raise KeyboardInterrupt

    r._poll = ctrl_c
    with pytest.raises(KeyboardInterrupt):
        r.move_joints(Q1, speed=V, accel=A)
    moves = [i for i, c in enumerate(ctl.calls) if c[1] == "moveJ"]
    assert any(c[1] == "stopJ" for c in ctl.calls[moves[-1]:]) and not r.armed
    assert ctl.pending is None  # the stand-in's move was killed


def test_stop_request_stops_the_arm_mid_move():
    # rtde_control.script, exec_stopl_stopj: stopJ kills the async move thread, then stopj(a).
    ctl = FakeController()
    ctl.stall_on = {0}
    r = _robot(ctl)
    r.stop_requested = lambda: "SIGTERM"  # the runner's stop deadline has passed
    with pytest.raises(KeyboardInterrupt) as ei:
        r.move_joints(Q1, speed=V, accel=A)
    assert "SIGTERM" in str(ei.value) and ("control", "stopJ", (2.0, False)) in ctl.calls


def test_a_move_that_never_ends_is_stopped_at_imgpipes_timeout():
    # rtde_control_interface.cpp, sendCommand: an asynchronous move returns once the script took it;
    # from then on only imgpipe's own timeout bounds it.
    ctl = FakeController()
    ctl.stall_on = {0}
    r = _robot(ctl)
    with pytest.raises(RobotFault) as ei:
        r.move_joints(Q1, speed=V, accel=A)
    assert ei.value.kind == "timeout" and "stopJ" in str(ei.value)
    assert ("control", "stopJ", (2.0, False)) in ctl.calls and not r.armed


def test_path_move_waiting_for_its_script_is_bounded():
    # rtde_control_interface.cpp, moveJ(path): stopScript, sendScript, then
    # `while (!isProgramRunning())` with no timeout.
    ctl = FakeController()
    r = _robot(ctl, clock_step=1.0)
    ctl.script_start = threading.Event()
    # Old code would wait here for ever: let the stand-in go on after a while so such a test fails, not hangs.
    release = threading.Timer(20.0, ctl.script_start.set)
    release.start()
    try:
        with pytest.raises(RobotFault) as ei:
            r.move_path([Q1, Q2], speed=V, accel=A)
        assert ei.value.kind == "timeout" and "re-uploads the control script" in str(ei.value)
        with pytest.raises(RobotFault) as ei:  # the interface is still held by the waiting call
            r.joints()
        assert ei.value.kind == "timeout" and "start imgpipe again" in str(ei.value)
    finally:
        ctl.script_start.set()
        release.cancel()


# ---------------------------------------------------------------------------- issue 31 item 9: safety limits


def test_caps_are_an_inspection_cells_and_raised_only_deliberately():
    # ur_rtde checks only the hardware range (rtde_control_interface.h: UR_JOINT_VELOCITY_MAX 3.14,
    # UR_TOOL_VELOCITY_MAX 3.0); the lower caps are imgpipe's ([motion] max_* in cell.toml).
    ctl = FakeController()
    r = _robot(ctl)
    # 2 rad/s and 0.5 m/s are within the hardware's 3.14 rad/s and 1 m/s, not within the cell's caps.
    for verb, target, v, key in (("move_joints", Q1, 2.0, "max_speed_rad_s"), ("move_tcp", ctl.tcp(), 0.5, "max_speed_m_s")):
        r.arm()
        with pytest.raises(RobotFault) as ei:
            getattr(r, verb)(target, speed=v, accel=0.5)
        assert ei.value.kind == "limits" and key in str(ei.value) and "cell.toml" in str(ei.value)
    assert ctl.motion_calls() == []
    fast = _robot(FakeController(), motion=MotionOptions(max_speed_rad_s=2.0))
    fast.move_joints(Q1, speed=2.0, accel=A)
    np.testing.assert_allclose(fast.joints(), Q1)


def test_cell_toml_speed_above_its_cap_is_one_clear_line(tmp_path):
    p = tmp_path / "cell.toml"
    p.write_text('camera = "sim"\nrobot = "sim"\n\n[motion]\nspeed_rad_s = 2.0\n')
    with pytest.raises(ConfigError) as ei:
        load_cell(p)
    msg = str(ei.value)
    assert "speed_rad_s" in msg and "max_speed_rad_s" in msg and "cell.toml" in msg and "\n" not in msg.strip()
    p.write_text('camera = "sim"\nrobot = "sim"\n\n[motion]\nspeed_rad_s = 2.0\nmax_speed_rad_s = 2.5\n')
    assert load_cell(p).motion.speed_rad_s == 2.0


def test_a_single_move_turning_a_joint_more_than_pi_is_refused():
    # imgpipe's limit: ur_rtde and the controller accept any target within +-2 pi per joint.
    ctl = FakeController()
    r = _robot(ctl)
    degrees = list(HOME)
    degrees[5] = 5.0  # meant as 5 deg, would turn the wrist by 5 rad
    with pytest.raises(RobotFault) as ei:
        r.move_joints(degrees, speed=V, accel=A)
    assert ei.value.kind == "limits" and "joint 6" in str(ei.value) and "degrees" in str(ei.value)
    flip = list(Q1)
    flip[5] = Q1[5] - 4.0  # a wrist flip between two waypoints of a path
    r.arm()
    with pytest.raises(RobotFault) as ei:
        r.move_path([Q1, flip], speed=V, accel=A)
    assert ei.value.kind == "limits" and "waypoint 2" in str(ei.value)
    assert ctl.motion_calls() == []


def test_library_value_error_is_a_limits_fault():
    # rtde_control_interface.cpp, PathEntry::toScriptCode -> verifyValueIsWithin(blend, UR_BLEND_MIN,
    # UR_BLEND_MAX) throws std::range_error; pybind11 turns it into ValueError.
    ctl = FakeController()
    r = _robot(ctl)
    with pytest.raises(RobotFault) as ei:
        r.move_path([Q1, Q2], speed=V, accel=A, blend=3.0)
    assert ei.value.kind == "limits" and "not within" in str(ei.value) and "[motion]" in str(ei.value)
    assert not r.armed


def test_rearm_after_an_unlocked_protective_stop_reuploads_the_script():
    # rtde_control_interface.cpp, sendCommand: with the script stopped (runtime state STOPPED) every
    # command returns False; reuploadScript() sends the script again.
    tool = [0.0, 0.05, 0.12, 0.0, 0.0, 0.0]
    ctl = FakeController()
    ctl.protective_stop_on = {0}
    r = _robot(ctl, tool=tool)
    with pytest.raises(RobotFault) as ei:
        r.move_joints(Q1, speed=V, accel=A)
    assert ei.value.kind == "protective_stop"
    ctl.unlock()
    assert not ctl.program_running
    r.arm()  # the operator confirmed again
    assert ("control", "reuploadScript", ()) in ctl.calls
    np.testing.assert_allclose(ctl.tcp_offset, tool)  # the camera TCP is set again on the new script
    r.move_joints(Q1, speed=V, accel=A)
    np.testing.assert_allclose(ctl.q, Q1)


def test_connect_says_first_that_running_programs_are_stopped():
    # rtde_control_interface.cpp, constructor: a running program is stopped (stopScript, dashboard stop).
    ctl = FakeController()
    ctl.user_program = True
    r = _robot(ctl, arm=False)
    notice = next(i for i, c in enumerate(ctl.calls) if c[0] == "notice")
    ctor = ctl.calls.index(("control", "__init__", (HOST, 500.0)))
    assert notice < ctor and "stops any program" in ctl.calls[notice][1]
    assert ctl.library("stop running program") and r.notices


# ---------------------------------------------------------------------------- issue 31 item 7: TCP after uploads


def test_tcp_is_set_again_after_a_reconnect():
    # rtde_control_interface.cpp, reconnect(): sendScript; rtde_control.script sets the TCP only in
    # its set_tcp command (cmd 29), so a new program starts with the pendant's TCP.
    tool = [0.0, 0.05, 0.12, 0.0, 0.0, 0.0]
    ctl = FakeController(pendant_tcp=[0.0, 0.0, 0.2, 0.0, 0.0, 0.0])
    r = _robot(ctl, tool=tool)
    ctl.drop_link()
    r.joints()  # reconnects
    assert ctl.uploads == 2
    np.testing.assert_allclose(ctl.tcp_offset, tool)
    last_set = max(i for i, c in enumerate(ctl.calls) if c[1] == "setTcp")
    assert ("control", "getTCPOffset", ()) in ctl.calls[last_set:]  # verified after setting
    np.testing.assert_allclose(r.tcp_pose(), K.matrix_to_pose(K.fk(ctl.q, tool=tool)), atol=1e-12)


def test_tcp_is_set_again_after_a_path_move():
    # rtde_control_interface.cpp, moveJ(path): stopScript, setScriptInjection, sendScript.
    tool = [0.0, 0.05, 0.12, 0.0, 0.0, 0.0]
    ctl = FakeController(pendant_tcp=[0.0, 0.0, 0.2, 0.0, 0.0, 0.0])
    r = _robot(ctl, tool=tool)
    r.move_path([Q1, Q2], speed=V, accel=A, blend=0.02)
    assert ctl.library("upload")[-1][2] == ("moveJ(path)",)
    np.testing.assert_allclose(ctl.tcp_offset, tool)
    target = K.matrix_to_pose(K.fk(Q1, tool=tool))
    r.move_tcp(target, speed=0.1, accel=0.5)  # would be off by the camera offset in the pendant's frame
    np.testing.assert_allclose(r.joints(), Q1, atol=1e-9)


def test_a_tcp_the_controller_does_not_hold_is_a_fault():
    # rtde_control_interface.cpp, getTCPOffset (rtde_control.script cmd 40: get_tcp_offset()) reads
    # the active TCP back; imgpipe compares it with the one it set.
    tool = [0.0, 0.05, 0.12, 0.0, 0.0, 0.0]
    ctl = FakeController()
    ctl.rtde.RTDEControlInterface = _ignores_set_tcp(ctl)
    with pytest.raises(RobotFault) as ei:
        _robot(ctl, tool=tool)
    assert ei.value.kind == "tcp" and "tcp_offset" in str(ei.value)


def _ignores_set_tcp(ctl: FakeController):
    from ur_rtde_standin import RTDEControlInterface

    class Ignoring(RTDEControlInterface):
        def setTcp(self, tcp_offset):  # noqa: N802 - accepted, not applied
            return True

    return lambda *a, **k: Ignoring(ctl, *a, **k)


# ---------------------------------------------------------------------------- issue 31 item 6: dashboard, PolyScope


def test_below_polyscope_5_6_remote_control_is_unknown_not_false():
    # dashboard_client.cpp, isInRemoteControl: below 5.6 it returns False with a warning, whatever the
    # pendant says; rtde_control_interface.cpp, constructor: asks only from 5.6 on.
    ctl = FakeController(polyscope="5.5.1.108318")
    r = _robot(ctl)
    assert r.polyscope == (5, 5, 1, 108318)
    st = r.state()
    assert st.ok and st.remote_control is None
    assert r.status()["remote_control"] == "unknown" and "unknown" in r.describe()
    r.move_joints(Q1, speed=V, accel=A)
    np.testing.assert_allclose(ctl.q, Q1)
    # From 5.6 on the answer counts.
    ctl2 = FakeController(polyscope="5.6.0.10000")
    r2 = _robot(ctl2)
    ctl2.remote = False
    with pytest.raises(RobotFault) as ei:
        r2.check()
    assert ei.value.kind == "not_remote"


def test_dashboard_is_reconnected_with_the_link():
    # dashboard_client.cpp: after a drop send() throws on the broken socket; nothing reconnects it.
    ctl = FakeController()
    r = _robot(ctl)
    ctl.drop_link()
    r.joints()
    connects = [c for c in ctl.calls if c == ("dashboard", "connect", ())]
    assert len(connects) == 2
    r.arm()
    r.check()  # asks the new dashboard connection
    assert ctl.calls[-1] == ("dashboard", "isInRemoteControl", ())


def test_dashboard_failure_reads_as_dashboard_link_lost():
    # dashboard_client.cpp, send / async_readline: a dead socket throws boost::system::system_error.
    ctl = FakeController()
    r = _robot(ctl)
    ctl.dashboard_up = False  # port 29999 stops answering, RTDE still up
    with pytest.raises(RobotFault) as ei:
        r.check()
    assert ei.value.kind == "connection_lost" and "dashboard link lost" in str(ei.value)
    assert not r.armed


# ---------------------------------------------------------------------------- the capture runner's arming hook


def _engine_on_standin(tmp_path, ctl: FakeController, **options):
    from simcell import flat_ws

    from imgpipe.camera.sim import SimCamera
    from imgpipe.capture import engine as cap
    from imgpipe.capture.shots import ShotService
    from imgpipe.config import load_workspace_cell

    ws = flat_ws(tmp_path, [1, 2])
    cell = load_workspace_cell(ws)
    plan = cap.plan_capture(ws, 1, cell=cell, run="t")
    ctl.q = list(plan.steps[0].waypoint)  # start at the first waypoint: no long first move
    cam = SimCamera(cell.sim_camera)
    cam.open()
    r = _robot(ctl, arm=False)
    e = cap.CaptureEngine(plan, robot=r, shooter=ShotService(cam), options=cap.RunOptions(yes=True, render_view=False, **options))
    return e, r


def test_runner_disarms_the_arm_when_the_run_ends(tmp_path):
    # imgpipe's policy (capture/engine.py): a confirmation covers one run.
    ctl = FakeController()
    e, r = _engine_on_standin(tmp_path, ctl)
    res = e.run()
    assert res.ok and len(ctl.motion_calls()) == 2
    assert not r.armed and r.stop_requested is None  # a later move needs the next run's confirmation


def test_runner_stop_deadline_stops_the_arm_mid_move(tmp_path):
    # rtde_control.script, exec_stopl_stopj: stopJ ends the async move; the deadline is the engine's.
    from imgpipe.capture.events import Moving

    ctl = FakeController()
    ctl.stall_on = {1}  # the second move is still under way when the deadline passes
    e, r = _engine_on_standin(tmp_path, ctl, stop_grace_s=0.0)
    e.subscribe(lambda ev: e.request_stop("SIGTERM") if isinstance(ev, Moving) and ev.region == 2 else None)
    res = e.run()
    assert res.fault["kind"] == "interrupted" and "mid-move" in res.fault["message"]
    last_move = max(i for i, c in enumerate(ctl.calls) if c[1] == "moveJ")
    assert any(c[1] == "stopJ" for c in ctl.calls[last_move:])


@pytest.mark.hardware
def test_real_robot_reads_only():
    """Connects to IMGPIPE_UR_HOST and reads state; never moves the arm."""
    host = os.environ.get("IMGPIPE_UR_HOST")
    if not host:
        pytest.skip("set IMGPIPE_UR_HOST=<robot IP> to run against a real UR")
    r = URRobot(URRtdeOptions(host=host))
    try:
        r.connect()
    except RobotFault as e:
        pytest.skip(f"no robot reachable at {host}: {e}")
    try:
        q = r.joints()
        tcp = r.tcp_pose()
        offset = r._c.getTCPOffset()
        assert q.shape == (6,) and np.all(np.abs(q) <= 2 * np.pi)
        # Nominal DH vs the controller's calibrated kinematics: a few mm at most.
        T = K.fk(q, tool=offset)
        assert np.linalg.norm(T[:3, 3] - tcp[:3]) < 0.005
        print(r.describe(), r.state())
    finally:
        r.close()


@pytest.mark.hardware
def test_real_robot_link_drop_disarms_and_sets_the_tcp_again():
    """Drops imgpipe's RTDE links to IMGPIPE_UR_HOST from this PC's side, then reads: imgpipe reconnects
    receive, control (which re-uploads ur_rtde's script) and dashboard, sets and verifies the TCP, and
    motion stays disarmed. Never moves the arm: it is never armed, and the one move tried is refused
    before anything is sent."""
    host = os.environ.get("IMGPIPE_UR_HOST")
    if not host:
        pytest.skip("set IMGPIPE_UR_HOST=<robot IP> to run against a real UR")
    r = URRobot(URRtdeOptions(host=host, reconnect_backoff_s=1.0))
    try:
        r.connect()
    except RobotFault as e:
        pytest.skip(f"no robot reachable at {host}: {e}")
    try:
        tcp_before = np.asarray(r._c.getTCPOffset())
        r._r.disconnect()
        r._c.disconnect()
        q = r.joints()  # reconnects everything
        assert r.reconnects == 1 and not r.armed
        np.testing.assert_allclose(r._c.getTCPOffset(), tcp_before, atol=1e-6)
        with pytest.raises(RobotFault) as ei:
            r.move_joints(q, speed=0.05, accel=0.1)
        assert ei.value.kind == "connection_lost" and "fresh confirmation" in str(ei.value)
        print(r.describe(), r.state())
    finally:
        r.close()
