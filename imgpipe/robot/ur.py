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
from typing import Any, Callable, Optional, Sequence

import numpy as np

import imgpipe.robot.kinematics as kinematics
from imgpipe.robot._ur_link import (  # noqa: F401  (_RealRtde: the real classes, for the extras check)
    _POLL_S, _UPLOAD_S, ROBOT_MODES, SAFETY_MODES, URLink,
    _RealRtde, _unreachable, parse_polyscope_version,
)
from imgpipe.robot.base import RobotFault, RobotState

__all__ = ["URRobot", "SAFETY_MODES", "ROBOT_MODES", "parse_polyscope_version"]

#: A move may take this much longer than its trapezoid estimate before imgpipe stops it: x factor + s.
_TIMEOUT_FACTOR = 2.0
_TIMEOUT_MARGIN_S = 5.0
#: Before a move was seen running, a "finished" progress counts only after this long (s) or at the target.
_START_GRACE_S = 0.5


class URRobot(URLink):
    """UR e-Series arm behind the :class:`imgpipe.robot.base.Robot` protocol.

    Parameters: see :class:`~imgpipe.robot._ur_link.URLink` (options, motion caps, camera TCP, the ur_rtde
    classes, and the clock, sleep, poll and notify functions).
    """

    backend = "ur_rtde"
    is_real = True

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

    def joints(self) -> np.ndarray:
        self._require_link()
        return self._call("getActualQ", lambda: np.asarray(self._r.getActualQ(), dtype=float))

    def tcp_pose(self) -> np.ndarray:
        self._require_link()
        return self._call("getActualTCPPose", lambda: np.asarray(self._r.getActualTCPPose(), dtype=float))

    def nominal_tcp(self) -> np.ndarray:
        """TCP pose (m, rad) of the last commanded joints from the nominal DH model (current joints if none)."""
        q = self._q_cmd if self._q_cmd is not None else self.joints()
        return kinematics.matrix_to_pose(kinematics.fk(q, tool=self._tool))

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
                return kinematics.check_joint_target(target)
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

    def _verify_joints(self, target: np.ndarray) -> None:
        actual = self._call("getActualQ", lambda: np.asarray(self._r.getActualQ(), dtype=float))
        err = float(np.max(np.abs(actual - target)))
        if err > self.motion.joint_tol_rad:
            f = self._diagnose()
            raise self._fault(*(f or ("not_arrived", (
                f"ur_rtde: the arm stopped {err:.4f} rad from its target (tolerance {self.motion.joint_tol_rad} rad); "
                "check the cell for obstructions, then resume the run"
            ))))
