"""A small simulated cell for tests of several areas (capture, CLI messages, workspace, the workbench's capture).

The tests' own workspace factory (:func:`flat_ws`, :func:`tiny_ws`): tests that need a workspace but
not the demo use these; the demo's own tests (tests/demo/) use :mod:`imgpipe.demo`."""

from __future__ import annotations

from pathlib import Path
from typing import Sequence

from imgpipe.capture import devices as devices_module
from imgpipe.config import cell_toml_text, edit_toml, part_toml_header
from imgpipe.imageio import atomic_write_bytes
from imgpipe.robot.sim import SimRobot
from imgpipe.sim import flat
from imgpipe.workspace import Workspace

#: Shot size of the small cell, px: fast, and large enough for registration to pass.
SIZE = (390, 260)


def flat_ws(root: Path, regions: Sequence[int] = (1, 2, 3), *, size: tuple[int, int] = SIZE, delay_s: float = 0.0,
            seed: int = 0, robot_seed: int = 1) -> Workspace:
    """The tests' workspace: the flat scene's sim cell (:mod:`imgpipe.sim.flat`: the sim camera and robot)
    with part 1's ``regions`` at ``size`` px, its masks written; no calibration images yet. The same
    cell.toml and part.toml as the flat demo workspace, written here so the tests do not rest on the demo."""
    ws = Workspace(Path(root))
    for d in (ws.calibration, ws.masks, ws.capture, ws.part_dir(1), ws.masks_dir(1)):
        d.mkdir(parents=True, exist_ok=True)
    cell = cell_toml_text(title="A test cell (flat scene): a simulated UR5e and a simulated Canon EOS 6D Mark II.",
                          size=size, seed=seed, robot_seed=robot_seed, delay_s=delay_s, scene="flat")
    part = part_toml_header(1, "stator vane (tests)", pose_mm=([1000 * v for v in flat.PART_CENTRE_M], (0.0, 0.0, 0.0)),
                            comments=["Part 1: the flat scene's part, the regions a test asked for."])
    part += flat.region_tables(ws, size, list(regions))
    atomic_write_bytes(ws.cell_toml, cell.encode("utf-8"))
    atomic_write_bytes(ws.part_toml(1), "\n".join(part).encode("utf-8"))
    return ws


def tiny_ws(root: Path, n: int = 3, **sim_robot) -> Workspace:
    """:func:`flat_ws` at ``root`` with regions 1..n at :data:`SIZE`; ``sim_robot`` keys set in cell.toml."""
    ws = flat_ws(root, range(1, n + 1))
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


def _twin_cell_head(mount: str, size: tuple[int, int]) -> str:
    """The start of a twin cell.toml: sim camera (mesh scene, ``size`` px, no defects) and sim robot on ``mount``."""
    return f"""camera = "sim"
robot = "sim"
mount = "{mount}"

[sim_camera]
scene = "mesh"
width = {size[0]}
height = {size[1]}
defects = 0
"""


def gripper_cell_toml(size: tuple[int, int]) -> str:
    """cell.toml of a twin manual cell (the part in the gripper under the fixed camera) at ``size`` px, no defects."""
    return _twin_cell_head("part_in_gripper", size) + """
[camera_pose]
position_mm = [-450.0, -130.0, 650.0]
rotvec_rad = [3.1415927, 0.0, 0.0]

[grip_offset]
position_mm = [0.0, 0.0, 40.0]
rotvec_rad = [0.0, 0.0, 0.0]
"""


def arm_cell_toml(size: tuple[int, int], *, cad_light: bool = True) -> str:
    """cell.toml of the tutorials' twin camera-on-arm cell at ``size`` px, no defects, with the CAD demo's
    panel above the part (:data:`imgpipe.demo.cad.LIGHT_CENTRE_MM`), or ``cad_light=False`` the default
    ``[light]`` (the tutorial's cell.toml as written)."""
    from imgpipe.demo.cad import LIGHT_CENTRE_MM

    light = f"""
[light]
centre_mm = [{', '.join(str(v) for v in LIGHT_CENTRE_MM)}]
""" if cad_light else ""
    return _twin_cell_head("camera_on_arm", size) + """
[motion]
tcp_offset = [0.0, 0.0, 0.15, 0.0, 0.0, 0.0]

[part_pose]
position_mm = [450.0, 0.0, 0.0]
rotvec_rad = [0.0, 0.0, 0.0]
""" + light


def twin_renderer():
    """``imgpipe.sim`` with its renderer working, else the calling test is skipped (no moderngl, no EGL)."""
    import pytest

    pytest.importorskip("moderngl")
    from imgpipe import sim

    try:
        sim.renderer_info()
    except sim.RendererUnavailable as e:
        pytest.skip(str(e))
    return sim


def sim_devices(ws: Workspace):
    """The workspace's cell, with its sim robot connected and its sim camera open: (cell, robot, camera)."""
    from imgpipe.camera.sim import SimCamera
    from imgpipe.config import load_workspace_cell

    cell = load_workspace_cell(ws)
    robot = SimRobot(cell.sim_robot)
    robot.connect()
    cam = SimCamera(cell.sim_camera)
    cam.open()
    return cell, robot, cam


def one_view_twin_ws(root: Path, sim, eye, target, part_pos_mm, size: tuple[int, int], **sim_camera) -> tuple[Workspace, list]:
    """A camera-on-arm twin workspace with one region: the demo-like vane (coarse mesh) at ``part_pos_mm``
    (base frame), its camera at ``eye`` looking at ``target`` (part frame, mm), no tool offset, ``size`` px,
    no defects; ``sim_camera`` adds [sim_camera] keys. Returns the workspace and the region's TCP pose
    (m, rotation vector rad)."""
    import json

    import numpy as np

    from imgpipe.robot import kinematics

    W, H = size
    part = root / "calibration" / "part_1"
    part.mkdir(parents=True, exist_ok=True)
    stl = part / "vane.stl"
    if not stl.exists():
        stl.write_bytes(sim.make_vane(sim.VaneParams(n_chord=48, n_span=24)).export(file_type="stl"))
    T = np.eye(4)
    T[:3, 3] = part_pos_mm
    M = T @ np.linalg.inv(sim.look_at(np.asarray(eye, float), np.asarray(target, float)))
    M[:3, 3] /= 1000.0
    tcp = [float(x) for x in kinematics.matrix_to_pose(M)]
    (part / "part.toml").write_text(
        f'[part]\nid = 1\nmesh = "vane.stl"\npose = {{ position_mm = {json.dumps([float(v) for v in part_pos_mm])} }}\n\n'
        f'[[region]]\nid = 1\ncalibration = "region_01.jpg"\nmask = {{ rect = [0, 0, {W}, {H}] }}\n'
        f"tcp_pose = {json.dumps(tcp)}\n")
    extra = "".join(f"{k} = {v}\n" for k, v in sim_camera.items())
    (root / "cell.toml").write_text('camera = "sim"\nrobot = "sim"\nmount = "camera_on_arm"\n'
                                    '[motion]\ntcp_offset = [0.0, 0.0, 0.0, 0.0, 0.0, 0.0]\n[sim_camera]\n'
                                    f'scene = "mesh"\nwidth = {W}\nheight = {H}\ndefects = 0\n{extra}')
    return Workspace(root), tcp
