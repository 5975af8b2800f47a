"""Real UR e-Series arm over RTDE (the ``ur-rtde`` package).

Safety design
-------------
- Nothing moves until :meth:`URRobot.arm` was called after the operator confirmed
  (the capture runner asks). Every motion verb checks it first and raises
  ``RobotFault("not_armed")`` without sending anything to the robot. Any fault
  disarms again: after a stop the operator confirms anew.
- Before every motion (i.e. between waypoints) the backend reads the safety
  and robot state: emergency stop, protective or safeguard stop, safety fault,
  arm not powered/running, program no longer running, pendant not in remote
  control. Each maps to a :class:`RobotFault` whose message says what to do.
- A lost connection (``RuntimeError`` from ur_rtde with the link down) is
  retried ``reconnect_attempts`` times with a growing pause; a move is re-sent
  only after the state check passes again. Then ``RobotFault("connection_lost")``.

Fault kinds raised here: ``not_armed``, ``limits``, ``freedrive``, ``refused``,
``not_arrived``, ``protective_stop``, ``safeguard_stop``, ``emergency_stop``,
``safety_fault``, ``power_off``, ``not_remote``, ``connection_lost``.

The ur_rtde classes are injected (``rtde=``) so the logic is tested against
``tests/ur_rtde_standin.py`` without a robot.
"""

from __future__ import annotations

import math
import time
from typing import Any, Callable, Optional, Sequence

import numpy as np

from imgpipe.config import MotionOptions, URRtdeOptions
from imgpipe.extras import missing_extra
import imgpipe.robot.kinematics as K
from imgpipe.robot.base import RobotFault, RobotState

__all__ = ["URRobot", "SAFETY_MODES", "ROBOT_MODES"]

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
_ROBOT_RUNNING = 7
_MAX_SPEED_RAD_S = 3.14
_MAX_ACCEL_RAD_S2 = 40.0
_MAX_SPEED_M_S = 1.0
_MAX_ACCEL_M_S2 = 5.0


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


