"""A small simulated cell for tests of several areas (capture, CLI messages, workspace, the workbench's capture)."""

from __future__ import annotations

from pathlib import Path

from imgpipe import demo
from imgpipe.capture import devices as devices_module
from imgpipe.config import edit_toml
from imgpipe.robot.sim import SimRobot
from imgpipe.workspace import Workspace

#: Shot size of the small cell, px: fast, and large enough for registration to pass.
SIZE = (390, 260)


def tiny_ws(root: Path, n: int = 3, **sim_robot) -> Workspace:
    """The demo workspace at ``root`` with regions 1..n at :data:`SIZE`; ``sim_robot`` keys set in cell.toml."""
    ws = demo.write_workspace(root, size=SIZE, regions=list(range(1, n + 1)))
    if sim_robot:
        with edit_toml(ws.cell_toml) as doc:
            for k, v in sim_robot.items():
                doc["sim_robot"][k] = v
    return ws


class RealLookingRobot(SimRobot):
    """The sim robot, saying it is a real one (``is_real``): the capture engine must ask before it moves."""

    backend = "ur_rtde"
    is_real = True

    def describe(self) -> str:
        return "stand-in for a real UR5e (tests)"


def real_looking_robots(monkeypatch) -> list:
    """Make the robot cell.toml selects a :class:`RealLookingRobot` wherever a run opens its devices
    (:func:`imgpipe.capture.devices.devices`); returns the list of the robots made, in order."""
    made: list = []

    def make(cell, *, connect=True, **kw):
        made.append(RealLookingRobot(cell.sim_robot, tool=cell.motion.tcp_offset))
        if connect:
            made[-1].connect()
        return made[-1]

    monkeypatch.setattr(devices_module, "make_robot", make)
    return made


def gripper_cell_toml(size: tuple[int, int]) -> str:
    """cell.toml of a twin manual cell (the part in the gripper under the fixed camera) at ``size`` px, no defects."""
    return f"""camera = "sim"
robot = "sim"
mount = "part_in_gripper"

[sim_camera]
scene = "mesh"
width = {size[0]}
height = {size[1]}
defects = 0

[camera_pose]
position_mm = [-450.0, -130.0, 650.0]
rotvec_rad = [3.1415927, 0.0, 0.0]

[grip_offset]
position_mm = [0.0, 0.0, 40.0]
rotvec_rad = [0.0, 0.0, 0.0]
"""
