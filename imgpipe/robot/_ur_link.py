"""The link to a UR e-Series controller through ur_rtde: connect (also read-only), the dashboard,
the safety state, the camera TCP, and the bounded reconnect that never re-sends a move.

The base of :class:`imgpipe.robot.ur.URRobot`; the safety design is described there.
"""

from __future__ import annotations

import re
import sys
import threading
import time
from typing import Any, Callable, Optional, Sequence

import numpy as np

from imgpipe.config import MotionOptions, URRtdeOptions
from imgpipe.extras import missing_extra
import imgpipe.robot.kinematics as kinematics
from imgpipe.robot.base import RobotFault

__all__ = ["URLink", "SAFETY_MODES", "ROBOT_MODES", "parse_polyscope_version"]

#: UR safety modes (RTDE ``safety_mode``).
SAFETY_MODES = {
    1: "NORMAL",
    2: "REDUCED",
    3: "PROTECTIVE_STOP",
    4: "RECOVERY",
    5: "SAFEGUARD_STOP",
    6: "SYSTEM_EMERGENCY_STOP",
    7: "ROBOT_EMERGENCY_STOP",
    8: "VIOLATION",
    9: "FAULT",
    10: "VALIDATE_JOINT_ID",
    11: "UNDEFINED_SAFETY_MODE",
    12: "AUTOMATIC_MODE_SAFEGUARD_STOP",
    13: "SYSTEM_THREE_POSITION_ENABLING_STOP",
}
#: UR robot modes (RTDE ``robot_mode``).
ROBOT_MODES = {
    -1: "NO_CONTROLLER",
    0: "DISCONNECTED",
    1: "CONFIRM_SAFETY",
    2: "BOOTING",
    3: "POWER_OFF",
    4: "POWER_ON",
    5: "IDLE",
    6: "BACKDRIVE",
    7: "RUNNING",
    8: "UPDATING_FIRMWARE",
}


class _RealRtde:
    """The three ur_rtde classes, imported on first use."""

    @property
    def RTDEControlInterface(self) -> Any:  # noqa: N802 (ur_rtde's names)
        try:
            import rtde_control
        except ImportError as e:  # the 'robot' extra is not installed
            raise missing_extra("robot", e, what="the ur_rtde robot backend") from None

        return rtde_control.RTDEControlInterface

    @property
    def RTDEReceiveInterface(self) -> Any:  # noqa: N802
        try:
            import rtde_receive
        except ImportError as e:  # the 'robot' extra is not installed
            raise missing_extra("robot", e, what="the ur_rtde robot backend") from None

        return rtde_receive.RTDEReceiveInterface

    @property
    def DashboardClient(self) -> Any:  # noqa: N802
        try:
            import dashboard_client
        except ImportError as e:  # the 'robot' extra is not installed
            raise missing_extra("robot", e, what="the ur_rtde robot backend") from None

        return dashboard_client.DashboardClient


_ROBOT_RUNNING = 7
#: Remote control can be asked of the dashboard from PolyScope 5.6 on (ur_rtde
#: dashboard_client.cpp, isInRemoteControl: below it returns False with a warning).
_REMOTE_QUERY_SINCE = (5, 6)
#: Pause between polls of a move in flight, s.
_POLL_S = 0.01
#: The path form of moveJ stops, re-injects and re-uploads the control script first, s.
_UPLOAD_S = 10.0
#: Deceleration of imgpipe's own stopJ, rad/s^2 (ur_rtde's default).
_STOP_DECEL_RAD_S2 = 2.0
#: The TCP read back must match the one set to this, m and rad (registers are doubles).
_TCP_TOL = 1e-6


def parse_polyscope_version(text: str) -> Optional[tuple[int, ...]]:
    """``"5.11.1.108318"`` (what ``DashboardClient.polyscopeVersion()`` returns) -> (5, 11, 1, 108318); None if unreadable."""
    m = re.search(r"(\d+)\.(\d+)(?:\.(\d+))?(?:\.(\d+))?", str(text))
    if not m:
        return None
    return tuple(int(g) for g in m.groups() if g is not None)


def _stderr(message: str) -> None:
    print(message, file=sys.stderr, flush=True)