class URRobot:
    """UR e-Series arm behind the :class:`imgpipe.robot.base.Robot` protocol.

    Parameters
    ----------
    options : URRtdeOptions (host, frequency_hz, reconnect_attempts, reconnect_backoff_s, dashboard).
    motion : MotionOptions; ``joint_tol_rad`` is the arrival tolerance.
    tool : camera TCP in the tool0 frame (UR pose or 4x4); set on the controller at
        connect (``setTcp``). None: keep the TCP configured on the pendant.
    rtde : object with ``RTDEControlInterface``, ``RTDEReceiveInterface``,
        ``DashboardClient`` (ur_rtde's, or a stand-in).
    sleep : pause function used between reconnect attempts.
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
        self._c: Any = None
        self._r: Any = None
        self._d: Any = None
        self._armed = False
        self._freedrive = False
        self._q_cmd: Optional[np.ndarray] = None
        #: Reconnects that succeeded during this session (for the run journal).
        self.reconnects = 0

    # ------------------------------------------------------------------ connection

    def connect(self) -> None:
        """Open RTDE receive, dashboard (optional) and control; never moves the arm."""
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
            try:
                d = self._rtde.DashboardClient(host)
                d.connect()
                self._d = d
            except RuntimeError:
                # Older PolyScope or port 29999 blocked: RTDE control still refuses local mode.
                self._d = None
            if self._d is not None and not self._d.isInRemoteControl():
                raise RobotFault("not_remote", _NOT_REMOTE_MSG)
        try:
            self._c = self._rtde.RTDEControlInterface(host, freq)
        except RuntimeError as e:
            if "remote control" in str(e).lower():
                raise RobotFault("not_remote", _NOT_REMOTE_MSG) from None
            raise RobotFault("connection_lost", _unreachable(host, e)) from None
        if self._tool_pose is not None:
            if not self._call("setTcp", lambda: self._c.setTcp([float(v) for v in self._tool_pose])):
                raise self._fault("refused", "ur_rtde: the controller refused the camera TCP offset (setTcp)")
        else:
            # Keep the pendant's TCP, and use it for nominal_tcp() so nominal and actual poses agree.
            self._tool = K.as_matrix(self._call("getTCPOffset", lambda: np.asarray(self._c.getTCPOffset(), dtype=float)))

    def close(self) -> None:
        """Stop the control script and disconnect; safe to call twice or after a failed connect."""
        self._armed = False
        for obj, fns in ((self._c, ("stopScript", "disconnect")), (self._r, ("disconnect",)), (self._d, ("disconnect",))):
            if obj is None:
                continue
            for fn in fns:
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
        dash = "dashboard on" if self._d is not None else "no dashboard"
        return (
            f"REAL UR robot via ur_rtde at {self.host} (RTDE {self.options.frequency_hz:g} Hz, {dash}, "
            f"up to {self.options.reconnect_attempts} reconnect attempts)"
        )

    # ------------------------------------------------------------------ safety

    def arm(self) -> None:
        """Allow motion: call only after the operator confirmed (the runner asks)."""
        self._require_link()
        self.check()
        self._armed = True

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
        """Current safety state; never raises (a lost link reads as not ok)."""
        if self._r is None or self._c is None:
            return RobotState(ok=False, message="not connected")
        if not self._link_up():
            return RobotState(ok=False, message=f"connection to {self.host} lost")
        try:
            estop = bool(self._r.isEmergencyStopped())
            pstop = bool(self._r.isProtectiveStopped())
            f = self._diagnose()
            remote = not (f is not None and f[0] == "not_remote")
        except RuntimeError as e:
            return RobotState(ok=False, message=f"connection lost ({e})")
        return RobotState(
            ok=f is None,
            protective_stop=pstop,
            emergency_stop=estop,
            remote_control=remote,
            message="" if f is None else f[1],
        )

    def status(self) -> dict[str, Any]:
        """Robot and safety state by name, for ``describe``-style reports (reads only)."""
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
                out["remote_control"] = bool(self._d.isInRemoteControl())
            return out

        return self._call("read the robot status", read)

    def _diagnose(self) -> Optional[tuple[str, str]]:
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
        if self._d is not None and not self._d.isInRemoteControl():
            return "not_remote", _NOT_REMOTE_MSG
        if self._c is not None and not self._c.isProgramRunning():
            return "not_remote", (
                "the RTDE control program is no longer running on the robot (stopped on the pendant, or "
                "the pendant left remote control): switch to Remote Control, then resume the run"
            )
        return None

    # ------------------------------------------------------------------ motion

    def move_joints(self, q: Sequence[float], *, speed: float, accel: float, blend: float = 0.0) -> None:
        """moveJ to ``q`` (rad), ``speed`` rad/s, ``accel`` rad/s^2; blocks; checks arrival.

        ``blend`` (m) only matters between waypoints of :meth:`move_path`; a single move ends at rest.
        """
        target = self._check_motion(q, speed, accel, _MAX_SPEED_RAD_S, _MAX_ACCEL_RAD_S2, joints=True)
        cmd = [float(v) for v in target]
        self._send("moveJ", lambda: self._c.moveJ(cmd, float(speed), float(accel), False))
        self._q_cmd = target
        self._verify_joints(target)

    def move_path(self, qs: Sequence[Sequence[float]], *, speed: float, accel: float, blend: float = 0.0) -> None:
        """Blended moveJ through joint waypoints (rad); ``blend`` radius in m (last waypoint stops)."""
        if blend < 0:
            raise self._fault("limits", f"ur_rtde: blend radius {blend} m must be >= 0")
        targets = [self._check_motion(q, speed, accel, _MAX_SPEED_RAD_S, _MAX_ACCEL_RAD_S2, joints=True) for q in qs]
        if not targets:
            return
        path = [[*map(float, t), float(speed), float(accel), float(blend if i < len(targets) - 1 else 0.0)] for i, t in enumerate(targets)]
        self._send("moveJ(path)", lambda: self._c.moveJ(path, False))
        self._q_cmd = targets[-1]
        self._verify_joints(targets[-1])

    def move_tcp(self, pose: Sequence[float], *, speed: float, accel: float, blend: float = 0.0) -> None:
        """moveL to TCP ``pose`` [x, y, z, rx, ry, rz] (m, rad), ``speed`` m/s, ``accel`` m/s^2."""
        target = self._check_motion(pose, speed, accel, _MAX_SPEED_M_S, _MAX_ACCEL_M_S2, joints=False)
        cmd = [float(v) for v in target]
        self._send("moveL", lambda: self._c.moveL(cmd, float(speed), float(accel), False))
        actual = self._call("getActualTCPPose", lambda: np.asarray(self._r.getActualTCPPose(), dtype=float))
        dp = float(np.linalg.norm(actual[:3] - target[:3]))
        if dp > 1e-3:
            f = self._diagnose()
            raise self._fault(*(f or ("not_arrived", f"ur_rtde: moveL ended {dp * 1000:.1f} mm from its target; check the cell and resume")))
        self._q_cmd = self._call("getActualQ", lambda: np.asarray(self._r.getActualQ(), dtype=float))

    def stop(self) -> None:
        """Decelerate to rest (stopJ); safe to call at any time."""
        if self._c is None:
            return
        try:
            self._c.stopJ(2.0, False)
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

    def _check_motion(self, target: Sequence[float], speed: float, accel: float, vmax: float, amax: float, *, joints: bool) -> np.ndarray:
        # Order matters: the confirmation check comes before anything touches the robot.
        if not self._armed:
            raise RobotFault(
                "not_armed",
                "ur_rtde: motion was not confirmed; the operator must confirm before the real robot moves "
                "(the capture runner asks, then calls arm())",
            )
        self._require_link()
        if self._freedrive:
            raise self._fault("freedrive", "ur_rtde: freedrive (teach mode) is on; end it before moving")
        unit = "rad" if joints else "m"
        if not (math.isfinite(speed) and 0 < speed <= vmax) or not (math.isfinite(accel) and 0 < accel <= amax):
            raise self._fault(
                "limits",
                f"ur_rtde: speed {speed} {unit}/s and accel {accel} {unit}/s^2 must be in (0, {vmax}] and (0, {amax}]",
            )
        if joints:
            try:
                return K.check_joint_target(target)
            except ValueError as e:
                raise self._fault("limits", f"ur_rtde: {e}; fix the waypoint") from None
        arr = np.asarray(target, dtype=float)
        if arr.shape != (6,) or not np.all(np.isfinite(arr)):
            raise self._fault("limits", f"ur_rtde: TCP pose needs 6 finite values [x,y,z,rx,ry,rz]; got {target!r}")
        return arr

    def _send(self, what: str, fn: Callable[[], Any]) -> None:
        self.check()  # between waypoints: stops, remote control, program state
        ok = self._call(what, fn, recheck=True)
        if not ok:
            f = self._diagnose()
            raise self._fault(*(f or ("refused", (
                f"ur_rtde: the controller refused {what} (target outside the safety limits or unreachable?); "
                "check the waypoint and the pendant's log"
            ))))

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

    def _call(self, what: str, fn: Callable[[], Any], *, recheck: bool = False) -> Any:
        """Run one ur_rtde call; on a lost link reconnect (bounded) and run it again."""
        attempts = 0
        while True:
            err: Exception
            if not self._link_up():
                # ur_rtde's receive side keeps serving stale values after a drop: never trust them.
                err = RuntimeError("RTDE link down")
            else:
                try:
                    return fn()
                except RuntimeError as e:
                    err = e
                if self._link_up():
                    # Link fine: the controller itself failed the call (e.g. script stopped by a stop).
                    try:
                        f = self._diagnose()
                    except RuntimeError:
                        f = None
                    raise self._fault(*(f or ("refused", f"ur_rtde: {what} failed: {err}; check the pendant's log")))
            while True:
                attempts += 1
                if attempts > self.options.reconnect_attempts:
                    raise self._fault("connection_lost", (
                        f"ur_rtde: lost the connection to {self.host} during {what} ({err}) and "
                        f"{self.options.reconnect_attempts} reconnect attempt(s) failed. The run stops here; shots taken so far stay recorded. "
                        "Check the Ethernet cable and that the robot is on and in remote control, then resume the run"
                    ))
                self._sleep(attempts * self.options.reconnect_backoff_s)
                if self._reconnect():
                    break
            self.reconnects += 1
            if recheck:
                # Never re-send a motion without the state check passing again.
                self.check()

    def _reconnect(self) -> bool:
        try:
            ok_r = self._r.isConnected() or self._r.reconnect()
            ok_c = self._c.isConnected() or self._c.reconnect()
            return bool(ok_r) and bool(ok_c) and self._link_up()
        except RuntimeError:
            return False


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
