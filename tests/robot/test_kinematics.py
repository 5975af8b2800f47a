"""UR5e kinematics against independent geometry and round trips."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from imgpipe.robot import kinematics as K

# UR's published UR5e DH values (universal-robots.com, "Parameters for calculations of kinematics and dynamics").
D1, A2, A3, D4, D5, D6 = 0.1625, -0.425, -0.3922, 0.1333, 0.0997, 0.0996


def _wrapdiff(a, b):
    return np.abs((np.asarray(a) - np.asarray(b) + np.pi) % (2 * np.pi) - np.pi)


def _poe_fk(q):
    """Product-of-exponentials FK from the zero-pose geometry, written without DH.

    At q = 0 the UR5e lies stretched along base -x: joint 1 vertical at the origin,
    joints 2-4 horizontal along -y at height d1, the wrist-2 axis pointing down
    at y = -d4, the wrist-3 axis along -y at height d1 - d5; tool0 is d6 further out.
    """
    x = A2 + A3
    axes = [
        ((0, 0, 1), (0, 0, 0)),
        ((0, -1, 0), (0, 0, D1)),
        ((0, -1, 0), (A2, 0, D1)),
        ((0, -1, 0), (x, 0, D1)),
        ((0, 0, -1), (x, -D4, D1)),
        ((0, -1, 0), (x, -D4, D1 - D5)),
    ]
    M = np.eye(4)
    M[:3, :3] = Rotation.from_euler("x", 90, degrees=True).as_matrix()  # tool0 z along base -y
    M[:3, 3] = (x, -D4 - D6, D1 - D5)
    T = np.eye(4)
    for (w, p), th in zip(axes, q):
        R = Rotation.from_rotvec(np.array(w, float) * th).as_matrix()
        E = np.eye(4)
        E[:3, :3] = R
        E[:3, 3] = (np.eye(3) - R) @ np.array(p, float)
        T = T @ E
    return T @ M


def test_dh_table_is_ur5e():
    assert K.UR5E_DH.d == (D1, 0.0, 0.0, D4, D5, D6)
    assert K.UR5E_DH.a == (0.0, A2, A3, 0.0, 0.0, 0.0)
    assert np.allclose(K.UR5E_DH.alpha, [np.pi / 2, 0, 0, np.pi / 2, -np.pi / 2, 0])
    assert np.allclose(K.JOINT_LIMITS, [[-2 * np.pi, 2 * np.pi]] * 6)


def test_fk_zero_pose():
    T = K.fk(np.zeros(6))
    np.testing.assert_allclose(T[:3, 3], [-0.8172, -0.2329, 0.0628], atol=1e-12)
    # tool0 z points along base -y, x along base +x.
    np.testing.assert_allclose(T[:3, 2], [0, -1, 0], atol=1e-12)
    np.testing.assert_allclose(T[:3, 0], [1, 0, 0], atol=1e-12)


def test_fk_upright_pose():
    # Shoulder -90 deg, wrist1 -90 deg: arm straight up, flange pointing along -y.
    T = K.fk([0, -np.pi / 2, 0, -np.pi / 2, 0, 0])
    np.testing.assert_allclose(T[:3, 3], [0.0, -(D4 + D6), D1 - A2 - A3 + D5], atol=1e-12)
    np.testing.assert_allclose(T[:3, 2], [0, -1, 0], atol=1e-12)


def test_fk_matches_product_of_exponentials():
    rng = np.random.default_rng(1)
    Q = rng.uniform(-2 * np.pi, 2 * np.pi, size=(300, 6))
    T = K.fk(Q)  # batched
    assert T.shape == (300, 4, 4)
    for q, Tq in zip(Q, T):
        np.testing.assert_allclose(Tq, _poe_fk(q), atol=1e-12)


def test_link_frames_end_at_fk():
    q = np.array([0.4, -1.2, 1.0, -0.3, 1.1, 2.0])
    F = K.link_frames(q)
    assert F.shape == (7, 4, 4)
    np.testing.assert_allclose(F[0], np.eye(4))
    np.testing.assert_allclose(F[6], K.fk(q), atol=1e-15)
    # Elbow (frame 2) sits |a2| from the shoulder (frame 1).
    assert np.linalg.norm(F[2, :3, 3] - F[1, :3, 3]) == pytest.approx(abs(A2), abs=1e-12)


def test_ik_round_trip_random():
    rng = np.random.default_rng(2)
    counts = []
    for _ in range(600):
        q = rng.uniform(-np.pi, np.pi, 6)
        T = K.fk(q)
        Q = K.ik(T)
        counts.append(len(Q))
        assert 1 <= len(Q) <= 8
        err = np.abs(K.fk(Q) - T).reshape(len(Q), -1).max(axis=1)
        assert err.max() < 1e-9
        assert np.min(_wrapdiff(Q, q).max(axis=1)) < 1e-9
        assert np.all(np.abs(Q) <= np.pi + 1e-12)
        # Solutions are distinct.
        for i in range(len(Q)):
            for j in range(i + 1, len(Q)):
                assert _wrapdiff(Q[i], Q[j]).max() > 1e-9
    assert max(counts) == 8  # generic poses have all eight branches


def test_ik_q_near_picks_the_commanded_branch_and_turn():
    rng = np.random.default_rng(3)
    for _ in range(200):
        q = rng.uniform(-2 * np.pi + 0.01, 2 * np.pi - 0.01, 6)
        T = K.fk(q)
        near = q + rng.normal(0, 0.01, 6)
        Q = K.ik(T, q_near=near)
        np.testing.assert_allclose(Q[0], q, atol=1e-9)
        assert np.all(K.within_limits(Q))
        best = K.ik_nearest(T, near)
        np.testing.assert_allclose(best, q, atol=1e-9)
        # Sorted by distance to q_near.
        d = np.linalg.norm(Q - near, axis=1)
        assert np.all(np.diff(d) >= 0)


def test_ik_wrist_singularity():
    q = np.array([0.3, -1.0, 0.8, -0.5, 0.0, 0.2])
    T = K.fk(q)
    Q = K.ik(T, q_near=q)
    assert len(Q)
    np.testing.assert_allclose(K.fk(Q[0]), T, atol=1e-9)
    np.testing.assert_allclose(Q[0], q, atol=1e-6)


def test_ik_out_of_reach_is_empty():
    T = np.eye(4)
    T[:3, 3] = (1.5, 0.0, 0.3)  # reach of a UR5e is ~0.85 m
    assert K.ik(T).shape == (0, 6)
    T[:3, 3] = (0.0, 0.0, 0.0)  # inside the shoulder offset cylinder
    assert K.ik(T).shape == (0, 6)


def test_tool_offset():
    tool = K.pose_to_matrix([0.01, -0.02, 0.15, 0.1, 0.0, 0.2])
    q = np.array([0.2, -1.3, 1.4, -1.6, -1.5, 0.3])
    T = K.fk(q, tool=tool)
    np.testing.assert_allclose(T, K.fk(q) @ tool, atol=1e-15)
    np.testing.assert_allclose(K.fk(q, tool=K.matrix_to_pose(tool)), T, atol=1e-12)
    Q = K.ik(T, tool=tool, q_near=q)
    np.testing.assert_allclose(Q[0], q, atol=1e-9)
    # The tool point really is 0.15 m along tool0 z (plus x/y).
    p_tool = K.fk(q)[:3, :3] @ [0.01, -0.02, 0.15] + K.fk(q)[:3, 3]
    np.testing.assert_allclose(T[:3, 3], p_tool, atol=1e-15)


def test_pose_matrix_round_trip_and_convention():
    T = K.pose_to_matrix([0.1, 0.2, 0.3, 0, 0, np.pi / 2])
    np.testing.assert_allclose(T[:3, :3] @ [1, 0, 0], [0, 1, 0], atol=1e-15)
    np.testing.assert_allclose(T[:3, 3], [0.1, 0.2, 0.3])
    rng = np.random.default_rng(4)
    P = np.hstack([rng.uniform(-1, 1, (100, 3)), Rotation.random(100, random_state=5).as_rotvec()])
    back = K.matrix_to_pose(K.pose_to_matrix(P))
    np.testing.assert_allclose(back, P, atol=1e-12)
    assert np.all(np.linalg.norm(back[:, 3:], axis=1) <= np.pi + 1e-12)
    with pytest.raises(ValueError):
        K.pose_to_matrix([1, 2, 3])


def test_jacobian_matches_finite_differences():
    q = np.array([0.5, -1.1, 1.3, -0.7, 0.9, -0.4])
    J = K.jacobian(q)
    h = 1e-6
    T0 = K.fk(q)
    for i in range(6):
        dq = np.zeros(6)
        dq[i] = h
        T1 = K.fk(q + dq)
        v = (T1[:3, 3] - T0[:3, 3]) / h
        w = Rotation.from_matrix(T1[:3, :3] @ T0[:3, :3].T).as_rotvec() / h
        np.testing.assert_allclose(J[:3, i], v, atol=1e-5)
        np.testing.assert_allclose(J[3:, i], w, atol=1e-5)


def test_joint_move_time_trapezoid_and_triangle():
    q0 = np.zeros(6)
    # 1 rad at 0.25 rad/s, 0.5 rad/s^2: 0.5 s ramps (0.0625 rad each) + 3.5 s cruise.
    q1 = np.array([0.2, -1.0, 0.5, 0, 0, 0])
    assert K.joint_move_time(q0, q1, 0.25, 0.5) == pytest.approx(4.5)
    # 0.01 rad never reaches 0.25 rad/s: t = 2 sqrt(d / a).
    assert K.joint_move_time(q0, [0, 0, 0, 0, 0.01, 0], 0.25, 0.5) == pytest.approx(2 * math.sqrt(0.02))
    # Continuous where the profiles meet (d = v^2 / a).
    d = 0.25**2 / 0.5
    a = K.joint_move_time(q0, [d - 1e-12, 0, 0, 0, 0, 0], 0.25, 0.5)
    b = K.joint_move_time(q0, [d + 1e-12, 0, 0, 0, 0, 0], 0.25, 0.5)
    assert a == pytest.approx(b, abs=1e-9)
    assert K.joint_move_time(q1, q1, 0.25, 0.5) == 0.0
    with pytest.raises(ValueError):
        K.joint_move_time(q0, q1, 0.0, 0.5)