class URLink:
    """The link to a UR controller: the three ur_rtde interfaces, reconnects, the safety state, the TCP.

    The base of :class:`imgpipe.robot.ur.URRobot` (motion and the Robot protocol there).

    Parameters
    ----------
    options : URRtdeOptions (host, frequency_hz, reconnect_attempts, reconnect_backoff_s, dashboard).
    motion : MotionOptions; ``joint_tol_rad`` is the arrival tolerance, ``max_*`` the hard caps
        (rad/s, rad/s^2, m/s, m/s^2) and ``max_joint_step_rad`` the largest joint change of one move (rad).
    tool : camera TCP in the tool0 frame (UR pose, m and rad, or 4x4); set on the controller at
        connect (``setTcp``) and again after every script upload. None: keep the pendant's TCP.
    rtde : object with ``RTDEControlInterface``, ``RTDEReceiveInterface``,
        ``DashboardClient`` (ur_rtde's, or a stand-in).
    sleep : pause function used between reconnect attempts (s).
    clock : monotonic time, s (move timeouts).
    poll : pause function between polls of a move in flight (s).
    notify : where notices go before something the operator should know happens (stderr).
    """

    def __init__(
        self,
        options: URRtdeOptions,
        *,
        motion: MotionOptions = MotionOptions(),
        tool: Optional[Sequence[float] | np.ndarray] = None,
        rtde: Any = None,
        sleep: Callable[[float], None] = time.sleep,
        clock: Callable[[], float] = time.monotonic,
        poll: Callable[[float], None] = time.sleep,
        notify: Callable[[str], None] = _stderr,
    ):
        if not options.host:
            raise RobotFault("connection_lost", "ur_rtde: no robot host; set [ur_rtde] host = '<robot IP>' in cell.toml")
        self.options = options
        self.motion = motion
        self.host = options.host
        self._tool_pose = None if tool is None else kinematics.matrix_to_pose(kinematics.as_matrix(tool))
        self._tool = kinematics.as_matrix(tool)
        self._rtde = rtde if rtde is not None else _RealRtde()
        self._sleep = sleep
        self._clock = clock
        self._poll = poll
        self._notify = notify
        self._c: Any = None
        self._r: Any = None
        self._d: Any = None
        self._armed = False
        self._freedrive = False
        self._q_cmd: Optional[np.ndarray] = None
        #: The TCP the controller must have (m, rad): the camera's, or the pendant's read at connect.
        self._tcp_expected: Optional[np.ndarray] = None
        #: PolyScope version from the dashboard, e.g. (5, 11, 1, 108318); None: unknown.
        self.polyscope: Optional[tuple[int, ...]] = None
        #: Why motion was disarmed by something other than a fault the operator saw (a link loss).
        self._disarmed_by: Optional[str] = None
        #: A library call that never returned (its thread still waits): the interface is unusable.
        self._wedged: Optional[str] = None
        #: Asked between polls of a move in flight; a returned reason stops the arm now (the runner's deadline).
        self.stop_requested: Optional[Callable[[], Optional[str]]] = None
        #: Reconnects that succeeded during this session (for the run journal).
        self.reconnects = 0

    def connect(self) -> None:
        """Open RTDE receive, dashboard (optional) and control; never moves the arm.

        ur_rtde's RTDEControlInterface constructor stops any program running on the
        controller (and the dashboard's ``stop``) before it uploads its control script;
        a notice says so first.
        """
        if self._c is not None and self._r is not None:
            return
        try:
            self._open()
        except BaseException:
            self.close()
            raise

    def _open(self) -> None:
        host, freq = self.host, self.options.frequency_hz
        try:
            self._r = self._rtde.RTDEReceiveInterface(host, freq)
        except RuntimeError as e:
            raise RobotFault("connection_lost", _unreachable(host, e)) from None
        if self.options.dashboard:
            self._d = self._open_dashboard()
            if self._d is not None and self._remote_known() and not self._dash("is in remote control", "isInRemoteControl"):
                raise RobotFault("not_remote", _NOT_REMOTE_MSG)
        # rtde_control_interface.cpp, constructor: a running program is stopped (stopScript, dashboard stop).
        self._notify(
            f"ur_rtde: connecting the RTDE control interface to {host} stops any program running on the robot "
            "and uploads ur_rtde's control script (the arm does not move)"
        )
        try:
            self._c = self._rtde.RTDEControlInterface(host, freq)
        except RuntimeError as e:
            if "remote control" in str(e).lower():
                raise RobotFault("not_remote", _NOT_REMOTE_MSG) from None
            raise RobotFault("connection_lost", _unreachable(host, e)) from None
        if self._tool_pose is None:
            # Keep the pendant's TCP, and use it for nominal_tcp() so nominal and actual poses agree.
            self._tcp_expected = self._call("getTCPOffset", lambda: np.asarray(self._c.getTCPOffset(), dtype=float))
            self._tool = kinematics.as_matrix(self._tcp_expected)
        else:
            self._tcp_expected = np.asarray(self._tool_pose, dtype=float)
        self._apply_tcp("connect")

    def connect_readonly(self) -> None:
        """Open the RTDE receive interface and the dashboard only, never the control interface.

        For checks that must leave the robot as it is (``imgpipe doctor``): the control
        interface's constructor stops any running program and uploads ur_rtde's script.
        Without it every motion verb, :meth:`arm`, :meth:`check` and :meth:`status` refuse
        ("not connected"); read with :meth:`inspect`. ``close()`` ends it.
        """
        if self._r is not None:
            return
        try:
            self._r = self._rtde.RTDEReceiveInterface(self.host, self.options.frequency_hz)
        except RuntimeError as e:
            raise RobotFault("connection_lost", _unreachable(self.host, e)) from None
        if self.options.dashboard:
            self._d = self._open_dashboard()

    def _open_dashboard(self) -> Any:
        """A connected DashboardClient, or None (port 29999 blocked); reads the PolyScope version."""
        try:
            d = self._rtde.DashboardClient(self.host)
            d.connect()
            # dashboard_client.cpp, connect: a failed connect returns without raising; only isConnected() tells.
            if not d.isConnected():
                return None
            self.polyscope = parse_polyscope_version(d.polyscopeVersion())
        except RuntimeError:
            return None
        return d

    def _remote_known(self) -> bool:
        """True when the dashboard can answer 'is in remote control' (PolyScope >= 5.6)."""
        return self._d is not None and self.polyscope is not None and self.polyscope[:2] >= _REMOTE_QUERY_SINCE

    def close(self) -> None:
        """Stop the control script and disconnect; safe to call twice or after a failed connect."""
        self._armed = False
        for obj, fns in ((self._c, ("stopScript", "disconnect")), (self._r, ("disconnect",)), (self._d, ("disconnect",))):
            if obj is None:
                continue
            for fn in fns:
                if self._wedged and obj is self._c and fn == "stopScript":
                    continue  # another thread still waits inside this interface
                try:
                    getattr(obj, fn)()
                except RuntimeError:
                    pass
        self._c = self._r = self._d = None

    def __enter__(self) -> "URRobot":
        self.connect()
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def _diagnose(self, *, dashboard: bool = True) -> Optional[tuple[str, str]]:
        r = self._r
        safety = int(r.getSafetyMode())
        sname = SAFETY_MODES.get(safety, str(safety))
        if r.isEmergencyStopped() or safety in (6, 7):
            return "emergency_stop", _EMERGENCY_MSG
        if r.isProtectiveStopped() or safety == 3:
            return "protective_stop", _PROTECTIVE_MSG
        if safety in (5, 12, 13):
            return "safeguard_stop", (
                f"safeguard stop ({sname}): a safety input (door, light curtain, enabling device) stopped the robot; "
                "clear and reset it, then resume the run"
            )
        if safety in (8, 9, 4):
            return "safety_fault", (
                f"safety system in {sname}: read the pendant's log, fix the cause, restart safety / "
                "confirm on the pendant, then resume the run"
            )
        mode = int(r.getRobotMode())
        if mode != _ROBOT_RUNNING and not (mode == 6 and self._freedrive):
            return "power_off", (
                f"the arm is not running (robot mode {ROBOT_MODES.get(mode, mode)}): power it on and release "
                "the brakes on the pendant, then resume the run"
            )
        if dashboard and self._remote_known() and not self._dash("is in remote control", "isInRemoteControl"):
            return "not_remote", _NOT_REMOTE_MSG
        if self._c is not None and not self._c.isProgramRunning():
            return "not_remote", (
                "the RTDE control script is no longer running on the robot (a protective stop, the pendant's Stop, or "
                "leaving remote control ends it): make sure the pendant is in Remote Control, then resume the run; "
                "after your confirmation imgpipe re-uploads the script (reuploadScript)"
            )
        return None

    def _script_restartable(self) -> bool:
        """The only problem is the stopped control script, and remote control is not known to be off."""
        try:
            if self._c.isProgramRunning():
                return False
            if self._remote_known() and not self._dash("is in remote control", "isInRemoteControl"):
                return False
        except (RobotFault, RuntimeError):
            return False
        return True

    def _reupload(self) -> None:
        """Restart ur_rtde's control script (after an unlocked stop), then set and verify the TCP."""
        self._notify(f"ur_rtde: re-uploading the RTDE control script to {self.host} (reuploadScript; the arm does not move)")
        if not self._call("reuploadScript", lambda: self._c.reuploadScript()):
            raise self._fault("refused", "ur_rtde: the controller refused the control script (reuploadScript); check the pendant's log")
        deadline = self._clock() + _UPLOAD_S
        while not self._call("isProgramRunning", lambda: bool(self._c.isProgramRunning())):
            if self._clock() > deadline:
                raise self._fault("not_remote", (
                    f"ur_rtde: the re-uploaded control script did not start within {_UPLOAD_S:g} s; "
                    "check the pendant (Remote Control, popups), then resume the run"
                ))
            self._poll(_POLL_S)
        self._apply_tcp("reuploadScript")

    def _apply_tcp(self, after: str) -> None:
        """Set the expected TCP (if imgpipe owns it) and read it back; a mismatch faults as 'tcp'.

        URScript's set_tcp holds for the running program only; ur_rtde's script sets it
        nowhere but in its set_tcp command, so each upload starts with the pendant's TCP.
        """
        if self._tcp_expected is None:
            return
        if self._tool_pose is not None:
            want = [float(v) for v in self._tcp_expected]
            if not self._call("setTcp", lambda: self._c.setTcp(want)):
                raise self._fault("refused", f"ur_rtde: the controller refused the camera TCP offset (setTcp) after {after}")
        got = self._call("getTCPOffset", lambda: np.asarray(self._c.getTCPOffset(), dtype=float))
        if got.shape != (6,) or not np.allclose(got, self._tcp_expected, atol=_TCP_TOL):
            raise self._fault("tcp", (
                f"ur_rtde: after {after} the controller's TCP is {np.round(got, 4).tolist()}, not "
                f"{np.round(self._tcp_expected, 4).tolist()} (m, rad); poses would be in the wrong frame. "
                "Check [motion] tcp_offset in cell.toml and the pendant's TCP, then resume the run"
            ))

    def stop(self) -> None:
        """Decelerate to rest (stopJ at 2 rad/s^2); safe to call at any time."""
        if self._c is None or self._wedged:
            return
        try:
            self._c.stopJ(_STOP_DECEL_RAD_S2, False)
        except RuntimeError:
            pass

    def _fault(self, kind: str, message: str) -> RobotFault:
        self._armed = False
        return RobotFault(kind, message)

    def _require_link(self) -> None:
        if self._c is None or self._r is None:
            raise RobotFault("connection_lost", f"ur_rtde: not connected to {self.host}; call connect() first")
        if self._wedged:
            raise self._fault("timeout", (
                f"ur_rtde: {self._wedged} never returned and still holds the control interface; "
                "stop the run, check the pendant, and start imgpipe again (it reconnects)"
            ))

    def _stop_now(self) -> None:
        """stopJ without raising: the arm must stop even when the reason is a fault."""
        self._armed = False
        self.stop()

    def _bounded(self, what: str, fn: Callable[[], Any], timeout: float) -> Any:
        """Run a library call that may block without a timeout of its own in a thread; stop and fault after ``timeout`` s."""
        box: dict[str, Any] = {}

        def run() -> None:
            try:
                box["value"] = fn()
            except BaseException as e:  # handed to the caller's thread
                box["error"] = e

        worker = threading.Thread(target=run, name=f"ur_rtde {what}", daemon=True)
        worker.start()
        deadline = self._clock() + timeout
        try:
            while worker.is_alive():
                if self._clock() > deadline:
                    self._stop_now()
                    self._wedged = what
                    raise self._fault("timeout", (
                        f"ur_rtde: {what} did not return within {timeout:.1f} s (it re-uploads the control script and "
                        "waits for it to run); imgpipe stopped the arm (stopJ). Check the pendant (Remote Control, popups, "
                        "protective stop), then start imgpipe again and resume the run"
                    ))
                worker.join(_POLL_S)
        except KeyboardInterrupt:
            self._stop_now()
            raise
        if "error" in box:
            raise box["error"]
        return box.get("value")

    def _link_up(self) -> bool:
        try:
            return bool(self._c.isConnected()) and bool(self._r.isConnected())
        except RuntimeError:
            return False

    def _dash(self, what: str, method: str) -> Any:
        """One dashboard call by name; a failure means its socket is gone (a drop breaks it for good): reconnect it once."""
        try:
            return getattr(self._d, method)()
        except RuntimeError as e:
            err = e
        d = self._open_dashboard()
        if d is not None:
            self._d = d
            try:
                return getattr(d, method)()
            except RuntimeError as e:
                err = e
        raise self._fault("connection_lost", (
            f"ur_rtde: dashboard link lost (port 29999 on {self.host}) during '{what}' ({err}). "
            "Check the network and that the robot is on, then resume the run"
        ))

    def _call(self, what: str, fn: Callable[[], Any], *, motion: bool = False) -> Any:
        """Run one ur_rtde call; on a lost link disarm, reconnect (bounded) and, for reads only, run it again.

        A motion is never re-sent after a loss: RobotFault("connection_lost"), and moving
        again needs a fresh confirmation. ur_rtde's ValueError (a value out of its range) is
        a 'limits' fault.
        """
        while True:
            err: Exception
            if not self._link_up():
                # ur_rtde's receive side keeps serving stale values after a drop: never trust them.
                err = RuntimeError("RTDE link down")
            else:
                try:
                    return fn()
                except RobotFault:
                    raise  # already explained (e.g. the dashboard link); a RuntimeError too, so first
                except ValueError as e:
                    # pybind11 maps ur_rtde's std::range_error / invalid_argument (verifyValueIsWithin) to ValueError.
                    raise self._fault("limits", (
                        f"ur_rtde: {what} rejected a value: {e} (speed, acceleration or blend outside ur_rtde's range); "
                        "check [motion] in cell.toml"
                    )) from None
                except RuntimeError as e:
                    err = e
                if self._link_up():
                    # Link fine: the controller itself failed the call (e.g. script stopped by a stop).
                    try:
                        f = self._diagnose()
                    except (RuntimeError, RobotFault):
                        f = None
                    raise self._fault(*(f or ("refused", f"ur_rtde: {what} failed: {err}; check the pendant's log")))
            self._lost(what, err, motion=motion)

    def _lost(self, what: str, err: Exception, *, motion: bool = True) -> None:
        """A lost link: disarm, reconnect everything (bounded); raise for a motion, return for a read."""
        was_armed = self._armed
        self._armed = False
        self._disarmed_by = f"the link to {self.host} was lost during {what} at {time.strftime('%H:%M:%S')} ({err})"
        attempts = 0
        while True:
            attempts += 1
            if attempts > self.options.reconnect_attempts:
                raise self._fault("connection_lost", (
                    f"ur_rtde: lost the connection to {self.host} during {what} ({err}) and "
                    f"{self.options.reconnect_attempts} reconnect attempt(s) failed. The run stops here; shots taken so far stay recorded. "
                    "Check the Ethernet cable and that the robot is on and in remote control, then resume the run "
                    "(you will be asked to confirm the motion again)"
                ))
            self._sleep(attempts * self.options.reconnect_backoff_s)
            if self._reconnect():
                break
        self.reconnects += 1
        if motion or was_armed:
            self._stop_now()  # first: ur_rtde may be running the move it re-sent by itself
        self._apply_tcp("the reconnect")  # ur_rtde's reconnect re-uploads its script: the pendant's TCP again
        if motion:
            raise self._fault("connection_lost", (
                f"ur_rtde: the link to {self.host} dropped during {what}; imgpipe reconnected, stopped the arm and did not "
                "re-send the move (ur_rtde may have re-sent it itself: check where the arm is). Motion is disarmed: resume "
                "the run and confirm again (the prompt, or --yes for that run)"
            ))

    def _reconnect(self) -> bool:
        """Reconnect receive, control and the dashboard; True when RTDE is up (the dashboard is optional)."""
        try:
            ok_r = self._r.isConnected() or self._r.reconnect()
            ok_c = self._c.isConnected() or self._c.reconnect()
            up = bool(ok_r) and bool(ok_c) and self._link_up()
        except RuntimeError:
            return False
        if up and self.options.dashboard:
            # A drop breaks the dashboard socket too, and ur_rtde never reconnects the caller's client.
            if self._d is not None:
                try:
                    self._d.disconnect()
                except RuntimeError:
                    pass
            self._d = self._open_dashboard()
        return up


def _unreachable(host: str, e: Exception) -> str:
    return (
        f"ur_rtde: cannot connect to the UR robot at {host} ({e}). Check that the robot is powered on and booted, "
        f"that {host} is its IP (pendant: Settings > System > Network), that this PC is on the same subnet "
        "(ping it), and that no other program holds the RTDE connection"
    )


_PROTECTIVE_MSG = (
    "protective stop: the robot stopped itself (collision, force or joint limit). Check the cell is clear, "
    "unlock the protective stop on the pendant, then resume the run"
)
_EMERGENCY_MSG = (
    "emergency stop: release the e-stop button, re-enable the arm on the pendant (power on, brakes released), "
    "then resume the run"
)
_NOT_REMOTE_MSG = (
    "the robot is not in remote control: on the pendant switch from Local to Remote Control "
    "(Settings > System > Remote Control must be enabled), then resume the run"
)
