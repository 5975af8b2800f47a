"""Waypoints: record in freedrive, import URScript, show, validate."""

from __future__ import annotations

import math

import numpy as np
import pytest
from typer.testing import CliRunner

from imgpipe import demo
from imgpipe.sim import flat
from imgpipe.capture import waypoints as wp
from imgpipe.cli import app
from imgpipe.config import ConfigError, SimRobotOptions, edit_toml
from imgpipe.robot import kinematics as K
from imgpipe.robot.sim import SimRobot
from imgpipe.config import load_workspace_part, load_workspace_cell

from simcell import tiny_ws  # noqa: E402


def test_record_in_freedrive_with_undo_writes_part_toml_and_keeps_the_rest(tmp_path):
    ws = tiny_ws(tmp_path, 3)
    before = ws.part_toml(1).read_text()
    targets = [np.array(q) + 0.05 * (i + 1) for i, (q, _) in enumerate(flat.waypoints()[:3])]
    stray = targets[0] - 0.3
    robot = SimRobot(SimRobotOptions())
    robot.connect()
    # The operator: push to region 1, Enter; push somewhere wrong, Enter, u (undo);
    # then regions 2 and 3, Enter each; an unknown key; q.
    script = [(targets[0], ""), (stray, ""), (None, "u"), (targets[1], ""), (targets[2], ""), (None, "x"), (None, "q")]
    it = iter(script)
    said = []

    def read(prompt):
        q, key = next(it)
        if q is not None:
            robot.push_to(q)
        return key

    got = wp.record(load_workspace_part(ws, 1), robot, read=read, say=said.append)
    assert not robot.state().message == "freedrive"  # freedrive off again
    assert len(got) == 3 and any("undone" in s for s in said) and any("unknown key" in s for s in said)
    part = load_workspace_part(ws, 1)
    for r, q in zip(part.regions, targets):
        np.testing.assert_allclose(r.waypoint, q, atol=1e-7)
        np.testing.assert_allclose(K.pose_to_matrix(r.tcp_pose), K.fk(q), atol=1e-6)
    after = ws.part_toml(1).read_text()
    # Comments, masks and everything else untouched; only waypoint / tcp_pose lines changed.
    changed = [(a, b) for a, b in zip(before.splitlines(), after.splitlines()) if a != b]
    assert len(before.splitlines()) == len(after.splitlines())
    assert changed and all(a.split("=")[0] in ("waypoint ", "tcp_pose ") for a, _ in changed)


def test_record_ends_freedrive_even_when_interrupted(tmp_path):
    ws = tiny_ws(tmp_path, 2)
    robot = SimRobot(SimRobotOptions())
    robot.connect()

    def read(prompt):
        raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        wp.record(load_workspace_part(ws, 1), robot, read=read, say=lambda s: None)
    robot.move_joints(flat.waypoints()[0][0], speed=1, accel=1)  # would raise in freedrive


SCRIPT = """def Program():
  set_tcp(p[0.0, 0.0, 0.1, 0.0, 0.0, 0.0])
  global Waypoint_1_p=p[{p1}]
  global Waypoint_1_q=[{q1}]
  $ 2 "MoveJ"
  $ 3 "Waypoint_1" "breakAfter"
  movej(get_inverse_kin(Waypoint_1_p, qnear=Waypoint_1_q), a=1.3962634015954636, v=1.0471975511965976)
  # a joint-space target written literally
  movej([{q2}], a=1.4, v=1.05)
  movel(p[{p3}], a=1.2, v=0.25)  # a Cartesian one
end
"""


def _csv(v):
    return ", ".join(repr(float(x)) for x in v)


def test_import_urscript_reads_movej_movel_targets(tmp_path):
    ws = tiny_ws(tmp_path, 3)
    tool = [0.0, 0.0, 0.1, 0.0, 0.0, 0.0]
    qs = [q for q, _ in flat.waypoints()[:3]]
    poses = [K.matrix_to_pose(K.fk(q, tool=tool)) for q in qs]
    path = tmp_path / "prog.script"
    path.write_text(SCRIPT.format(p1=_csv(poses[0]), q1=_csv(qs[0]), q2=_csv(qs[1]), p3=_csv(poses[2])))
    got = wp.import_urscript(path, load_workspace_part(ws, 1))
    part = load_workspace_part(ws, 1)
    for r, q, pose in zip(part.regions, qs, poses):
        # Pose targets: IK with the program's TCP offset, nearest the previous waypoint, gives back the joints.
        np.testing.assert_allclose(r.waypoint, q, atol=1e-6)
        np.testing.assert_allclose(K.pose_to_matrix(r.tcp_pose), K.pose_to_matrix(pose), atol=1e-6)
    assert [w.source.split()[-1] for w in got] == ["7", "9", "10"]


