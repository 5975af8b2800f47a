"""`imgpipe plan` takes the part pose and the camera tool offset from cell.toml when nothing closer gives them."""

import json

import numpy as np
import pytest
from typer.testing import CliRunner

from imgpipe.cli import app
from imgpipe.config import ConfigError, load_part, read_part_pose
from imgpipe.robot import kinematics as K

runner = CliRunner()


def _ws(root, cell_extra=""):
    (root / "cell.toml").write_text('camera = "sim"\nrobot = "sim"\n' + cell_extra)
    d = root / "calibration" / "part_5"
    d.mkdir(parents=True)
    (d / "part.toml").write_text('[part]\nid = 5\nname = "disc"\n')
    return d / "part.toml"


def test_cell_pose_and_tool_are_used_and_recorded(disc_stl, tmp_path):
    tool = (0.0, 0.0, 0.2, 0.0, 0.0, 0.0)
    toml = _ws(tmp_path, "[part_pose]\nposition_mm = [400, 0, 200]\n[motion]\ntcp_offset = [0, 0, 0.2, 0, 0, 0]\n")
    r = runner.invoke(app, ["plan", str(disc_stl), "--part", "5", "-w", str(tmp_path)])
    assert r.exit_code in (0, 1), r.output
    # Whitespace dropped: rich folds a long tmp path at 80 columns anywhere (longer under xdist: popen-gwN/).
    assert "cell.toml[part_pose]" in "".join(r.output.split())
    p = load_part(toml)
    assert p.pose is not None and p.pose.position_mm == (400.0, 0.0, 200.0)  # recorded with the regions
    assert len(p.regions) >= 1
    for reg in p.regions:
        # The waypoint's joints put the camera (tool0 + the cell's 0.2 m offset) at the region's TCP pose.
        T = K.fk(reg.waypoint, tool=tool)
        assert np.allclose(T[:3, 3], reg.tcp_pose[:3], atol=1e-5)
    # The part's own pose wins over the cell's.
    toml.write_text('[part]\nid = 5\n[part.pose]\nposition_mm = [380, 20, 200]\n')
    out_json = tmp_path / "plan.json"
    r = runner.invoke(app, ["plan", str(disc_stl), "--part", "5", "--force", "--json-out", str(out_json), "-w", str(tmp_path)])
    assert r.exit_code in (0, 1), r.output
    out = r.output.replace("\n", "")
    assert "part pose from" in out and "[part_pose]" not in out
    p = load_part(toml)
    assert p.pose.position_mm == (380.0, 20.0, 200.0)
    views = np.array([w["position"] for w in json.loads(out_json.read_text())["waypoints"]])
    for reg in p.regions:  # each region's camera is a planned view, moved by the part's own pose
        cam = np.array(reg.tcp_pose[:3]) * 1000.0 - np.array([380.0, 20.0, 200.0])
        assert np.min(np.linalg.norm(views - cam, axis=1)) < 0.01


def test_bad_cell_pose_is_one_line_naming_the_key(disc_stl, tmp_path):
    _ws(tmp_path, '[part_pose]\nposition_mm = [400, 0]\n')
    r = runner.invoke(app, ["plan", str(disc_stl), "--part", "5", "-w", str(tmp_path)])
    assert r.exit_code == 2
    line = " ".join(r.output.split())
    assert "cell.toml" in line and "part_pose.position_mm" in line


def test_read_part_pose_names_the_key(tmp_path):
    p = tmp_path / "part.toml"
    p.write_text('[part]\nid = 1\n[part.pose]\nrotvec = [0, 0, 1]\n')
    with pytest.raises(ConfigError, match=r"part\.pose\.rotvec.*rotvec_rad"):
        read_part_pose(p)
    p.write_text('[part]\nid = 1\n')
    assert read_part_pose(p) is None
