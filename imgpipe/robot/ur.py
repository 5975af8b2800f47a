"""Real UR e-Series arm over RTDE (the ``ur-rtde`` package).

Safety design
-------------
- Nothing moves until :meth:`URRobot.arm` was called after the operator confirmed
  (the capture runner asks, or ``--yes`` was given for this run). Every motion verb
  checks it first and raises ``RobotFault("not_armed")`` without sending anything.
  Any fault disarms again: after a stop the operator confirms anew.
- Any connection loss disarms too. ur_rtde's ``sendCommand`` reconnects and re-sends
  a command by itself, and its control thread reconnects (re-uploading the control
  script) in the background; imgpipe never re-sends a move after a loss. It stops
  the arm (``stopJ``), reconnects receive, control and dashboard, sets the camera TCP
  again, and raises ``RobotFault("connection_lost")``: moving again needs a fresh
  confirmation. Reads (joints, pose) are read again after the reconnect.
- Moves are sent asynchronously and polled: between polls imgpipe reads the link,
  the safety state and its own timeout, and Ctrl-C (or the runner's stop deadline)
  sends ``stopJ`` mid-move. The path form of ``moveJ`` re-uploads the control script
  and waits for it without a timeout of its own, so it runs under imgpipe's.
- Before every motion the backend reads the safety and robot state: emergency stop,
  protective or safeguard stop, safety fault, arm not powered/running, control script
  not running, pendant not in remote control. Each maps to a :class:`RobotFault`
  whose message says what to do.
- Hard caps lower than the hardware's (``[motion] max_speed_rad_s`` etc., raised only
  deliberately in cell.toml), and no single move may turn a joint by more than
  ``[motion] max_joint_step_rad`` (pi): a wrist flip, or a waypoint written in degrees.
- :meth:`URRobot.connect_readonly` (``imgpipe doctor``) opens the receive interface and
  the dashboard only: the control interface, whose constructor stops a running program,
  is never constructed, and every motion verb refuses ("not connected").
- The camera TCP lives in the control script (URScript ``set_tcp``); every script
  upload (connect, reconnect, path move, re-arm) starts with the pendant's TCP, so
  imgpipe sets it again and reads it back (``getTCPOffset``) after each.

Fault kinds raised here: ``not_armed``, ``limits``, ``freedrive``, ``refused``,
``not_arrived``, ``timeout``, ``protective_stop``, ``safeguard_stop``,
``emergency_stop``, ``safety_fault``, ``power_off``, ``not_remote``,
``connection_lost``, ``tcp``.

The ur_rtde classes are injected (``rtde=``) so the logic is tested against
``tests/ur_rtde_standin.py`` without a robot.
"""

from __future__ import annotations

import math
import re
import sys
import threading
import time
from typing import Any, Callable, Optional, Sequence

import numpy as np

from imgpipe.config import MotionOptions, URRtdeOptions
from imgpipe.extras import missing_extra
import imgpipe.robot.kinematics as K
from imgpipe.robot.base import RobotFault, RobotState

__all__ = ["URRobot", "SAFETY_MODES", "ROBOT_MODES", "parse_polyscope_version"]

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
#: A move may take this much longer than its trapezoid estimate before imgpipe stops it: x factor + s.
_TIMEOUT_FACTOR = 2.0
_TIMEOUT_MARGIN_S = 5.0
#: Before a move was seen running, a "finished" progress counts only after this long (s) or at the target.
_START_GRACE_S = 0.5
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