def test_import_count_mismatch_and_unresolvable_targets_are_clear_errors(tmp_path):
    ws = tiny_ws(tmp_path, 3)
    q = flat.waypoints()[0][0]
    path = tmp_path / "short.script"
    path.write_text(f"movej([{_csv(q)}])\nmovej([{_csv(q + 0.1)}])\n")
    with pytest.raises(ConfigError, match="2 movej/movel targets but .* 3 regions"):
        wp.import_urscript(path, load_workspace_part(ws, 1))
    path.write_text("movej(home_q)\n")
    with pytest.raises(ConfigError, match="line 1: cannot resolve target 'home_q'"):
        wp.import_urscript(path, load_workspace_part(ws, 1))
    assert load_workspace_part(ws, 1).regions[0].waypoint == tuple(round(v, 7) for v in flat.waypoints()[0][0])


def test_validation_joint_limits_missing_and_duplicates(tmp_path):
    ws = tiny_ws(tmp_path, 3)
    part = load_workspace_part(ws, 1)
    assert wp.problems(part) == []
    q = list(part.regions[0].waypoint)
    with pytest.raises(ConfigError, match="joint 2 = 7.0000 rad"):
        wp.write(part, [wp.Waypoint(tuple(q[:1] + [7.0] + q[2:]))])
    with edit_toml(ws.part_toml(1)) as doc:
        del doc["region"][1]["waypoint"]
        doc["region"][2]["waypoint"] = doc["region"][0]["waypoint"]
    part = load_workspace_part(ws, 1)
    probs = wp.problems(part)
    assert any("1 of 3 regions have no waypoint (region 2)" in p for p in probs)
    assert any("region 3: same waypoint as region 1" in p for p in probs)
    with pytest.raises(ConfigError, match="part.toml: key 'region.waypoint'"):
        wp.check(part)
    r = CliRunner().invoke(app, ["waypoints", "validate", "--part", "1", "-w", str(ws.root)])
    assert r.exit_code == 2
    # The capture planner refuses the same part.
    from imgpipe.capture import engine as capture

    with pytest.raises(ConfigError, match="no waypoint"):
        capture.plan_capture(ws, 1)


def test_show_table_in_degrees_and_mm(tmp_path):
    ws = tiny_ws(tmp_path, 2)
    rows = wp.table_rows(load_workspace_part(ws, 1))
    q, pose = flat.waypoints()[1]
    assert rows[1]["joints_deg"] == [round(math.degrees(v), 2) for v in q]
    assert rows[1]["tcp_mm"] == [round(1000 * v, 1) for v in pose[:3]]
    r = CliRunner().invoke(app, ["waypoints", "show", "--part", "1", "--json", "-w", str(ws.root)])
    assert r.exit_code == 0 and '"region":2' in r.stdout


def test_the_flat_demo_part_is_what_the_generator_makes_and_is_replayable(tmp_path):
    # The shipped demo (the repository root) is the mesh scene: tests/demo/test_demo_twin.py checks it.
    from imgpipe.imageio import read_image

    ws = demo.write_workspace(tmp_path, scene="flat")
    cell = load_workspace_cell(ws)
    assert (cell.camera, cell.robot) == ("sim", "sim")
    part = load_workspace_part(ws, 1)
    assert len(part.regions) == 23 and wp.problems(part) == []
    assert {r.mask.kind for r in part.regions} == {"rect", "circle", "polygon", "image"}
    centre = np.array(flat.PART_CENTRE_M)
    for r, (q, pose) in zip(part.regions, flat.waypoints()):
        np.testing.assert_allclose(r.waypoint, q, atol=1e-7)  # committed numbers = the generator's
        T = K.fk(r.waypoint)
        np.testing.assert_allclose(T, K.pose_to_matrix(r.tcp_pose), atol=1e-6)
        # The camera looks along the surface normal: its optical axis (tool +z) passes through the
        # vane's cylinder axis (radius 250 mm below the surface), 300 + 250 mm away.
        z, p = T[:3, 2], T[:3, 3]
        axis_point = centre + np.array([0.0, p[1] - centre[1], -0.25])
        along = p + 0.55 * z
        assert np.linalg.norm(along - axis_point) < 1e-6
        if r.mask.kind == "image":
            m = read_image(r.mask.path, allow_gray=True)
            assert m.full_size == (6240, 4160) and set(np.unique(m.image)) <= {0, 255}
            assert r.mask.path.stat().st_size < 100_000
