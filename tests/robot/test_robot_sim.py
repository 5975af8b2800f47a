"""Simulated UR5e: repeatability statistics, timing, faults, freedrive, make_robot."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from imgpipe.config import Cell, ConfigError, SimRobotOptions, load_cell
from imgpipe.robot import RobotFault, make_robot
from imgpipe.robot import kinematics as K
from imgpipe.robot.base import Robot
from imgpipe.robot.sim import SimRobot

QA = np.array([0.1, -1.4, 1.5, -1.6, -1.5, 0.2])
QB = np.array([-0.3, -1.2, 1.3, -1.8, -1.6, 0.5])
TOOL = K.pose_to_matrix([0.0, 0.05, 0.12, 0.0, 0.0, 0.0])  # camera 12 cm out, 5 cm off axis
V, A = 0.25, 0.5


def _errors(robot: SimRobot, n: int) -> np.ndarray:
    """Tool-frame landing errors (mm, deg) over n moves, from the public poses only."""
    out = []
    for i in range(n):
        robot.move_joints(QA if i % 2 else QB, speed=V, accel=A)
        Tn = K.pose_to_matrix(robot.nominal_tcp())
        Ta = K.pose_to_matrix(robot.tcp_pose())
        D = np.linalg.inv(Tn) @ Ta
        out.append(np.r_[D[:3, 3] * 1000, np.degrees(Rotation.from_matrix(D[:3, :3]).as_rotvec())])
    return np.array(out)


def test_is_a_robot():
    r = SimRobot()
    assert isinstance(r, Robot)
    assert r.backend == "sim" and r.is_real is False


@pytest.mark.parametrize("source", ["gripper", "arm"])
def test_repeatability_statistics(source):
    mm, deg = (1.5, 1.0, 0.3), (0.05, 0.1, 0.8)
    opts = SimRobotOptions(seed=7, repeatability_mm=mm, repeatability_deg=deg, error_source=source)
    n = 2000 if source == "gripper" else 200
    with SimRobot(opts, tool=TOOL) as r:
        e = _errors(r, n)
    sigma = np.r_[mm, deg]
    # Mean within 4 standard errors of 0; std within 4 standard errors of the configured sigma.
    assert np.all(np.abs(e.mean(axis=0)) < 4 * sigma / np.sqrt(n))
    assert np.all(np.abs(e.std(axis=0, ddof=1) - sigma) < 4 * sigma / np.sqrt(2 * n))


def test_error_source_gripper_vs_arm():
    opts = SimRobotOptions(seed=3, error_source="gripper")
    with SimRobot(opts, tool=TOOL) as r:
        r.move_joints(QA, speed=V, accel=A)
        np.testing.assert_array_equal(r.joints(), QA)  # the arm arrives; the part slipped
        assert np.linalg.norm(r.tcp_pose()[:3] - r.nominal_tcp()[:3]) > 1e-5
    with SimRobot(opts.model_copy(update={"error_source": "arm"}), tool=TOOL) as r:
        r.move_joints(QA, speed=V, accel=A)
        q = r.joints()
        # Actual joints reproduce the actual pose and are the branch nearest the command.
        np.testing.assert_allclose(K.fk(q, tool=TOOL), K.pose_to_matrix(r.tcp_pose()), atol=1e-9)
        assert 1e-6 < np.max(np.abs(q - QA)) < 0.1
        np.testing.assert_allclose(r.commanded_joints(), QA)


def test_seeded_and_zero_error():
    def run(seed):
        with SimRobot(SimRobotOptions(seed=seed)) as r:
            r.move_joints(QA, speed=V, accel=A)
            return r.tcp_pose()

    np.testing.assert_array_equal(run(1), run(1))
    assert np.max(np.abs(run(1) - run(2))) > 1e-6
    with SimRobot(SimRobotOptions(repeatability_mm=(0, 0, 0), repeatability_deg=(0, 0, 0)), tool=TOOL) as r:
        r.move_joints(QB, speed=V, accel=A)
        np.testing.assert_allclose(K.pose_to_matrix(r.tcp_pose()), K.fk(QB, tool=TOOL), atol=1e-12)
        np.testing.assert_allclose(r.tcp_pose(), r.nominal_tcp(), atol=1e-12)


def test_move_timing_uses_trapezoid_and_time_scale():
    slept = []
    start = (0.0, -1.5708, 1.5708, -1.5708, -1.5708, 0.0)
    opts = SimRobotOptions(time_scale=0.5, start_joints=start)
    with SimRobot(opts, sleep=slept.append) as r:
        target = np.array(start) + [1.0, 0.2, -0.3, 0, 0, 0]  # leading joint travels 1 rad
        r.move_joints(target, speed=V, accel=A)
        # 1 rad at 0.25 rad/s, 0.5 rad/s^2: two 0.5 s ramps + 3.5 s cruise = 4.5 s.
        assert r.last_move_s == pytest.approx(4.5)
        assert slept == [pytest.approx(2.25)]
        r.move_joints(target, speed=V, accel=A)  # no travel
        assert r.last_move_s == 0.0
        assert r.total_move_s == pytest.approx(4.5)
    slept.clear()
    with SimRobot(SimRobotOptions(time_scale=0.0), sleep=slept.append) as r:
        r.move_joints(QA, speed=V, accel=A)
        assert slept == [] and r.last_move_s > 0


def test_protective_stop_injection():
    opts = SimRobotOptions(faults={"protective_stop": [1]})
    with SimRobot(opts) as r:
        r.move_joints(QA, speed=V, accel=A)
        with pytest.raises(RobotFault) as ei:
            r.move_joints(QB, speed=V, accel=A)
        assert ei.value.kind == "protective_stop"
        assert "unlock" in str(ei.value) and "pendant" in str(ei.value)
        # Halted halfway along the path.
        np.testing.assert_allclose(r.joints(), 0.5 * (QA + QB))
        st = r.state()
        assert not st.ok and st.protective_stop
        with pytest.raises(RobotFault) as ei:
            r.check()
        assert ei.value.kind == "protective_stop"
        with pytest.raises(RobotFault):
            r.move_joints(QB, speed=V, accel=A)  # stays stopped
        r.unlock_protective_stop()
        assert r.state().ok
        r.move_joints(QB, speed=V, accel=A)
        np.testing.assert_allclose(r.commanded_joints(), QB)


def test_connection_lost_injection_then_reconnect():
    with SimRobot(SimRobotOptions(faults={"connection_lost": [0]})) as r:
        q0 = r.joints()
        with pytest.raises(RobotFault) as ei:
            r.move_joints(QA, speed=V, accel=A)
        assert ei.value.kind == "connection_lost"
        with pytest.raises(RobotFault):
            r.joints()
        assert not r.state().ok
        r.connect()
        np.testing.assert_array_equal(r.joints(), q0)  # the move never started
        r.move_joints(QA, speed=V, accel=A)
        np.testing.assert_allclose(r.joints(), QA)


@pytest.mark.parametrize("fault,clear", [("emergency_stop", "release_emergency_stop"), ("not_remote", None)])
def test_other_injected_faults(fault, clear):
    with SimRobot(SimRobotOptions(faults={fault: [0]})) as r:
        with pytest.raises(RobotFault) as ei:
            r.move_joints(QA, speed=V, accel=A)
        assert ei.value.kind == fault
        assert not r.state().ok
        if clear:
            getattr(r, clear)()
        else:
            r.set_remote_control(True)
        r.move_joints(QA, speed=V, accel=A)


def test_freedrive_push():
    with SimRobot(SimRobotOptions(), tool=TOOL) as r:
        with pytest.raises(RobotFault):
            r.push_to(QA)
        r.freedrive(True)
        r.push_to(QB)
        np.testing.assert_array_equal(r.joints(), QB)
        np.testing.assert_allclose(K.pose_to_matrix(r.tcp_pose()), K.fk(QB, tool=TOOL), atol=1e-12)
        with pytest.raises(RobotFault) as ei:
            r.move_joints(QA, speed=V, accel=A)
        assert ei.value.kind == "freedrive"
        r.freedrive(False)
        r.move_joints(QA, speed=V, accel=A)


def test_bad_targets_rejected_without_counting_a_move():
    with SimRobot(SimRobotOptions(faults={"protective_stop": [0]})) as r:
        bad = QA.copy()
        bad[2] = 7.0
        with pytest.raises(RobotFault) as ei:
            r.move_joints(bad, speed=V, accel=A)
        assert ei.value.kind == "limits" and "joint 3" in str(ei.value)
        with pytest.raises(RobotFault):
            r.move_joints(QA[:5], speed=V, accel=A)
        assert r.moves == 0
        with pytest.raises(RobotFault) as ei:
            r.move_joints(QA, speed=V, accel=A)  # the first real move gets the injected stop
        assert ei.value.kind == "protective_stop"


def test_move_tcp_reaches_pose():
    with SimRobot(SimRobotOptions(repeatability_mm=(0, 0, 0), repeatability_deg=(0, 0, 0)), tool=TOOL) as r:
        r.move_joints(QA, speed=V, accel=A)
        target = K.fk(QB, tool=TOOL)
        r.move_tcp(K.matrix_to_pose(target), speed=0.1, accel=0.5)
        np.testing.assert_allclose(K.pose_to_matrix(r.tcp_pose()), target, atol=1e-9)
        np.testing.assert_allclose(r.joints(), QB, atol=1e-9)  # IK branch nearest QA is QB's


def test_make_robot_sim(tmp_path):
    p = tmp_path / "cell.toml"
    p.write_text(
        'camera = "sim"\nrobot = "sim"\n[sim_robot]\nseed = 5\n[motion]\ntcp_offset = [0, 0.05, 0.12, 0, 0, 0]\n'
    )
    cell = load_cell(p)
    r = make_robot(cell)
    assert isinstance(r, SimRobot) and not r.is_real
    assert "seed 5" in r.describe()
    r.move_joints(QA, speed=V, accel=A)
    np.testing.assert_allclose(K.pose_to_matrix(r.nominal_tcp()), K.fk(QA, tool=TOOL), atol=1e-12)


def test_unknown_fault_name_is_a_config_error(tmp_path):
    p = tmp_path / "cell.toml"
    p.write_text('camera = "sim"\nrobot = "sim"\n[sim_robot]\nfaults = {protective = [1]}\n')
    with pytest.raises(ConfigError) as ei:
        load_cell(p)
    assert "sim_robot.faults" in str(ei.value) and "protective_stop" in str(ei.value)
    with pytest.raises(ValueError):
        Cell(camera="sim", robot="sim", sim_robot={"repeatability_mm": (-1, 0, 0)})
