"""Grip poses for the manual cell (``mount = "part_in_gripper"``): the arm shows the part to a fixed camera.

The planner gives each view as the camera's pose in the part frame (``T_part_cam``). In the
manual cell the camera stands still at ``T_base_cam`` and the gripper holds the part at
``T_tcp_part``, so the arm's pose for a view is ``T_base_tcp = T_base_cam · T_cam_part · T_part_tcp``.
Each view is tried at rolls about the optical axis in turn (the circular footprint makes every roll
equivalent) until one is reachable: inverse kinematics within the limits, the arm and the part
clear of the table, the arm clear of the camera and out of its line of sight. The reachable views
are ordered in joint space, each taking the IK branch nearest the previous waypoint.

:func:`gripper_table` is the plane that stands for the gripper's side of the part: the planner
leaves the surface beyond it uninspected, as it does a table.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Optional, Sequence

import numpy as np

from imgpipe.geometry.light import GLARE_MARGIN_DEG, glare_cos, mirrors
from imgpipe.plan.coverage import Plane, coverage_fraction
from imgpipe.plan.order import order_views
from imgpipe.plan.reach import ReachConfig, camera_frames
from imgpipe.robot import kinematics

__all__ = ["GripPose", "grip_poses", "gripper_table", "glare_samples", "HOME_Q"]

#: The manual cell's home pose, rad (UR order base..wrist 3): the first waypoint's IK branch is nearest it.
HOME_Q = (0.0, -1.5708, 1.5708, -1.5708, -1.5708, 0.0)
#: Rolls about the optical axis tried per view, rad.
ROLLS_RAD = tuple(math.radians(a) for a in (0, 30, -30, 60, -60, 90, -90, 120, -120, 150, -150, 180))
_LINK_CLEAR_M = 0.07  # arm capsule radius 0.05 m plus margin
_TABLE_CLEAR_M = 0.06


@dataclass(frozen=True)
class GripPose:
    """One reachable view of the manual cell: the plan's view index and roll (rad), the joint
    angles (rad) and the TCP pose [x, y, z, rx, ry, rz] (m, rad, base frame)."""

    view: int
    roll_rad: float
    q: tuple[float, ...]
    tcp_pose: tuple[float, ...]


def _pose_m(pose_mm) -> np.ndarray:
    return kinematics.pose_to_matrix([*(np.asarray(pose_mm[0], float) / 1000.0), *pose_mm[1]])


def gripper_table(grip_offset_mm) -> Plane:
    """The gripper's side of the part as a table plane in the part frame (mm): through the part
    frame's origin, normal along the TCP's +z (away from the flange). ``grip_offset_mm``: the part
    frame in the TCP frame, (position mm, rotation vector rad)."""
    R = _pose_m(grip_offset_mm)[:3, :3]
    return Plane((0.0, 0.0, 0.0), tuple(float(v) for v in R.T @ np.array([0.0, 0.0, 1.0])))


def _segment_distance(a: np.ndarray, b: np.ndarray, c: np.ndarray, d: np.ndarray, n: int = 21) -> float:
    """Least distance between segments ab and cd, m (sampled: capsules of 5 cm need no more)."""
    t = np.linspace(0.0, 1.0, n)[:, None]
    return float(np.min(np.linalg.norm((a + t * (b - a))[:, None] - (c + t * (d - c))[None], axis=2)))


def _states(T_part_cam: np.ndarray, target_m: np.ndarray, T_base_cam: np.ndarray, T_tcp_part: np.ndarray,
            part_corners_m: np.ndarray, limits: np.ndarray) -> list[tuple[np.ndarray, np.ndarray]]:
    """Every (joint angles, base->tool0) that shows the part to the fixed camera as ``T_part_cam``
    (m): IK within ``limits``, the arm and the part clear of the table, the arm clear of the
    camera and out of its line of sight to the view's target point ``target_m`` (part frame)."""
    Tbt = T_base_cam @ np.linalg.inv(T_part_cam) @ np.linalg.inv(T_tcp_part)
    Tbp = Tbt @ T_tcp_part
    if ((part_corners_m @ Tbp[:3, :3].T + Tbp[:3, 3])[:, 2] < _TABLE_CLEAR_M / 3).any():
        return []
    cam = T_base_cam[:3, 3]
    tgt = Tbp[:3, :3] @ target_m + Tbp[:3, 3]
    sight_end = cam + 0.8 * (tgt - cam)  # the gripper behind the part is not in the way
    out = []
    for q in kinematics.ik(Tbt, q_near=np.asarray(HOME_Q), limits=limits):
        o = kinematics.link_frames(q)[:, :3, 3]
        if (o[2:, 2] < _TABLE_CLEAR_M).any():
            continue
        segs = [(o[k], o[k + 1]) for k in range(1, 6)] + [(o[6], Tbp[:3, 3])]
        if min(_segment_distance(a, b, cam, sight_end) for a, b in segs) < _LINK_CLEAR_M:
            continue
        out.append((q, Tbt))
    return out


