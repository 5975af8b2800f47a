"""The robot protocol: the verbs every backend implements.

Backends: :mod:`imgpipe.robot.sim` and :mod:`imgpipe.robot.ur` (ur_rtde).
Joint angles are rad. TCP poses are UR-style ``[x, y, z, rx, ry, rz]``:
m and axis-angle rad, in the robot base frame.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Optional, Protocol, Sequence, runtime_checkable

import numpy as np

from imgpipe.errors import ImgpipeError

__all__ = ["RobotFault", "RobotState", "Robot", "VisitAware"]


class RobotFault(ImgpipeError, RuntimeError):
    """The robot cannot go on. ``kind``: protective_stop, emergency_stop,
    safeguard_stop, safety_fault, power_off, not_remote, connection_lost,
    not_arrived, not_armed, refused, freedrive, limits, timeout (a move or a
    library call overran imgpipe's limit), tcp (the controller's TCP is not the
    configured one). The message says what happened and what to do."""

    def __init__(self, kind: str, message: str):
        super().__init__(message)
        self.code = kind

    @property
    def kind(self) -> str:
        """The fault's kind: :attr:`code` (the name robot code has always read)."""
        return self.code


@dataclass(frozen=True)
class RobotState:
    ok: bool
    protective_stop: bool = False
    emergency_stop: bool = False
    #: None: unknown (a UR below PolyScope 5.6 cannot say, or no dashboard).
    remote_control: Optional[bool] = True
    message: str = ""


@runtime_checkable
class Robot(Protocol):
    #: "sim" or "ur_rtde"; announced on every run.
    backend: str
    #: True when motion moves real hardware (the runner then asks for confirmation).
    is_real: bool

    def connect(self) -> None: ...

    def close(self) -> None: ...

    def describe(self) -> str: ...

    def arm(self) -> None:
        """Allow motion. Called only after the user confirmed; a real backend
        refuses every move before it (RobotFault 'not_armed'), and any fault or
        connection loss disarms."""
        ...

    def check(self) -> None:
        """Raise RobotFault when the robot is stopped, faulted or not in remote control."""
        ...

    def move_joints(self, q: Sequence[float], *, speed: float, accel: float, blend: float = 0.0) -> None:
        """moveJ to joint angles ``q`` (rad) at ``speed`` rad/s, ``accel`` rad/s^2; blocks until done."""
        ...

    def joints(self) -> np.ndarray:
        """Actual joint angles, rad, shape (6,)."""
        ...

    def tcp_pose(self) -> np.ndarray:
        """Actual TCP pose [x, y, z, rx, ry, rz], m and rad, base frame."""
        ...

    def nominal_tcp(self) -> np.ndarray:
        """The commanded TCP pose (forward kinematics of the commanded joints), m and rad."""
        ...

    def move_tcp(self, pose: Sequence[float], *, speed: float, accel: float, blend: float = 0.0) -> None:
        """moveL to a TCP pose (m, rad) at ``speed`` m/s, ``accel`` m/s^2; blocks until done."""
        ...

    def state(self) -> RobotState: ...

    def freedrive(self, enable: bool) -> None: ...

    def stop(self) -> None: ...


@runtime_checkable
class VisitAware(Protocol):
    """Optional, beside :class:`Robot`: a backend told which visit its next moves belong to.

    The capture engine calls it before each step's move when the backend has it (the sim robot
    seeds its landing error by the visit); a real backend need not implement it.
    """

    def begin_visit(self, part: int, run: str, region: int, attempt: int) -> None:
        """The moves from now on approach ``region`` of ``part`` in run ``run``, shot ``attempt`` (1 = first)."""
        ...
