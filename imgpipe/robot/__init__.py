"""Robots: one protocol (:mod:`imgpipe.robot.base`), two backends.

``cell.toml`` names the backend: ``robot = "ur_rtde"`` with ``[ur_rtde] host``
(a real UR e-Series arm, :mod:`imgpipe.robot.ur`) or ``robot = "sim"`` (a
simulated UR5e, :mod:`imgpipe.robot.sim`). There is no fallback from one to
the other. Kinematics: :mod:`imgpipe.robot.kinematics`.

A real robot refuses motion until ``arm()`` is called, which the caller does
only after the operator confirmed (the sim accepts ``arm()`` and ignores it).
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

from imgpipe.robot.base import Robot, RobotFault, RobotState
from imgpipe.robot.sim import SimRobot
from imgpipe.robot.ur import URRobot

if TYPE_CHECKING:  # an annotation only: imgpipe.plan imports imgpipe.robot.kinematics, which needs no config (nor OpenCV)
    from imgpipe.config import Cell

__all__ = ["Robot", "RobotFault", "RobotState", "make_robot"]


def make_robot(cell: Cell, *, connect: bool = True, rtde: Any = None, **kw: Any) -> Robot:
    """The robot backend ``cell.toml`` names, connected unless ``connect=False``.

    Parameters
    ----------
    cell : the cell definition; ``cell.robot`` picks the backend, ``cell.motion.tcp_offset``
        (tool0 -> camera TCP, UR pose) is passed to it.
    connect : open the connection now. For ``ur_rtde`` a failure raises
        ``RobotFault("connection_lost" | "not_remote", ...)`` naming the host and what to check;
        it never falls back to the sim.
    rtde : stand-in for the ur_rtde classes (tests).
    kw : passed to the backend (e.g. ``sleep``).

    Returns
    -------
    A :class:`~imgpipe.robot.base.Robot`; ``backend`` and ``describe()`` are for the run announcement.
    """
    tool = cell.motion.tcp_offset
    if cell.robot == "sim":
        robot: Any = SimRobot(cell.sim_robot, tool=tool, **kw)
    elif cell.robot == "ur_rtde":
        robot = URRobot(cell.ur_rtde, motion=cell.motion, tool=tool, rtde=rtde, **kw)
    else:  # pragma: no cover - Cell validates the name
        raise RobotFault("limits", f"unknown robot backend {cell.robot!r}; expected 'sim' or 'ur_rtde'")
    if connect:
        robot.connect()
    return robot
