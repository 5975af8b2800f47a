"""UR5e kinematics: forward, analytic inverse, pose conversions, move timing.

Pure functions, numpy in and out, no I/O.

Frames and units
----------------
- Joint angles ``q``: rad, shape (6,) (or (..., 6) where noted), UR order
  base, shoulder, elbow, wrist 1, wrist 2, wrist 3.
- Transforms: 4x4 homogeneous matrices, translation in m.
- ``fk(q)`` is base -> tool0 (the flange), the frame UR's controller reports
  as the TCP when the TCP offset is zero. A ``tool`` offset (tool0 -> TCP,
  4x4 or a UR pose) moves that to the camera TCP.
- UR poses: ``[x, y, z, rx, ry, rz]``: m and a rotation vector (axis * angle,
  rad), the convention of ``getActualTCPPose`` / ``moveL``.

The DH table is Universal Robots' own ("Parameters for calculations of
kinematics and dynamics", UR5e), standard (distal) DH:
``A_i = Rz(theta_i) Tz(d_i) Tx(a_i) Rx(alpha_i)``.
The inverse is the closed form for UR arms (three parallel middle axes,
offset wrist): up to 8 solutions, shoulder left/right x wrist up/down x
elbow up/down (K. P. Hawkins, "Analytic inverse kinematics for the
Universal Robots UR-5/UR-10 arms", 2013).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Optional, Sequence, Union

import numpy as np
from scipy.spatial.transform import Rotation

__all__ = [
    "DH",
    "UR5E_DH",
    "JOINT_LIMITS",
    "dh_transform",
    "fk",
    "link_frames",
    "ik",
    "ik_nearest",
    "jacobian",
    "pose_to_matrix",
    "matrix_to_pose",
    "as_matrix",
    "within_limits",
    "check_joint_target",
    "wrap_near",
    "joint_move_time",
]

ArrayLike = Union[np.ndarray, Sequence[float]]


@dataclass(frozen=True)
class DH:
    """Standard DH parameters of a 6-axis UR arm: ``a``, ``d`` in m, ``alpha`` in rad."""

    a: tuple[float, float, float, float, float, float]
    d: tuple[float, float, float, float, float, float]
    alpha: tuple[float, float, float, float, float, float]


#: UR5e, from Universal Robots' published DH table.
UR5E_DH = DH(
    a=(0.0, -0.425, -0.3922, 0.0, 0.0, 0.0),
    d=(0.1625, 0.0, 0.0, 0.1333, 0.0997, 0.0996),
    alpha=(math.pi / 2, 0.0, 0.0, math.pi / 2, -math.pi / 2, 0.0),
)

#: Joint limits, rad, shape (6, 2) [low, high]: every UR5e joint turns +-360 deg.
#: (The elbow is further limited by self-collision in practice, about +-180 deg.)
JOINT_LIMITS = np.array([[-2 * math.pi, 2 * math.pi]] * 6)
JOINT_LIMITS.setflags(write=False)

_TWO_PI = 2 * math.pi
# Round-off margin for acos/asin arguments that land just outside [-1, 1].
_EPS_ARG = 1e-9
# sin(theta5) below this: wrist singularity (axes 4 and 6 aligned), theta6 is free.
# (acos near 1 loses half the digits, so the closed form is noisy there; Newton polishes.)
_EPS_SING = 1e-7


def dh_transform(theta: ArrayLike, d: float, a: float, alpha: float) -> np.ndarray:
    """One DH link transform ``Rz(theta) Tz(d) Tx(a) Rx(alpha)``.

    Parameters
    ----------
    theta : joint angle(s), rad, any shape ``S``.
    d, a : link offset and length, m.
    alpha : link twist, rad.

    Returns
    -------
    np.ndarray, shape ``S + (4, 4)``.
    """
    ca, sa = math.cos(alpha), math.sin(alpha)
    if isinstance(theta, (float, int)):  # one joint (the closed-form IK): Python floats, ~4x numpy's path
        ct, st = math.cos(theta), math.sin(theta)
        return np.array([[ct, -st * ca, st * sa, a * ct], [st, ct * ca, -ct * sa, a * st], [0.0, sa, ca, d],
                         [0.0, 0.0, 0.0, 1.0]])
    th = np.asarray(theta, dtype=float)
    ct, st = np.cos(th), np.sin(th)
    T = np.zeros(th.shape + (4, 4))
    T[..., 0, 0] = ct
    T[..., 0, 1] = -st * ca
    T[..., 0, 2] = st * sa
    T[..., 0, 3] = a * ct
    T[..., 1, 0] = st
    T[..., 1, 1] = ct * ca
    T[..., 1, 2] = -ct * sa
    T[..., 1, 3] = a * st
    T[..., 2, 1] = sa
    T[..., 2, 2] = ca
    T[..., 2, 3] = d
    T[..., 3, 3] = 1.0
    return T


def _inv(T: np.ndarray) -> np.ndarray:
    """Inverse of rigid transform(s) (..., 4, 4)."""
    R = T[..., :3, :3]
    t = T[..., :3, 3]
    out = np.zeros_like(T)
    Rt = np.swapaxes(R, -1, -2)
    out[..., :3, :3] = Rt
    out[..., :3, 3] = -np.einsum("...ij,...j->...i", Rt, t)
    out[..., 3, 3] = 1.0
    return out


def pose_to_matrix(pose: ArrayLike) -> np.ndarray:
    """UR pose ``[x, y, z, rx, ry, rz]`` (m, rotation vector rad) -> 4x4.

    Accepts shape (6,) or (n, 6) (returns (4, 4) or (n, 4, 4)).
    """
    p = np.asarray(pose, dtype=float)
    if p.shape[-1] != 6:
        raise ValueError(f"a UR pose has 6 values [x, y, z, rx, ry, rz]; got shape {p.shape}")
    flat = p.reshape(-1, 6)
    T = np.zeros((flat.shape[0], 4, 4))
    T[:, :3, :3] = Rotation.from_rotvec(flat[:, 3:]).as_matrix()
    T[:, :3, 3] = flat[:, :3]
    T[:, 3, 3] = 1.0
    return T.reshape(p.shape[:-1] + (4, 4))


def matrix_to_pose(T: np.ndarray) -> np.ndarray:
    """4x4 (or (n, 4, 4)) -> UR pose ``[x, y, z, rx, ry, rz]`` (m, rad).

    The rotation vector has angle in [0, pi], as UR's controller reports it.
    """
    M = np.asarray(T, dtype=float)
    if M.shape[-2:] != (4, 4):
        raise ValueError(f"expected a 4x4 transform; got shape {M.shape}")
    flat = M.reshape(-1, 4, 4)
    out = np.empty((flat.shape[0], 6))
    out[:, :3] = flat[:, :3, 3]
    out[:, 3:] = Rotation.from_matrix(flat[:, :3, :3]).as_rotvec()
    return out.reshape(M.shape[:-2] + (6,))


def as_matrix(tool: Optional[ArrayLike]) -> np.ndarray:
    """A tool offset given as None (identity), a UR pose (6,) or a 4x4 -> 4x4."""
    if tool is None:
        return np.eye(4)
    t = np.asarray(tool, dtype=float)
    if t.shape == (4, 4):
        return t
    if t.shape == (6,):
        return pose_to_matrix(t)
    raise ValueError(f"tool offset must be a 4x4 transform or a UR pose [x,y,z,rx,ry,rz]; got shape {t.shape}")


def link_frames(q: ArrayLike, dh: DH = UR5E_DH) -> np.ndarray:
    """Base -> frame i for i = 0..6 (frame 0 = base, frame 6 = tool0).

    Parameters
    ----------
    q : joint angles, rad, shape (..., 6).

    Returns
    -------
    np.ndarray, shape (..., 7, 4, 4); translations in m (joint/link origins,
    e.g. for a coarse collision check).
    """
    q = np.asarray(q, dtype=float)
    if q.shape[-1] != 6:
        raise ValueError(f"expected 6 joint angles; got shape {q.shape}")
    frames = np.empty(q.shape[:-1] + (7, 4, 4))
    T = np.broadcast_to(np.eye(4), q.shape[:-1] + (4, 4)).copy()
    frames[..., 0, :, :] = T
    for i in range(6):
        T = T @ dh_transform(q[..., i], dh.d[i], dh.a[i], dh.alpha[i])
        frames[..., i + 1, :, :] = T
    return frames


def fk(q: ArrayLike, *, tool: Optional[ArrayLike] = None, dh: DH = UR5E_DH) -> np.ndarray:
    """Forward kinematics: base -> tool0 (or -> TCP with ``tool``).

    Parameters
    ----------
    q : joint angles, rad, shape (6,) or (n, 6).
    tool : tool0 -> TCP offset (4x4 or UR pose), e.g. the camera's optical
        centre with +z along the optical axis. None: tool0.

    Returns
    -------
    np.ndarray, (4, 4) or (n, 4, 4); m.
    """
    T = link_frames(q, dh)[..., 6, :, :]
    if tool is not None:
        T = T @ as_matrix(tool)
    return T


def wrap_near(q: ArrayLike, q_near: ArrayLike, limits: np.ndarray = JOINT_LIMITS) -> np.ndarray:
    """Shift each angle by a multiple of 2*pi to be nearest ``q_near``, staying within ``limits``.

    Parameters
    ----------
    q : joint angles, rad, shape (..., 6).
    q_near : reference joint angles, rad, shape (6,).

    Returns
    -------
    np.ndarray like ``q``. Angles with no 2*pi-equivalent inside the limits are returned
    as the in-range equivalent closest to ``q_near``'s side or left unchanged (check with
    :func:`within_limits`).
    """
    q = np.asarray(q, dtype=float)
    ref = np.asarray(q_near, dtype=float)
    k = np.round((ref - q) / _TWO_PI)
    out = q + k * _TWO_PI
    lo, hi = limits[:, 0], limits[:, 1]
    # If the nearest copy is outside the limits, step one turn back inside.
    out = np.where(out > hi, out - _TWO_PI, out)
    out = np.where(out < lo, out + _TWO_PI, out)
    return out


def within_limits(q: ArrayLike, limits: np.ndarray = JOINT_LIMITS, tol: float = 1e-12) -> np.ndarray:
    """True where every joint of ``q`` (..., 6) is within ``limits`` (rad)."""
    q = np.asarray(q, dtype=float)
    return np.all((q >= limits[:, 0] - tol) & (q <= limits[:, 1] + tol), axis=-1)


def check_joint_target(q: ArrayLike, limits: np.ndarray = JOINT_LIMITS) -> np.ndarray:
    """Validate a joint target: 6 finite angles (rad) within ``limits``.

    Returns the target as a float array (6,); raises ValueError naming the bad joint.
    """
    try:
        arr = np.asarray(q, dtype=float)
    except (TypeError, ValueError):
        raise ValueError(f"joint target {q!r} is not 6 numbers (rad)") from None
    if arr.shape != (6,):
        raise ValueError(f"joint target needs 6 angles q1..q6 (rad); got shape {arr.shape}")
    for i, v in enumerate(arr):
        if not math.isfinite(v) or v < limits[i, 0] or v > limits[i, 1]:
            raise ValueError(
                f"joint {i + 1} = {v} rad is outside the limits [{limits[i, 0]:.4f}, {limits[i, 1]:.4f}] rad"
            )
    return arr


def _wrap_pi(x: np.ndarray) -> np.ndarray:
    # (-pi, pi]
    return -((-np.asarray(x) + math.pi) % _TWO_PI - math.pi)


def _acos(x: float) -> Optional[float]:
    if x > 1.0 + _EPS_ARG or x < -1.0 - _EPS_ARG:
        return None
    return math.acos(min(1.0, max(-1.0, x)))


def jacobian(q: ArrayLike, dh: DH = UR5E_DH) -> np.ndarray:
    """Geometric Jacobian (6, 6) of tool0 in the base frame: rows vx, vy, vz (m/rad), wx, wy, wz (rad/rad)."""
    return _frames_jacobian(link_frames(q, dh))


def _frames_jacobian(F: np.ndarray) -> np.ndarray:
    """:func:`jacobian` from :func:`link_frames` ``F`` (..., 7, 4, 4): (..., 6, 6). Joint i turns about z of frame i."""
    z, p = F[..., :6, :3, 2], F[..., :6, :3, 3]
    pe = F[..., 6:7, :3, 3]
    J = np.empty(F.shape[:-3] + (6, 6))
    J[..., :3, :] = np.swapaxes(np.cross(z, pe - p), -1, -2)
    J[..., 3:, :] = np.swapaxes(z, -1, -2)
    return J


def _polish(Q: np.ndarray, T06: np.ndarray, dh: DH, iters: int = 6) -> np.ndarray:
    # Gauss-Newton on the closed-form results (k, 6), all branches at once: removes round-off near
    # singular poses (min-norm steps, so a free joint pair at the wrist singularity stays put). A
    # branch stops when its error is below 1e-14 or its step is not finite or larger than 0.1 rad.
    Q = np.array(Q, dtype=float).reshape(-1, 6)
    live = np.arange(len(Q))
    for _ in range(iters):
        if not len(live):
            break
        F = link_frames(Q[live], dh)
        Tc = F[:, 6]
        dp = T06[:3, 3] - Tc[:, :3, 3]
        dw = Rotation.from_matrix(T06[:3, :3] @ Tc[:, :3, :3].transpose(0, 2, 1)).as_rotvec()
        e = np.concatenate([dp, dw], axis=1)
        todo = np.abs(e).max(axis=1) >= 1e-14
        dq = np.einsum("nij,nj->ni", np.linalg.pinv(_frames_jacobian(F), rcond=1e-10), e)
        todo &= np.isfinite(dq).all(axis=1) & (np.abs(dq).max(axis=1) <= 0.1)
        Q[live[todo]] += dq[todo]
        live = live[todo]
    return Q


def ik(
    T: np.ndarray,
    *,
    tool: Optional[ArrayLike] = None,
    q_near: Optional[ArrayLike] = None,
    limits: np.ndarray = JOINT_LIMITS,
    dh: DH = UR5E_DH,
    tol: float = 1e-7,
) -> np.ndarray:
    """Analytic inverse kinematics: every joint solution reaching ``T``.

    Parameters
    ----------
    T : target 4x4, base -> tool0 (or base -> TCP when ``tool`` is given), m.
    tool : tool0 -> TCP offset (4x4 or UR pose); None: ``T`` is tool0.
    q_near : joint angles, rad (6,). Each solution's angles are moved by multiples
        of 2*pi to the copy nearest ``q_near`` within ``limits``, and solutions are
        sorted by joint-space distance (L2) to ``q_near``. Without it, angles are in
        (-pi, pi] and the order is the analytic branch order.
    limits : (6, 2) rad; solutions outside are dropped.
    tol : a solution is kept only if ``fk`` reproduces ``T`` to this (m, and
        rotation-matrix entries), guarding against numerical trouble near singular poses.

    Returns
    -------
    np.ndarray, shape (k, 6), k in 0..8 (0: out of reach). At a wrist singularity
    (sin q5 = 0) joints 4 and 6 are not unique; q6 is taken from ``q_near`` (or 0).
    """
    T06 = np.asarray(T, dtype=float)
    if T06.shape != (4, 4):
        raise ValueError(f"ik expects one 4x4 transform; got shape {T06.shape}")
    if tool is not None:
        T06 = T06 @ _inv(as_matrix(tool))
    a, d, al = dh.a, dh.d, dh.alpha
    a2, a3 = a[1], a[2]
    d1, d4, d5, d6 = d[0], d[3], d[4], d[5]

    p06 = T06[:3, 3]
    p05 = T06 @ np.array([0.0, 0.0, -d6, 1.0])
    r05 = math.hypot(p05[0], p05[1])
    if r05 < abs(d4):
        return np.zeros((0, 6))
    psi = math.atan2(p05[1], p05[0])
    phi = math.acos(min(1.0, d4 / r05))
    T60 = _inv(T06)
    X60, Y60 = T60[:3, 0], T60[:3, 1]
    q6_free = float(q_near[5]) if q_near is not None else 0.0

    sols: list[list[float]] = []
    for s1 in (1.0, -1.0):
        t1 = psi + s1 * phi + math.pi / 2
        c1, sn1 = math.cos(t1), math.sin(t1)
        c5 = _acos((p06[0] * sn1 - p06[1] * c1 - d4) / d6)
        if c5 is None:
            continue
        for s5 in (1.0, -1.0):
            t5 = s5 * c5
            sn5 = math.sin(t5)
            if abs(sn5) < _EPS_SING:
                t6 = q6_free
            else:
                t6 = math.atan2((-X60[1] * sn1 + Y60[1] * c1) / sn5, (X60[0] * sn1 - Y60[0] * c1) / sn5)
            T01 = dh_transform(t1, d1, a[0], al[0])
            T45 = dh_transform(t5, d5, a[4], al[4])
            T56 = dh_transform(t6, d6, a[5], al[5])
            T14 = _inv(T01) @ T06 @ _inv(T45 @ T56)
            # Joints 2-4 are parallel (about z1): a planar 2-link arm in the x1-y1 plane.
            px, py = T14[0, 3], T14[1, 3]
            r14 = math.hypot(px, py)
            c3 = _acos((r14 * r14 - a2 * a2 - a3 * a3) / (2 * a2 * a3))
            if c3 is None:
                continue
            for s3 in (1.0, -1.0):
                t3 = s3 * c3
                t2 = math.atan2(py, px) - math.atan2(a3 * math.sin(t3), a2 + a3 * math.cos(t3))
                T12 = dh_transform(t2, d[1], a2, al[1])
                T23 = dh_transform(t3, d[2], a3, al[2])
                T34 = _inv(T12 @ T23) @ T14
                t4 = math.atan2(T34[1, 0], T34[0, 0])
                sols.append([t1, t2, t3, t4, t5, t6])

    if not sols:
        return np.zeros((0, 6))
    Q = _wrap_pi(_polish(np.array(sols), T06, dh))
    # Keep only exact solutions (rejects spurious branches at singular poses).
    err = np.abs(fk(Q, dh=dh) - T06).reshape(len(Q), -1).max(axis=1)
    Q = Q[err < tol]
    # Drop duplicates (coincident branches at boundary poses): a branch within 1e-9 rad of a kept one.
    same = np.abs(_wrap_pi(Q[:, None] - Q[None])).max(axis=2) < 1e-9
    keep: list[int] = []
    for i in range(len(Q)):
        if not same[i, keep].any():
            keep.append(i)
    Q = Q[keep].reshape(-1, 6)
    if q_near is not None:
        Q = wrap_near(Q, q_near, limits)
    Q = Q[within_limits(Q, limits)]
    if q_near is not None and len(Q):
        Q = Q[np.argsort(np.linalg.norm(Q - np.asarray(q_near, dtype=float), axis=1), kind="stable")]
    return Q


def ik_nearest(
    T: np.ndarray,
    q_near: ArrayLike,
    *,
    tool: Optional[ArrayLike] = None,
    limits: np.ndarray = JOINT_LIMITS,
    dh: DH = UR5E_DH,
) -> Optional[np.ndarray]:
    """The IK solution closest (joint-space L2, rad) to ``q_near``, or None if unreachable."""
    Q = ik(T, tool=tool, q_near=q_near, limits=limits, dh=dh)
    return Q[0] if len(Q) else None


def joint_move_time(q0: ArrayLike, q1: ArrayLike, speed: float, accel: float) -> float:
    """Duration, s, of a UR-style moveJ from ``q0`` to ``q1`` (rad).

    All joints are synchronised to the one with the largest travel, which follows a
    trapezoidal velocity profile with peak ``speed`` (rad/s) and ``accel`` (rad/s^2);
    a triangular profile when the travel is too short to reach ``speed``.
    """
    if speed <= 0 or accel <= 0:
        raise ValueError(f"speed and accel must be > 0; got {speed} rad/s, {accel} rad/s^2")
    dist = float(np.max(np.abs(np.asarray(q1, dtype=float) - np.asarray(q0, dtype=float))))
    return float(trapezoid_time(dist, speed, accel))


def trapezoid_time(dist, speed: float, accel: float) -> np.ndarray:
    """Time, s, of a trapezoidal velocity profile over ``dist`` (array-like, >= 0) with peak ``speed`` and
    ``accel`` (same length unit: rad for a moveJ's leading joint, mm for a tool move); triangular when
    ``dist < speed^2 / accel``. The profile of :func:`joint_move_time`, which the sim robot moves by, for many
    moves at once (the planner's visiting order)."""
    d = np.asarray(dist, float)
    long = d >= speed * speed / accel
    return np.where(long, d / speed + speed / accel, 2.0 * np.sqrt(np.maximum(d, 0) / accel))