class URRobot:
    """UR e-Series arm behind the :class:`imgpipe.robot.base.Robot` protocol.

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

    backend = "ur_rtde"
    is_real = True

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
        self._tool_pose = None if tool is None else K.matrix_to_pose(K.as_matrix(tool))
        self._tool = K.as_matrix(tool)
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

    # ------------------------------------------------------------------ connection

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
            self._tool = K.as_matrix(self._tcp_expected)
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

    def inspect(self) -> dict[str, Any]:
        """What the receive interface and the dashboard report, without the control interface (reads only).

        Keys: ``safety_mode``, ``robot_mode`` (names, see :data:`SAFETY_MODES`, :data:`ROBOT_MODES`),
        ``protective_stop``, ``emergency_stop`` (bool), ``runtime_state`` (RTDE: 1 stopped, 2 playing,
        4 paused, ...), ``q`` (actual joints, rad), ``tcp_pose`` (actual TCP [x, y, z, rx, ry, rz], m and
        rad, in the controller's active TCP), ``dashboard`` (bool: port 29999 answered), ``polyscope``
        (e.g. "5.11.1.108318", None unknown), ``remote_control`` (True/False; None when the dashboard
        cannot tell: below PolyScope 5.6 or no dashboard), ``program_state`` (the dashboard's reply, e.g.
        "STOPPED <unnamed>", None unknown), ``fault`` ((kind, message) of the first safety or robot-mode
        problem a move would stop on, else None).

        Raises RobotFault("connection_lost") when the receive link is down.
        """
        r = self._r
        if r is None:
            raise RobotFault("connection_lost", f"ur_rtde: not connected to {self.host}; call connect_readonly() first")
        try:
            if not r.isConnected():
                raise RuntimeError("RTDE receive link down")
            out: dict[str, Any] = {
                "safety_mode": SAFETY_MODES.get(int(r.getSafetyMode()), "UNKNOWN"),
                "robot_mode": ROBOT_MODES.get(int(r.getRobotMode()), "UNKNOWN"),
                "protective_stop": bool(r.isProtectiveStopped()),
                "emergency_stop": bool(r.isEmergencyStopped()),
                "runtime_state": int(r.getRuntimeState()),
                "q": [float(v) for v in r.getActualQ()],
                "tcp_pose": [float(v) for v in r.getActualTCPPose()],
                # Without the control interface _diagnose skips the script check: only safety and robot mode.
                "fault": self._diagnose(dashboard=False),
            }
        except RuntimeError as e:
            raise RobotFault("connection_lost", _unreachable(self.host, e)) from None
        out.update(dashboard=self._d is not None, remote_control=None, program_state=None,
                   polyscope=".".join(map(str, self.polyscope)) if self.polyscope else None)
        if self._d is not None:
            try:
                if self._remote_known():
                    out["remote_control"] = bool(self._dash("is in remote control", "isInRemoteControl"))
                out["program_state"] = str(self._dash("program state", "programState"))
            except RobotFault:
                out["dashboard"] = False
        return out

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

    def describe(self) -> str:
        if self._d is None:
            dash = "no dashboard"
        elif self.polyscope is None:
            dash = "dashboard on, PolyScope version unknown"
        else:
            ver = ".".join(map(str, self.polyscope))
            dash = f"dashboard on, PolyScope {ver}" + ("" if self._remote_known() else ", remote control unknown (< 5.6)")
        return (
            f"REAL UR robot via ur_rtde at {self.host} (RTDE {self.options.frequency_hz:g} Hz, {dash}, "
            f"up to {self.options.reconnect_attempts} reconnect attempts; caps {self.motion.max_speed_rad_s:g} rad/s, "
            f"{self.motion.max_speed_m_s:g} m/s)"
        )

    # ------------------------------------------------------------------ safety

    def arm(self) -> None:
        """Allow motion: call only after the operator confirmed (the runner asks, or ``--yes``).

        After an unlocked protective stop the control script is not running (ur_rtde's
        sendCommand then refuses every command); the confirmation covers restarting it,
        so arm() re-uploads it (``reuploadScript``), sets the TCP again and checks.
        """
        self._require_link()
        f = self._call("read the safety state", self._diagnose)
        if f is not None and f[0] == "not_remote" and self._script_restartable():
            self._reupload()
            f = self._call("read the safety state", self._diagnose)
        if f is not None:
            raise self._fault(*f)
        self._armed = True
        self._disarmed_by = None

    def disarm(self) -> None:
        self._armed = False

    @property
    def armed(self) -> bool:
        return self._armed

    def check(self) -> None:
        """Raise the RobotFault that must stop a run now, else return (call between waypoints)."""
        self._require_link()
        f = self._call("read the safety state", self._diagnose)
        if f is not None:
            raise self._fault(*f)

    def state(self) -> RobotState:
        """Current safety state; never raises (a lost link reads as not ok).

        ``remote_control`` is None (unknown) below PolyScope 5.6 or without the dashboard.
        """
        if self._r is None or self._c is None:
            return RobotState(ok=False, message="not connected")
        if not self._link_up():
            return RobotState(ok=False, message=f"connection to {self.host} lost")
        try:
            estop = bool(self._r.isEmergencyStopped())
            pstop = bool(self._r.isProtectiveStopped())
            f = self._diagnose()
        except RobotFault as e:  # the dashboard link is lost (a RuntimeError too, so first)
            return RobotState(ok=False, message=str(e), remote_control=None)
        except RuntimeError as e:
            return RobotState(ok=False, message=f"connection lost ({e})")
        remote: Optional[bool] = None
        if f is not None and f[0] == "not_remote":
            remote = False
        elif self._remote_known():
            remote = True
        return RobotState(
            ok=f is None,
            protective_stop=pstop,
            emergency_stop=estop,
            remote_control=remote,
            message="" if f is None else f[1],
        )

    def status(self) -> dict[str, Any]:
        """Robot and safety state by name, for ``describe``-style reports (reads only).

        ``remote_control`` is True/False, or "unknown" below PolyScope 5.6.
        """
        self._require_link()

        def read() -> dict[str, Any]:
            out: dict[str, Any] = {
                "safety_mode": SAFETY_MODES.get(int(self._r.getSafetyMode()), "UNKNOWN"),
                "robot_mode": ROBOT_MODES.get(int(self._r.getRobotMode()), "UNKNOWN"),
                "protective_stop": bool(self._r.isProtectiveStopped()),
                "emergency_stop": bool(self._r.isEmergencyStopped()),
                "program_running": bool(self._c.isProgramRunning()),
                "freedrive": self._freedrive,
                "armed": self._armed,
            }
            if self._d is not None:
                out["polyscope"] = ".".join(map(str, self.polyscope)) if self.polyscope else "unknown"
                out["remote_control"] = self._dash("is in remote control", "isInRemoteControl") if self._remote_known() else "unknown"
            return out

        return self._call("read the robot status", read)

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

    # ------------------------------------------------------------------ TCP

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

    # ------------------------------------------------------------------ motion

    def move_joints(self, q: Sequence[float], *, speed: float, accel: float, blend: float = 0.0) -> None:
        """moveJ to ``q`` (rad), ``speed`` rad/s, ``accel`` rad/s^2; returns at rest; checks arrival.

        Sent asynchronously and polled (link, safety state, timeout, Ctrl-C -> stopJ).
        ``blend`` (m) only matters between waypoints of :meth:`move_path`; a single move ends at rest.
        """
        target = self._check_motion(q, speed, accel, joints=True)
        self._check_steps([target])
        cmd = [float(v) for v in target]
        timeout = self._move_timeout([target], speed, accel)
        self._send("moveJ", lambda: self._c.moveJ(cmd, float(speed), float(accel), True))
        self._await("moveJ", timeout, self._at_joints(target))
        self._q_cmd = target
        self._verify_joints(target)

    def move_path(self, qs: Sequence[Sequence[float]], *, speed: float, accel: float, blend: float = 0.0) -> None:
        """Blended moveJ through joint waypoints (rad) at ``speed`` rad/s, ``accel`` rad/s^2;
        ``blend`` radius in m (the last waypoint stops).

        ur_rtde's path form stops and re-uploads the control script (the TCP then is the
        pendant's until set again) and waits for it with no timeout: it runs under imgpipe's.
        """
        if blend < 0:
            raise self._fault("limits", f"ur_rtde: blend radius {blend} m must be >= 0")
        targets = [self._check_motion(q, speed, accel, joints=True) for q in qs]
        if not targets:
            return
        self._check_steps(targets)
        path = [[*map(float, t), float(speed), float(accel), float(blend if i < len(targets) - 1 else 0.0)] for i, t in enumerate(targets)]
        timeout = self._move_timeout(targets, speed, accel)
        self.check()
        self._require_armed()
        ok = self._bounded("moveJ(path)", lambda: self._call("moveJ(path)", lambda: self._c.moveJ(path, True), motion=True),
                           _UPLOAD_S + timeout)
        if not ok:
            self._refused("moveJ(path)")
        self._await("moveJ(path)", timeout, self._at_joints(targets[-1]))
        self._apply_tcp("moveJ(path) re-uploaded the control script")
        self._q_cmd = targets[-1]
        self._verify_joints(targets[-1])

    def move_tcp(self, pose: Sequence[float], *, speed: float, accel: float, blend: float = 0.0) -> None:
        """moveL to TCP ``pose`` [x, y, z, rx, ry, rz] (m, rad), ``speed`` m/s, ``accel`` m/s^2; polled like moveJ."""
        target = self._check_motion(pose, speed, accel, joints=False)
        cmd = [float(v) for v in target]
        start = self._call("getActualTCPPose", lambda: np.asarray(self._r.getActualTCPPose(), dtype=float))
        dist = float(np.linalg.norm(target[:3] - start[:3]))
        timeout = _TIMEOUT_FACTOR * (dist / speed + speed / accel) + _TIMEOUT_MARGIN_S
        self._send("moveL", lambda: self._c.moveL(cmd, float(speed), float(accel), True))
        self._await("moveL", timeout, lambda: float(np.linalg.norm(np.asarray(self._r.getActualTCPPose(), dtype=float)[:3] - target[:3])) <= 1e-3)
        actual = self._call("getActualTCPPose", lambda: np.asarray(self._r.getActualTCPPose(), dtype=float))
        dp = float(np.linalg.norm(actual[:3] - target[:3]))
        if dp > 1e-3:
            f = self._diagnose()
            raise self._fault(*(f or ("not_arrived", f"ur_rtde: moveL ended {dp * 1000:.1f} mm from its target; check the cell and resume")))
        self._q_cmd = self._call("getActualQ", lambda: np.asarray(self._r.getActualQ(), dtype=float))

    def stop(self) -> None:
        """Decelerate to rest (stopJ at 2 rad/s^2); safe to call at any time."""
        if self._c is None or self._wedged:
            return
        try:
            self._c.stopJ(_STOP_DECEL_RAD_S2, False)
        except RuntimeError:
            pass

    def freedrive(self, enable: bool) -> None:
        """Teach mode on/off: the arm can be moved by hand while on (no motion commands then)."""
        self._require_link()
        if enable:
            self.check()
            ok = self._call("teachMode", lambda: self._c.teachMode())
        else:
            ok = self._call("endTeachMode", lambda: self._c.endTeachMode())
        if not ok:
            f = self._diagnose()
            raise self._fault(*(f or ("refused", f"ur_rtde: the controller refused {'teachMode' if enable else 'endTeachMode'}; check the pendant")))
        self._freedrive = bool(enable)

    # ------------------------------------------------------------------ reads

    def joints(self) -> np.ndarray:
        self._require_link()
        return self._call("getActualQ", lambda: np.asarray(self._r.getActualQ(), dtype=float))

    def tcp_pose(self) -> np.ndarray:
        self._require_link()
        return self._call("getActualTCPPose", lambda: np.asarray(self._r.getActualTCPPose(), dtype=float))

    def nominal_tcp(self) -> np.ndarray:
        """TCP pose (m, rad) of the last commanded joints from the nominal DH model (current joints if none)."""
        q = self._q_cmd if self._q_cmd is not None else self.joints()
        return K.matrix_to_pose(K.fk(q, tool=self._tool))

    # ------------------------------------------------------------------ internals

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

    def _require_armed(self) -> None:
        """Raise unless armed; called first by every motion verb and again right before a command is sent
        (a read on the way may have lost and restored the link, which disarms)."""
        if not self._armed:
            if self._disarmed_by:
                raise RobotFault("connection_lost", (
                    f"ur_rtde: motion is disarmed since {self._disarmed_by}; moving again needs a fresh confirmation: "
                    "resume the run and confirm (the prompt, or --yes for that run)"
                ))
            raise RobotFault(
                "not_armed",
                "ur_rtde: motion was not confirmed; the operator must confirm before the real robot moves "
                "(the capture runner asks, then calls arm())",
            )

    def _check_motion(self, target: Sequence[float], speed: float, accel: float, *, joints: bool) -> np.ndarray:
        # Order matters: the confirmation check comes before anything touches the robot.
        self._require_armed()
        self._require_link()
        if self._freedrive:
            raise self._fault("freedrive", "ur_rtde: freedrive (teach mode) is on; end it before moving")
        m = self.motion
        if joints:
            unit, vmax, amax, vkey, akey = "rad", m.max_speed_rad_s, m.max_accel_rad_s2, "max_speed_rad_s", "max_accel_rad_s2"
        else:
            unit, vmax, amax, vkey, akey = "m", m.max_speed_m_s, m.max_accel_m_s2, "max_speed_m_s", "max_accel_m_s2"
        for what, val, cap, key, u in (("speed", speed, vmax, vkey, f"{unit}/s"), ("accel", accel, amax, akey, f"{unit}/s^2")):
            if not (math.isfinite(val) and 0 < val <= cap):
                raise self._fault("limits", (
                    f"ur_rtde: {what} {val} {u} must be in (0, {cap:g}] (the cell's cap [motion] {key}); "
                    f"lower it, or raise the cap deliberately with [motion] {key} in cell.toml"
                ))
        if joints:
            try:
                return K.check_joint_target(target)
            except ValueError as e:
                raise self._fault("limits", f"ur_rtde: {e}; fix the waypoint") from None
        arr = np.asarray(target, dtype=float)
        if arr.shape != (6,) or not np.all(np.isfinite(arr)):
            raise self._fault("limits", f"ur_rtde: TCP pose needs 6 finite values [x,y,z,rx,ry,rz]; got {target!r}")
        return arr

    def _check_steps(self, targets: Sequence[np.ndarray]) -> None:
        """Refuse a move that turns any joint by more than ``max_joint_step_rad`` (from the actual joints)."""
        lim = self.motion.max_joint_step_rad
        prev = self._call("getActualQ", lambda: np.asarray(self._r.getActualQ(), dtype=float))
        for i, t in enumerate(targets):
            d = np.abs(np.asarray(t, dtype=float) - prev)
            j = int(np.argmax(d))
            if d[j] > lim:
                where = "" if len(targets) == 1 else f" (waypoint {i + 1} of {len(targets)})"
                raise self._fault("limits", (
                    f"ur_rtde: this move turns joint {j + 1} by {d[j]:.2f} rad ({math.degrees(d[j]):.0f} deg){where}, more than "
                    f"[motion] max_joint_step_rad = {lim:.2f} rad; waypoints are in rad (was it written in degrees?). "
                    "Fix the waypoint or split the move"
                ))
            prev = np.asarray(t, dtype=float)

    def _move_timeout(self, targets: Sequence[np.ndarray], speed: float, accel: float) -> float:
        """imgpipe's limit for a moveJ through ``targets``, s: a trapezoid per segment, times a factor, plus a margin."""
        prev = self._call("getActualQ", lambda: np.asarray(self._r.getActualQ(), dtype=float))
        t = 0.0
        for q in targets:
            t += float(np.max(np.abs(np.asarray(q) - prev))) / speed + speed / accel
            prev = np.asarray(q)
        return _TIMEOUT_FACTOR * t + _TIMEOUT_MARGIN_S

    def _send(self, what: str, fn: Callable[[], Any]) -> None:
        self.check()  # between waypoints: stops, remote control, program state
        self._require_armed()
        if not self._call(what, fn, motion=True):
            self._refused(what)

    def _refused(self, what: str) -> None:
        f = self._diagnose()
        raise self._fault(*(f or ("refused", (
            f"ur_rtde: the controller refused {what} (target outside the safety limits or unreachable?); "
            "check the waypoint and the pendant's log"
        ))))

    def _stop_now(self) -> None:
        """stopJ without raising: the arm must stop even when the reason is a fault."""
        self._armed = False
        self.stop()

    def _at_joints(self, target: np.ndarray) -> Callable[[], bool]:
        return lambda: float(np.max(np.abs(np.asarray(self._r.getActualQ(), dtype=float) - target))) <= self.motion.joint_tol_rad

    def _await(self, what: str, timeout: float, arrived: Callable[[], bool]) -> None:
        """Poll an asynchronous move until it ends; stop the arm on a lost link, a stop, the timeout or Ctrl-C.

        Right after the command the progress register may still hold the previous operation's
        "finished" (the script's move thread signals its start a moment later): before the move was
        seen running, "finished" counts only at the target or after ``_START_GRACE_S`` s.
        """
        start = self._clock()
        deadline = start + timeout
        seen_running = False
        try:
            while True:
                if not self._link_up():
                    # ur_rtde's control thread may already have reconnected and re-uploaded its script;
                    # a dropped receive link is the witness. Stop whatever runs, then reconnect.
                    self._stop_now()
                    self._lost(what, RuntimeError("RTDE link down during the move"))
                reason = self.stop_requested() if self.stop_requested is not None else None
                if reason:
                    self._stop_now()
                    raise KeyboardInterrupt(f"{reason}: the arm was stopped mid-move ({what})")
                try:
                    f = self._diagnose(dashboard=False)
                    progress = int(self._c.getAsyncOperationProgress())
                except RuntimeError as e:
                    if not self._link_up():
                        continue  # the link check above handles it
                    self._stop_now()
                    raise self._fault("refused", f"ur_rtde: reading the state of {what} failed: {e}; check the pendant's log") from None
                if f is not None:
                    self._stop_now()
                    raise self._fault(*f)
                if progress >= 0:
                    seen_running = True
                elif seen_running or arrived() or self._clock() > start + _START_GRACE_S:
                    # rtde_control.script: negative = the async operation finished
                    if self._link_up():
                        return
                    continue  # it ended because the link dropped during this poll
                if self._clock() > deadline:
                    self._stop_now()
                    raise self._fault("timeout", (
                        f"ur_rtde: {what} did not finish within {timeout:.1f} s; imgpipe stopped the arm (stopJ). "
                        "Check the cell for obstructions and the pendant, then resume the run"
                    ))
                self._poll(_POLL_S)
        except KeyboardInterrupt:
            self._stop_now()
            raise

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

    def _verify_joints(self, target: np.ndarray) -> None:
        actual = self._call("getActualQ", lambda: np.asarray(self._r.getActualQ(), dtype=float))
        err = float(np.max(np.abs(actual - target)))
        if err > self.motion.joint_tol_rad:
            f = self._diagnose()
            raise self._fault(*(f or ("not_arrived", (
                f"ur_rtde: the arm stopped {err:.4f} rad from its target (tolerance {self.motion.joint_tol_rad} rad); "
                "check the cell for obstructions, then resume the run"
            ))))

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
