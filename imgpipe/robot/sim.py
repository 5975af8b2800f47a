"""Simulated UR5e: exact kinematics, a seeded repeatability error, fault injection.

The sim keeps the commanded joints. After each move the TCP "lands" at the
commanded TCP pose perturbed in the tool frame by a Gaussian error
(``repeatability_mm`` / ``repeatability_deg``, 1-sigma per axis), standing in
for the gripper slop and stage backlash of the real cell; the sim camera
renders each shot from that actual pose (:meth:`SimRobot.tcp_pose`), the
commanded one is :meth:`SimRobot.nominal_tcp`. With ``error_source =
"gripper"`` (default) the joints arrive exactly, as a real UR's do, so a
runner's joint arrival check passes; with ``"arm"`` :meth:`SimRobot.joints`
is the IK of the perturbed pose nearest the command. Motion takes the trapezoidal moveJ
time scaled by ``time_scale`` (0 = instant).

Every visit is a new landing: the capture engine calls :meth:`SimRobot.begin_visit` (part,
run, region, attempt) before each step's move, and the errors from then on are drawn from
``SeedSequence([seed mod 2**64, part, crc32(run name, UTF-8), region, attempt, 0x7151])``.
So the same run name and seed replay the same errors, in any order and after a resume; a
new run, or a re-shoot (the next attempt), lands elsewhere. Moves outside a visit (before
the first, or a direct caller) draw from one generator seeded by ``seed`` at construction.

Fault injection (``SimRobotOptions.faults``, fault -> 0-based move indices,
counting every ``move_joints`` / ``move_tcp`` call):

- ``protective_stop``: the arm halts halfway along the move and stays stopped
  until :meth:`SimRobot.unlock_protective_stop` (the pendant's "unlock").
- ``emergency_stop``: the move is not started; stays until :meth:`SimRobot.release_emergency_stop`.
- ``connection_lost``: the move is not started and the sim disconnects; :meth:`connect` again.
- ``not_remote``: the move is not started; the cell "switched to local control"
  until :meth:`SimRobot.set_remote_control` (True).
"""

from __future__ import annotations

import time
import zlib
from typing import Callable, Optional, Sequence

import numpy as np
from scipy.spatial.transform import Rotation

from imgpipe.config import SimRobotOptions
import imgpipe.robot.kinematics as kinematics
from imgpipe.robot.base import RobotFault, RobotState

__all__ = ["SimRobot", "repeatability_offset", "visit_seed"]

_VISIT_TAG = 0x7151  # keeps the visit streams apart from any other SeedSequence built of the same numbers


def visit_seed(seed: int, part: int, run: str, region: int, attempt: int) -> np.random.SeedSequence:
    """The seed of one visit's landing errors: stable across processes and platforms (crc32 of
    the run name, never Python's salted ``hash``)."""
    return np.random.SeedSequence([int(seed) % 2**64, int(part), zlib.crc32(run.encode("utf-8")), int(region),
                                   int(attempt), _VISIT_TAG])


def repeatability_offset(rng: np.random.Generator, sigma_mm: Sequence[float], sigma_deg: Sequence[float]) -> np.ndarray:
    """One random landing error as a 4x4 in the tool frame.

    Parameters
    ----------
    rng : seeded generator; draws 6 normals (tx, ty, tz, rx, ry, rz).
    sigma_mm : 1-sigma translation per tool axis, mm.
    sigma_deg : 1-sigma rotation (rotation-vector component) per tool axis, deg.

    Returns
    -------
    np.ndarray (4, 4): nominal TCP -> actual TCP; translation in m.
    """
    z = rng.standard_normal(6)
    d = np.eye(4)
    d[:3, 3] = z[:3] * np.asarray(sigma_mm, dtype=float) / 1000.0
    d[:3, :3] = Rotation.from_rotvec(np.radians(z[3:] * np.asarray(sigma_deg, dtype=float))).as_matrix()
    return d


