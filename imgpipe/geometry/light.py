"""The cell's light as each view sees it: the tent's bright panel, fixed in the cell or riding on the tool.

A diffuse-light tent has one bright panel (its LED roof); a surface that mirrors it into the camera
saturates: glare. The panel is part of the cell (cell.toml ``[light]``,
:class:`imgpipe.config.schema.LightOptions`), so where it appears in a view depends on the view:
:func:`view_light` turns it into the renderer's light for one camera pose (its direction in the
camera's optical frame and its angular radius), which the twin renders
(:class:`imgpipe.sim.RenderOptions` ``light_dir``, ``light_half_angle_deg``) and the planner's masks
leave out (:func:`imgpipe.plan.masks.predicted_glare`), and the manual cell's grip poses dodge
(:func:`imgpipe.plan.gripper.grip_poses`). One model for all three.

Frames: base frame mm; the camera's optical frame (x right, y down, z forward).
"""

from __future__ import annotations

import math
from typing import Any, Optional, Sequence

import numpy as np

from imgpipe.robot import kinematics

__all__ = ["view_light", "camera_in_base"]


def camera_in_base(mount: str, tcp_pose: Sequence[float], *, camera_pose_mm=None) -> np.ndarray:
    """The camera's optical frame in the base frame (4x4, mm) for one shot.

    ``mount``: "camera_on_arm" (the camera is the TCP: ``tcp_pose`` [x, y, z, rx, ry, rz] in m and
    rad, base frame) or "part_in_gripper" (the camera stands at ``camera_pose_mm``, (position mm,
    rotation vector rad), whatever the arm does).
    """
    if mount == "part_in_gripper":
        if camera_pose_mm is None:
            raise ValueError("part_in_gripper needs the camera pose")
        return kinematics.pose_to_matrix([*camera_pose_mm[0], *camera_pose_mm[1]])
    T = kinematics.pose_to_matrix(tcp_pose)
    T[:3, 3] *= 1000.0
    return T


def view_light(light: Any, T_base_camera_mm: np.ndarray, focus_mm: float) -> Optional[tuple[tuple[float, float, float], float]]:
    """The light one view sees: (unit direction toward the panel in the camera's optical frame,
    angular radius deg), or None when the panel faces away from the view's focus point.

    ``light``: cell.toml's ``[light]`` (:class:`imgpipe.config.schema.LightOptions`). A panel is seen
    from the point in focus on the optical axis (``focus_mm`` in front of the camera): toward its
    centre, with the angular radius of a disc of the panel's area foreshortened by its tilt
    (``atan(r sqrt(cos) / distance)``, r = sqrt(w h / pi)). A light on the tool keeps its own
    direction and radius.
    """
    if light.kind == "on_tool":
        d = np.asarray(light.direction, float)
        return tuple(float(v) for v in d / np.linalg.norm(d)), float(light.half_angle_deg)
    T = np.asarray(T_base_camera_mm, float)
    target = T[:3, 3] + focus_mm * T[:3, 2]
    to_panel = np.asarray(light.centre_mm, float) - target
    dist = float(np.linalg.norm(to_panel))
    if not dist > 0:
        return None
    u = to_panel / dist
    n = np.asarray(light.normal, float)
    facing = float(-(n / np.linalg.norm(n)) @ u)
    if facing <= 0:
        return None
    r = math.sqrt(light.size_mm[0] * light.size_mm[1] / math.pi) * math.sqrt(facing)
    d_cam = T[:3, :3].T @ u
    return tuple(float(v) for v in d_cam), math.degrees(math.atan2(r, dist))
