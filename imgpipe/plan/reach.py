"""Reachability of views with a UR5e: inverse kinematics plus a capsule collision model.

Frames: the part (mesh) frame, mm, is placed in the robot base frame by a
part pose (``[part.pose]`` in part.toml: ``position_mm``, ``rotvec_rad``).
The camera frame has +z along the optical axis (camera toward the surface)
and its origin at the optical centre; the robot TCP is set to that frame
(``tool``: tool0 -> camera). Roll turns the camera about its optical axis; the
circular mask makes every roll equivalent for inspection, so a roll that
avoids a collision or a joint limit is free.

Collision model (coarse, conservative): the arm is capsules between
successive UR5e link origins, the camera a capsule from the flange to the
optical centre. A pose is rejected when a capsule dips below the table
plane (base z = ``table_z_m``), or comes within its radius of a part sample.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from scipy.spatial import cKDTree
from scipy.spatial.transform import Rotation

from imgpipe.robot.kinematics import as_matrix, ik, link_frames, matrix_to_pose

__all__ = ["ReachConfig", "ViewReach", "MoveCheck", "ViewStates", "camera_frames", "part_pose_matrix", "check_reach", "check_moves", "view_states"]


@dataclass(frozen=True)
class ReachConfig:
    """Robot cell geometry for reachability (m, rad)."""

    #: Part pose in the base frame: translation mm, rotation vector rad.
    part_position_mm: tuple[float, float, float] = (500.0, 0.0, 0.0)
    part_rotvec_rad: tuple[float, float, float] = (0.0, 0.0, 0.0)
    #: tool0 -> camera optical centre: UR pose [x, y, z, rx, ry, rz] (m, rad).
    tool: tuple[float, ...] = (0.0, 0.0, 0.15, 0.0, 0.0, 0.0)
    #: Table plane height in the base frame, m (the base stands on it).
    table_z_m: float = 0.0
    link_radius_m: float = 0.05
    camera_radius_m: float = 0.06
    #: Rolls about the optical axis tried when roll 0 fails, rad.
    rolls_rad: tuple[float, ...] = tuple(math.radians(a) for a in (0, 30, -30, 60, -60, 90, -90, 120, -120, 150, -150, 180))
    #: Rolls at which every IK branch is a state of the joint-space ordering (``order_branches``), rad.
    branch_rolls_rad: tuple[float, ...] = tuple(math.radians(a) for a in (0, 60, 120, 180, -120, -60))
    #: Joint configuration that solutions are chosen near (rad): a camera-down pose.
    q_home: tuple[float, ...] = (0.0, -math.pi / 2, math.pi / 2, -math.pi / 2, -math.pi / 2, 0.0)
    #: Joint limits (6, 2) rad; the elbow is kept within +-pi (self-collision), others +-2 pi.
    joint_limits: tuple[tuple[float, float], ...] = ((-2 * math.pi, 2 * math.pi),) * 2 + ((-math.pi, math.pi),) + ((-2 * math.pi, 2 * math.pi),) * 3
    #: The route's moveJ profile, as the robot moves (cell.toml ``[motion]`` speed_rad_s, accel_rad_s2: rad/s,
    #: rad/s^2), and the time at each view, s (settle, expose, download): the visiting order minimises their cycle.
    speed_rad_s: float = 0.25
    accel_rad_s2: float = 0.5
    dwell_s: float = 1.5


@dataclass
class ViewReach:
    reachable: bool
    roll_rad: float
    q: np.ndarray | None
    tcp_pose: np.ndarray  # [x, y, z, rx, ry, rz] m, rad at the chosen (or zero) roll
    reason: str | None  # why roll 0 fails (None when roll 0 works)
    fixed_by_roll: bool = False
    extra: dict = field(default_factory=dict)


def part_pose_matrix(position_mm, rotvec_rad) -> np.ndarray:
    """Part (mesh) frame -> base frame, 4x4 in m."""
    T = np.eye(4)
    T[:3, :3] = Rotation.from_rotvec(np.asarray(rotvec_rad, float)).as_matrix()
    T[:3, 3] = np.asarray(position_mm, float) / 1000.0
    return T


def camera_frames(positions_mm: np.ndarray, directions: np.ndarray, rolls_rad: np.ndarray) -> np.ndarray:
    """Camera frames in the part frame, (n, 4, 4), translations in m.

    +z = optical axis; at roll 0, +x is the part's x axis made perpendicular to
    the axis (y when the axis is along x); roll turns x about +z.
    """
    d = np.asarray(directions, float)
    d = d / np.linalg.norm(d, axis=1, keepdims=True)
    ref = np.where(np.abs(d[:, :1]) < 0.9, np.array([[1.0, 0, 0]]), np.array([[0, 1.0, 0]]))
    x = ref - (ref * d).sum(axis=1, keepdims=True) * d
    x /= np.linalg.norm(x, axis=1, keepdims=True)
    y = np.cross(d, x)
    r = np.asarray(rolls_rad, float)[:, None]
    xr = np.cos(r) * x + np.sin(r) * y
    yr = np.cross(d, xr)
    T = np.zeros((len(d), 4, 4))
    T[:, :3, 0], T[:, :3, 1], T[:, :3, 2] = xr, yr, d
    T[:, :3, 3] = np.asarray(positions_mm, float) / 1000.0
    T[:, 3, 3] = 1.0
    return T


def _segments(q: np.ndarray, tool_T: np.ndarray):
    """Capsule segments (k, 2, 3) in m for one joint solution, and a flag per segment (camera or link)."""
    F = link_frames(q)
    o = F[:, :3, 3]
    cam = (F[6] @ tool_T)[:3, 3]
    # Skip the base column (frame 0 -> 1): it stands on the table.
    segs = np.concatenate([np.stack([o[1:6], o[2:7]], axis=1), np.stack([o[6], cam])[None]])
    return segs, _IS_CAMERA


_IS_CAMERA = np.array([False] * 5 + [True])
_TS = np.linspace(0.0, 1.0, 9)


def _collision(q, tool_T, cfg: ReachConfig, part_tree: cKDTree | None) -> str | None:
    """Why the arm or camera at joints ``q`` collides (the first capsule that does, table before part), or None."""
    segs, is_cam = _segments(q, tool_T)
    a, b = segs[:, 0], segs[:, 1]
    r = np.where(is_cam, cfg.camera_radius_m, cfg.link_radius_m)
    pts = a[:, None, :] + _TS[None, :, None] * (b - a)[:, None, :]  # (segments, 9, 3)
    table = (pts[:, :, 2] < cfg.table_z_m + r[:, None]).any(axis=1)
    part = np.zeros(len(segs), bool)
    n = int(table.argmax()) if table.any() else len(segs)  # capsules after a table hit do not matter
    if part_tree is not None and n:
        # Sample points closer than the segment spacing never miss the capsule.
        bound = r[:n] + np.array([np.linalg.norm(y - x) for x, y in zip(a[:n], b[:n])]) / (len(_TS) - 1) / 2
        # One query for these capsules, up to the largest bound; a capsule with a distance within
        # rounding of its own bound is asked again with that bound, so the answer is cKDTree's.
        d = part_tree.query(pts[:n].reshape(-1, 3), distance_upper_bound=float(bound.max()))[0].reshape(n, -1)
        part[:n] = (d < bound[:, None]).any(axis=1)
        for k in np.flatnonzero((np.abs(d - bound[:, None]) <= 1e-9 * bound[:, None]).any(axis=1)):
            part[k] = np.isfinite(part_tree.query(pts[k], distance_upper_bound=bound[k])[0]).any()
    hit = np.flatnonzero(table | part)
    if len(hit) == 0:
        return None
    k = int(hit[0])
    what = "camera" if is_cam[k] else "arm"
    return f"{what}-table collision" if table[k] else f"{what}-part collision"


def check_reach(
    positions_mm: np.ndarray,
    directions: np.ndarray,
    cfg: ReachConfig,
    *,
    part_points_mm: np.ndarray | None = None,
) -> list[ViewReach]:
    """Check every view: IK within joint limits, no arm/camera collision; try rolls.

    Parameters
    ----------
    positions_mm, directions : views in the part frame (mm, unit axes).
    part_points_mm : part surface samples (part frame, mm) for collision checks.
    """
    Tbp = part_pose_matrix(cfg.part_position_mm, cfg.part_rotvec_rad)
    tool_T = as_matrix(np.asarray(cfg.tool, float))
    limits = np.asarray(cfg.joint_limits, float)
    free_limits = np.array([[-1e9, 1e9]] * 6)
    tree = None
    if part_points_mm is not None and len(part_points_mm):
        pb = (np.asarray(part_points_mm, float) / 1000.0) @ Tbp[:3, :3].T + Tbp[:3, 3]
        tree = cKDTree(pb)
    q_home = np.asarray(cfg.q_home, float)
    out: list[ViewReach] = []
    n = len(positions_mm)
    for i in range(n):
        reason0 = None
        got = None
        for ri, roll in enumerate(cfg.rolls_rad):
            Tpc = camera_frames(positions_mm[i : i + 1], directions[i : i + 1], np.array([roll]))[0]
            Tbc = Tbp @ Tpc
            Q = ik(Tbc, tool=tool_T, q_near=q_home, limits=limits)
            why = None
            if len(Q) == 0:
                why = "joint limits" if len(ik(Tbc, tool=tool_T, q_near=q_home, limits=free_limits)) else "out of reach (no IK solution)"
            else:
                for q in Q:
                    why = _collision(q, tool_T, cfg, tree)
                    if why is None:
                        got = (roll, q, Tbc)
                        break
            if ri == 0:
                reason0 = why
            if got is not None:
                break
        if got is not None:
            roll, q, Tbc = got
            out.append(ViewReach(True, float(roll), q, matrix_to_pose(Tbc), reason0, fixed_by_roll=reason0 is not None))
        else:
            Tbc = Tbp @ camera_frames(positions_mm[i : i + 1], directions[i : i + 1], np.array([0.0]))[0]
            out.append(ViewReach(False, 0.0, None, matrix_to_pose(Tbc), reason0))
    return out


@dataclass(frozen=True)
class MoveCheck:
    """One joint move of the route, checked: ``a`` -> ``b`` are view indices (-1: the home pose).

    ``via_home``: the straight joint move was blocked (``reason``) and the move goes through the
    home pose instead; ``blocked``: neither works (the route needs a manual fix).
    """

    a: int
    b: int
    reason: str | None = None
    via_home: bool = False
    blocked: bool = False


def _move_clear(qa, qb, tool_T, cfg: ReachConfig, tree, step_rad: float) -> str | None:
    """Why the linear joint move qa -> qb (moveJ) collides, sampled every ``step_rad`` of the largest joint; None when clear."""
    n = max(1, int(np.ceil(np.abs(qb - qa).max() / step_rad)))
    for t in np.arange(1, n) / n:
        why = _collision(qa + t * (qb - qa), tool_T, cfg, tree)
        if why is not None:
            return why
    return None


def check_moves(
    joints: np.ndarray,
    order: np.ndarray,
    cfg: ReachConfig,
    *,
    part_points_mm: np.ndarray | None = None,
    step_rad: float = 0.05,
) -> list[MoveCheck]:
    """Collision-check the joint moves of a route home -> views in ``order`` -> home.

    UR moveJ interpolates linearly in joint space; the arm/camera capsules are checked against the
    table and the part's samples (the model of :func:`check_reach`) every ``step_rad`` rad of the
    largest joint's travel. A blocked move is retried through the home pose (``cfg.q_home``).

    Parameters
    ----------
    joints : (n, 6) rad, the joint solution per view (rows for views not in ``order`` are ignored).
    order : view indices in visiting order.
    part_points_mm : part surface samples, part frame, mm.
    """
    Tbp = part_pose_matrix(cfg.part_position_mm, cfg.part_rotvec_rad)
    tool_T = as_matrix(np.asarray(cfg.tool, float))
    tree = None
    if part_points_mm is not None and len(part_points_mm):
        tree = cKDTree((np.asarray(part_points_mm, float) / 1000.0) @ Tbp[:3, :3].T + Tbp[:3, 3])
    home = np.asarray(cfg.q_home, float)
    stops = [-1] + [int(i) for i in order] + [-1]
    q = {-1: home}
    q.update({int(i): np.asarray(joints[i], float) for i in order})
    out = []
    for a, b in zip(stops[:-1], stops[1:]):
        why = _move_clear(q[a], q[b], tool_T, cfg, tree, step_rad)
        if why is None:
            out.append(MoveCheck(a, b))
        elif -1 not in (a, b) and _move_clear(q[a], home, tool_T, cfg, tree, step_rad) is None and _move_clear(home, q[b], tool_T, cfg, tree, step_rad) is None:
            out.append(MoveCheck(a, b, why, via_home=True))
        else:
            out.append(MoveCheck(a, b, why, blocked=True))
    return out



@dataclass(frozen=True)
class ViewStates:
    """The collision-free ways the arm can take one view: (k, 6) joints rad, (k,) roll rad, (k, 6) TCP poses (m, rad)."""

    q: np.ndarray
    roll: np.ndarray
    tcp: np.ndarray


def view_states(
    positions_mm: np.ndarray,
    directions: np.ndarray,
    cfg: ReachConfig,
    *,
    part_points_mm: np.ndarray | None = None,
    rolls_rad: tuple[float, ...] | None = None,
    extra: list[tuple[float, np.ndarray] | None] | None = None,
) -> list[ViewStates]:
    """Every IK branch at every roll (``rolls_rad``, default ``cfg.branch_rolls_rad``) that passes
    the joint limits and the capsule checks of :func:`check_reach`, per view.

    ``extra``: per view, a (roll, q) state to include as well (the one :func:`check_reach` chose),
    so an ordering over these states can never be worse than one over the chosen ones.
    """
    Tbp = part_pose_matrix(cfg.part_position_mm, cfg.part_rotvec_rad)
    tool_T = as_matrix(np.asarray(cfg.tool, float))
    limits = np.asarray(cfg.joint_limits, float)
    tree = None
    if part_points_mm is not None and len(part_points_mm):
        tree = cKDTree((np.asarray(part_points_mm, float) / 1000.0) @ Tbp[:3, :3].T + Tbp[:3, 3])
    rolls = np.asarray(cfg.branch_rolls_rad if rolls_rad is None else rolls_rad, float)
    q_home = np.asarray(cfg.q_home, float)
    out = []
    for i in range(len(positions_mm)):
        Q, Rl, P = [], [], []
        if extra is not None and extra[i] is not None:
            r0, q0 = extra[i]
            Q.append(np.asarray(q0, float))
            Rl.append(float(r0))
            P.append(matrix_to_pose(Tbp @ camera_frames(positions_mm[i : i + 1], directions[i : i + 1], np.array([r0]))[0]))
        frames = Tbp @ camera_frames(np.repeat(positions_mm[i : i + 1], len(rolls), 0), np.repeat(directions[i : i + 1], len(rolls), 0), rolls)
        for roll, Tbc in zip(rolls, frames):
            for q in ik(Tbc, tool=tool_T, q_near=q_home, limits=limits):
                if any(np.abs(q - x).max() < 1e-6 for x in Q):
                    continue
                if _collision(q, tool_T, cfg, tree) is None:
                    Q.append(q)
                    Rl.append(float(roll))
                    P.append(matrix_to_pose(Tbc))
        out.append(ViewStates(np.array(Q).reshape(-1, 6), np.array(Rl), np.array(P).reshape(-1, 6)))
    return out
