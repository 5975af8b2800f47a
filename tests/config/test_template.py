"""config.template: the cell.toml and part.toml text it writes loads back as what it was given."""

from __future__ import annotations

import math

import pytest

from imgpipe.config import CameraSettings, SimRobotOptions, load_cell, load_part
from imgpipe.config.template import cell_toml_text, part_toml_header, toml_list


def test_a_camera_on_arm_cell_loads_with_every_pose_and_the_scaled_repeatability(tmp_path):
    path = tmp_path / "cell.toml"
    path.write_text(cell_toml_text(title="t", size=(624, 416), seed=3, robot_seed=5, delay_s=0.25, scene="mesh", defects=7,
                                   mount="camera_on_arm", repeatability_scale=2.0, tcp_offset=(0.0, 0.0, 0.15, 0.0, 0.0, 0.1),
                                   part_pose_mm=((450.0, -1.5, 2.0), (0.0, 0.0, 0.3)), light_centre_mm=(450.0, 450.1, 943.0),
                                   daemon=False))
    cell = load_cell(path)
    assert (cell.camera, cell.robot, cell.mount) == ("sim", "sim", "camera_on_arm")
    o = cell.sim_camera
    assert (o.width, o.height, o.seed, o.scene, o.defects, o.delay_s) == (624, 416, 3, "mesh", 7, 0.25)
    default = SimRobotOptions()
    assert cell.sim_robot.seed == 5
    assert cell.sim_robot.repeatability_mm == pytest.approx([2 * v for v in default.repeatability_mm])
    assert cell.sim_robot.repeatability_deg == pytest.approx([2 * v for v in default.repeatability_deg])
    assert tuple(cell.motion.tcp_offset) == pytest.approx((0.0, 0.0, 0.15, 0.0, 0.0, 0.1))
    assert cell.part_pose.position_mm == pytest.approx((450.0, -1.5, 2.0))
    assert cell.part_pose.rotvec_rad == pytest.approx((0.0, 0.0, 0.3))
    assert cell.light.centre_mm == pytest.approx((450.0, 450.1, 943.0))
    assert "[daemon]" not in path.read_text()


def test_a_part_in_gripper_cell_keeps_its_fixed_camera_and_grip(tmp_path):
    path = tmp_path / "cell.toml"
    cam = ((-450.0, -130.0, 650.0), (math.pi, 0.0, 0.0))
    grip = ((0.0, 0.0, 40.0), (0.0, 0.0, 0.0))
    path.write_text(cell_toml_text(title="t", size=(390, 260), scene="flat", mount="part_in_gripper",
                                   camera_pose_mm=cam, grip_offset_mm=grip))
    cell = load_cell(path)
    assert cell.mount == "part_in_gripper" and cell.sim_camera.scene == "flat"
    assert cell.camera_pose.position_mm == pytest.approx(cam[0])
    assert cell.camera_pose.rotvec_rad == pytest.approx(cam[1], abs=1e-7)  # 7 decimals written
    assert cell.grip_offset.position_mm == pytest.approx(grip[0])
    assert cell.daemon.port == 5077


def test_a_part_header_loads_as_a_draft_with_its_mesh_and_pose(tmp_path):
    path = tmp_path / "part.toml"
    path.write_text("\n".join(part_toml_header(7, "bracket", comments=["made here"], mesh="b.stl",
                                               pose_mm=((450.0, 0.0, 12.5), (0.0, 0.0, 0.25)))))
    assert path.read_text().startswith("# made here\n[part]\n")
    part = load_part(path, draft=True)
    assert (part.id, part.name, part.mesh.name) == (7, "bracket", "b.stl")
    assert part.pose.position_mm == pytest.approx((450.0, 0.0, 12.5))
    assert (part.camera.aperture, part.camera.shutterspeed, part.camera.iso) == ("22", "1/100", "5000")
    assert tuple(part.processing.output_size) == (500, 500) and not part.regions


def test_toml_list_writes_seven_decimals():
    assert toml_list([1.0, -1.57079632679, 1e-9]) == "[1.0, -1.5707963, 0.0]"


def test_part_new_writes_the_templates_part_toml(tmp_path):
    from imgpipe.ui.parts import new_part
    from imgpipe.workspace import Workspace

    ws = Workspace(tmp_path)
    name = 'vane "B" \\ 4'  # quotes and a backslash: escaped by the one writer
    path = new_part(ws, 4, f"  {name} ", {"aperture": "16", "shutterspeed": "1/200", "iso": "800"})
    comment, body = path.read_text(encoding="utf-8").split("\n", 1)
    assert comment.startswith("# Part 4, made by imgpipe part new")
    template = "\n".join(part_toml_header(4, name, camera=CameraSettings(aperture="16", shutterspeed="1/200", iso="800")))
    assert body == template
    part = load_part(path, draft=True)
    assert (part.id, part.name, part.camera.aperture, part.camera.shutterspeed, part.camera.iso) == (4, name, "16", "1/200", "800")
    assert tuple(part.processing.output_size) == (500, 500) and not part.regions


def test_a_part_header_quotes_any_one_line_name(tmp_path):
    path = tmp_path / "part.toml"
    for name in ('say "hi"', "back\\slash", "tab\there", "é ✓"):
        path.write_text("\n".join(part_toml_header(2, name, mesh='m "1".stl')), encoding="utf-8")
        part = load_part(path, draft=True)
        assert (part.name, part.mesh.name) == (name, 'm "1".stl')