class SimRobot:
    """Simulated UR5e behind the :class:`imgpipe.robot.base.Robot` protocol.

    Parameters
    ----------
    options : SimRobotOptions (seed, repeatability, time_scale, faults, start_joints).
    tool : tool0 -> camera TCP (4x4 or UR pose); None: the TCP is tool0.
    sleep : called with the scaled motion time, s (tests inject a recorder).
    """

    backend = "sim"
    is_real = False

    def __init__(
        self,
        options: SimRobotOptions = SimRobotOptions(),
        *,
        tool: Optional[Sequence[float] | np.ndarray] = None,
        sleep: Callable[[float], None] = time.sleep,
    ):
        self.options = options
        self.tool = kinematics.as_matrix(tool)
        self._sleep = sleep
        self._rng = np.random.default_rng(options.seed)
        self._faults = {k: set(v) for k, v in options.faults.items()}
        q0 = kinematics.check_joint_target(options.start_joints)
        self._q_cmd = q0.copy()
        self._q_act = q0.copy()
        self._T_nom = kinematics.fk(q0, tool=self.tool)
        self._T_act = self._T_nom.copy()
        self._connected = False
        self._freedrive = False
        self._protective_stop = False
        self._emergency_stop = False
        self._remote = True
        self._armed = False
        #: Number of motion commands received (the fault-injection index of the next one is this).
        self.moves = 0
        #: Simulated motion time, s, of the last move and of all moves (unscaled).
        self.last_move_s = 0.0
        self.total_move_s = 0.0
        #: Landing error of the last move: nominal TCP -> actual TCP (4x4, tool frame).
        self.last_error = np.eye(4)
        #: The visit the moves belong to, (part, run, region, attempt), after :meth:`begin_visit`.
        self.visit: Optional[tuple[int, str, int, int]] = None

    # ------------------------------------------------------------------ protocol

    def connect(self) -> None:
        self._connected = True

    def close(self) -> None:
        self._connected = False
        self._freedrive = False
        self._armed = False

    def __enter__(self) -> "SimRobot":
        self.connect()
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def describe(self) -> str:
        o = self.options
        mm = "/".join(f"{v:g}" for v in o.repeatability_mm)
        deg = "/".join(f"{v:g}" for v in o.repeatability_deg)
        faults = ", ".join(f"{k} at move {sorted(v)}" for k, v in o.faults.items() if v) or "none"
        return (
            f"simulated UR5e (seed {o.seed}, landing errors seeded per visit; repeatability 1-sigma {mm} mm, "
            f"{deg} deg in the tool frame; "
            f"time x{o.time_scale:g}; injected faults: {faults})"
        )

    def begin_visit(self, part: int, run: str, region: int, attempt: int) -> None:
        """The moves from now on approach ``region`` of ``part`` in run ``run``, shot ``attempt``:
        their landing errors come from :func:`visit_seed` (see the module docstring)."""
        self.visit = (int(part), str(run), int(region), int(attempt))
        self._rng = np.random.default_rng(visit_seed(self.options.seed, part, run, region, attempt))

    def arm(self) -> None:
        """Accepted for symmetry with the real backend; the sim moves without it."""
        self._armed = True

    def move_joints(self, q: Sequence[float], *, speed: float, accel: float, blend: float = 0.0) -> None:
        """moveJ to ``q`` (rad) at ``speed`` rad/s and ``accel`` rad/s^2 (leading axis).

        ``blend`` (m) is accepted and ignored: a single blocking move ends at rest.
        """
        try:
            target = kinematics.check_joint_target(q)
        except ValueError as e:
            raise RobotFault("limits", f"sim robot: {e}; fix the waypoint") from None
        if speed <= 0 or accel <= 0:
            raise RobotFault("limits", f"sim robot: speed {speed} rad/s and accel {accel} rad/s^2 must be > 0")
        self._begin_move()
        idx = self.moves - 1
        dt = kinematics.joint_move_time(self._q_cmd, target, speed, accel)
        if idx in self._faults.get("protective_stop", ()):
            # Halts mid-path; the pose there is where a real arm would stand.
            mid = 0.5 * (self._q_cmd + target)
            self._settle_at(mid, perturb=False)
            self._wait(0.5 * dt)
            self._protective_stop = True
            self._armed = False
            raise RobotFault("protective_stop", _PROTECTIVE_MSG)
        self._wait(dt)
        self._settle_at(target, perturb=True)

    def move_tcp(self, pose: Sequence[float], *, speed: float, accel: float, blend: float = 0.0) -> None:
        """moveL-like: go to TCP ``pose`` (UR pose, m/rad) via the IK branch nearest the current joints.

        Timing uses the straight-line distance with ``speed`` m/s, ``accel`` m/s^2.
        """
        T = kinematics.pose_to_matrix(pose)
        q = kinematics.ik_nearest(T, self._q_cmd, tool=self.tool)
        if q is None:
            raise RobotFault("limits", f"sim robot: TCP pose {list(np.round(pose, 4))} is out of reach; fix the target")
        dist = float(np.linalg.norm(T[:3, 3] - self._T_nom[:3, 3]))
        self._begin_move()
        idx = self.moves - 1
        if idx in self._faults.get("protective_stop", ()):
            self._settle_at(0.5 * (self._q_cmd + q), perturb=False)
            self._protective_stop = True
            self._armed = False
            raise RobotFault("protective_stop", _PROTECTIVE_MSG)
        d6 = np.zeros(6)
        d6[0] = dist
        self._wait(kinematics.joint_move_time(np.zeros(6), d6, speed, accel) if speed > 0 and accel > 0 else 0.0)
        self._settle_at(q, perturb=True)

    def joints(self) -> np.ndarray:
        self._require_link()
        return self._q_act.copy()

    def tcp_pose(self) -> np.ndarray:
        self._require_link()
        return kinematics.matrix_to_pose(self._T_act)

    def nominal_tcp(self) -> np.ndarray:
        """The commanded TCP pose [x, y, z, rx, ry, rz] (m, rad): FK of the commanded joints."""
        return kinematics.matrix_to_pose(self._T_nom)

    def commanded_joints(self) -> np.ndarray:
        return self._q_cmd.copy()

    def state(self) -> RobotState:
        if not self._connected:
            return RobotState(ok=False, message="not connected")
        msg = ""
        if self._emergency_stop:
            msg = "emergency stop"
        elif self._protective_stop:
            msg = "protective stop"
        elif not self._remote:
            msg = "not in remote control"
        elif self._freedrive:
            msg = "freedrive"
        return RobotState(
            ok=not (self._emergency_stop or self._protective_stop or not self._remote),
            protective_stop=self._protective_stop,
            emergency_stop=self._emergency_stop,
            remote_control=self._remote,
            message=msg,
        )

    def check(self) -> None:
        """Raise the RobotFault that would stop a run now (between waypoints), else return."""
        self._require_link()
        if self._emergency_stop:
            raise RobotFault("emergency_stop", _EMERGENCY_MSG)
        if self._protective_stop:
            raise RobotFault("protective_stop", _PROTECTIVE_MSG)
        if not self._remote:
            raise RobotFault("not_remote", _NOT_REMOTE_MSG)

    def freedrive(self, enable: bool) -> None:
        self._require_link()
        if enable:
            self.check()
        self._freedrive = bool(enable)

    def push_to(self, q: Sequence[float]) -> None:
        """Move the arm by hand to ``q`` (rad): only while freedrive is on.

        The hand-guided pose is exact (no landing error): commanded = actual.
        """
        if not self._freedrive:
            raise RobotFault("freedrive", "sim robot: push_to() needs freedrive on; call freedrive(True) first")
        target = kinematics.check_joint_target(q)
        self._q_cmd = target.copy()
        self._q_act = target.copy()
        self._T_nom = kinematics.fk(target, tool=self.tool)
        self._T_act = self._T_nom.copy()
        self.last_error = np.eye(4)

    def stop(self) -> None:
        # Moves are atomic in the sim: nothing is in flight.
        return None

    # ------------------------------------------------------------------ sim-only controls

    def unlock_protective_stop(self) -> None:
        """The operator's "unlock" on the pendant."""
        self._protective_stop = False

    def release_emergency_stop(self) -> None:
        self._emergency_stop = False

    def set_remote_control(self, remote: bool) -> None:
        self._remote = bool(remote)

    # ------------------------------------------------------------------ internals

    def _require_link(self) -> None:
        if not self._connected:
            raise RobotFault(
                "connection_lost",
                "sim robot: not connected; call connect() (after a lost connection, resume the run)",
            )

    def _begin_move(self) -> None:
        self._require_link()
        if self._freedrive:
            raise RobotFault("freedrive", "sim robot: freedrive is on; end freedrive before moving")
        self.check()
        idx = self.moves
        self.moves += 1
        if idx in self._faults.get("connection_lost", ()):
            self._connected = False
            self._armed = False
            raise RobotFault("connection_lost", "sim robot: connection lost (injected); reconnect and resume the run")
        if idx in self._faults.get("emergency_stop", ()):
            self._emergency_stop = True
            self._armed = False
            raise RobotFault("emergency_stop", _EMERGENCY_MSG)
        if idx in self._faults.get("not_remote", ()):
            self._remote = False
            self._armed = False
            raise RobotFault("not_remote", _NOT_REMOTE_MSG)

    def _wait(self, dt: float) -> None:
        self.last_move_s = dt
        self.total_move_s += dt
        if self.options.time_scale > 0 and dt > 0:
            self._sleep(dt * self.options.time_scale)

    def _settle_at(self, q: np.ndarray, *, perturb: bool) -> None:
        self._q_cmd = np.asarray(q, dtype=float).copy()
        self._T_nom = kinematics.fk(self._q_cmd, tool=self.tool)
        if perturb:
            self.last_error = repeatability_offset(
                self._rng, self.options.repeatability_mm, self.options.repeatability_deg
            )
        else:
            self.last_error = np.eye(4)
        self._T_act = self._T_nom @ self.last_error
        if self.options.error_source == "gripper" or not perturb:
            self._q_act = self._q_cmd.copy()
            return
        q_act = kinematics.ik_nearest(self._T_act, self._q_cmd, tool=self.tool)
        if q_act is None:
            # At the edge of reach: first-order joint offset instead of an exact IK (tool0 twist).
            inv_tool = np.linalg.inv(self.tool)
            A, N = self._T_act @ inv_tool, self._T_nom @ inv_tool
            tw = np.concatenate([A[:3, 3] - N[:3, 3], Rotation.from_matrix(A[:3, :3] @ N[:3, :3].T).as_rotvec()])
            q_act = self._q_cmd + np.linalg.lstsq(kinematics.jacobian(self._q_cmd), tw, rcond=1e-6)[0]
        self._q_act = q_act


_PROTECTIVE_MSG = (
    "sim robot: protective stop: the robot stopped itself (collision or force limit). Check the cell is clear, "
    "unlock the protective stop on the pendant, then resume the run"
)
_EMERGENCY_MSG = (
    "sim robot: emergency stop pressed: release the e-stop button, re-enable the arm on the pendant (power on, "
    "brakes released), then resume the run"
)
_NOT_REMOTE_MSG = (
    "sim robot: the robot is not in remote control (the pendant was switched to local mode or the program was stopped): "
    "switch the pendant to Remote Control, then resume the run"
)