def glare_samples(res, view: int, roll_rad: float, light_dir_camera, half_angle_deg: float,
                  margin_deg: float = GLARE_MARGIN_DEG) -> np.ndarray:
    """Which of the samples view ``view`` covers would mirror the panel at roll ``roll_rad``: bool per
    covered sample (the order of ``res.cov``'s row). The light is fixed in the camera frame (the
    manual cell's fixed camera and tent), so turning the part about the optical axis moves its
    mirror image: ``light_dir_camera`` unit, toward the panel; ``half_angle_deg`` its angular radius."""
    idx = res.cov.tocsr()[view].indices
    T = camera_frames(res.views.positions[view : view + 1], res.views.directions[view : view + 1], np.array([roll_rad]))[0]
    L = T[:3, :3] @ np.asarray(light_dir_camera, float)  # toward the panel, part frame
    return mirrors(res.samples.points[idx], res.samples.normals[idx], T[:3, 3] * 1000.0, L, glare_cos(half_angle_deg, margin_deg))


def grip_poses(res, *, camera_pose_mm, grip_offset_mm, rolls_rad: Sequence[float] = ROLLS_RAD,
               light: Optional[tuple[Sequence[float], float]] = None) -> tuple[list[GripPose], float]:
    """The manual cell's waypoints for a plan ``res`` (:class:`imgpipe.plan.PlanResult`, planned with
    :func:`gripper_table` as its table).

    ``camera_pose_mm``: the fixed camera's optical frame in the base frame; ``grip_offset_mm``: the
    part frame in the TCP frame; each (position mm, rotation vector rad). ``light``: (direction
    toward the panel in the camera frame, angular radius deg), :func:`imgpipe.sim.view_light`; with
    it, each view takes the reachable roll that mirrors the panel on the fewest of its samples
    (the grip orientation dodges glare), else the first reachable roll.

    Returns
    -------
    (the reachable views' grip poses in visiting order, the share of the inspectable surface they
    cover on the planner's samples).
    """
    T_base_cam, T_tcp_part = _pose_m(camera_pose_mm), _pose_m(grip_offset_mm)
    limits = np.array(ReachConfig().joint_limits)
    lo, hi = res.mesh.bounds / 1000.0
    corners = np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])])
    P, D = res.views.positions, res.views.directions
    states: dict[int, list[tuple[float, np.ndarray, np.ndarray]]] = {}
    for i in range(res.n_views):
        target = (P[i] + res.camera.focus_mm * D[i] / np.linalg.norm(D[i])) / 1000.0
        best = None
        for roll in rolls_rad:
            glare = 0 if light is None else int(glare_samples(res, i, roll, light[0], light[1]).sum())
            if best is not None and glare >= best[0]:
                continue  # no better than a reachable roll already found
            Tpc = camera_frames(P[i : i + 1], D[i : i + 1], np.array([roll]))[0]
            got = [(roll, q, Tbt) for q, Tbt in _states(Tpc, target, T_base_cam, T_tcp_part, corners, limits)]
            if got:
                best = (glare, got)  # every IK branch of this roll
                if glare == 0:
                    break
        if best is not None:
            states[i] = best[1]
    ok = sorted(states)
    if not ok:
        return [], 0.0
    order = order_views(P[ok], np.array([states[i][0][1] for i in ok])).order
    out, prev = [], np.asarray(HOME_Q)
    for k in order:
        i = ok[int(k)]
        roll, q, Tbt = min(states[i], key=lambda s: float(np.linalg.norm(s[1] - prev)))
        out.append(GripPose(view=i, roll_rad=float(roll), q=tuple(float(v) for v in q),
                            tcp_pose=tuple(float(v) for v in kinematics.matrix_to_pose(Tbt))))
        prev = q
    return out, coverage_fraction(res.cov[ok], res.inspectable)
