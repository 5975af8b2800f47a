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
from dataclasses import dataclass
from typing import Any, Optional, Sequence

import numpy as np

from imgpipe.robot import kinematics

__all__ = ["view_light", "camera_in_base", "Panel", "CameraLight", "GLARE_MARGIN_DEG", "PANEL_SOFT_DEG", "glare_cos", "mirrors", "mirror_dirs"]

#: Predicted glare is widened by this much (deg, on the panel's angular radius): the mirror direction moves
#: by twice the surface's tilt, and the cell's repeatability (0.8 deg of roll, 0.05 deg of tilt, 1.5 mm at
#: 300 mm) tilts the surface against the camera by up to about 1 deg. The masks, the grip rolls and the
#: planner's coverage all widen it by this one margin.
GLARE_MARGIN_DEG = 2.0


#: The panel's soft edge, deg beyond its angular radius: the twin renders its brightness falling off over
#: it (:class:`imgpipe.sim.RenderOptions` ``light_soft_deg``), bright enough there to clip, so every glare
#: prediction counts it as the panel.
PANEL_SOFT_DEG = 1.5


def glare_cos(half_angle_deg, margin_deg: float = GLARE_MARGIN_DEG, soft_deg: float = PANEL_SOFT_DEG):
    """The cosine of the glare cone: the panel's angular radius (deg, scalar or array) with its soft edge
    ``soft_deg`` and widened by ``margin_deg``, capped at 89 deg: the cone the region masks leave out. A
    mirror direction whose cosine to the panel is at least this glares."""
    return np.cos(np.radians(np.minimum(np.asarray(half_angle_deg, float) + soft_deg + margin_deg, 89.0)))


def mirrors(points_mm: np.ndarray, normals: np.ndarray, eyes_mm: np.ndarray, light_dirs: np.ndarray,
            cos_glare) -> np.ndarray:
    """The family-of-angles condition on points: bool per point, True where the ray from the eye, mirrored
    about the point's normal, leaves within the glare cone (``cos_glare``, :func:`glare_cos`) of the
    direction toward the light. All (n, 3) (or broadcast) in one frame, mm; ``normals`` and ``light_dirs``
    unit; a normal facing away from the eye is flipped, as the twin's renderer does."""
    r = mirror_dirs(points_mm, normals, eyes_mm)
    return np.einsum("...i,...i->...", r, np.asarray(light_dirs, float)) >= cos_glare


def mirror_dirs(points_mm: np.ndarray, normals: np.ndarray, eyes_mm: np.ndarray) -> np.ndarray:
    """Unit directions (n, 3) in which the ray from the eye leaves each point, mirrored about its (unit)
    normal; the normal's sign drops out. One frame, mm."""
    v = np.asarray(eyes_mm, float) - np.asarray(points_mm, float)
    v = v / np.maximum(np.linalg.norm(v, axis=-1, keepdims=True), 1e-12)
    n = np.asarray(normals, float)
    return 2 * np.einsum("...i,...i->...", n, v)[..., None] * n - v


@dataclass(frozen=True)
class Panel:
    """The tent's bright panel as an area light in one frame: its centre (mm), the direction it faces
    (toward the part; unit) and its size [w, h] (mm). From cell.toml's ``[light]`` with :meth:`of`."""

    centre_mm: tuple[float, float, float]
    normal: tuple[float, float, float]
    size_mm: tuple[float, float]

    @classmethod
    def of(cls, light: Any, T_frame_base_mm: Optional[np.ndarray] = None) -> Optional["Panel"]:
        """``light`` (:class:`imgpipe.config.schema.LightOptions`) in the frame ``T_frame_base_mm`` maps base
        coordinates to (4x4, mm; None: the base frame). None for a light on the tool, which no frame but
        the camera's holds fixed."""
        if light is None or light.kind != "panel":
            return None
        c, n = np.asarray(light.centre_mm, float), np.asarray(light.normal, float)
        n = n / np.linalg.norm(n)
        if T_frame_base_mm is not None:
            T = np.asarray(T_frame_base_mm, float)
            c, n = T[:3, :3] @ c + T[:3, 3], T[:3, :3] @ n
        return cls(tuple(float(v) for v in c), tuple(float(v) for v in n), tuple(float(v) for v in light.size_mm))

    def seen_from(self, points_mm: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The panel from each of ``points_mm`` ((m, 3), this panel's frame): (unit directions toward its
        centre (m, 3), angular radius deg (m,)), the radius that of a disc of the panel's area
        foreshortened by its tilt (``atan(r sqrt(cos) / distance)``, r = sqrt(w h / pi)); NaN where the
        panel faces away from the point (no glare from there)."""
        to = np.asarray(self.centre_mm, float) - np.asarray(points_mm, float).reshape(-1, 3)
        dist = np.linalg.norm(to, axis=1)
        u = to / np.maximum(dist, 1e-12)[:, None]
        facing = -(u @ np.asarray(self.normal, float))
        r = math.sqrt(self.size_mm[0] * self.size_mm[1] / math.pi) * np.sqrt(np.maximum(facing, 0.0))
        half = np.degrees(np.arctan2(r, dist))
        half[(facing <= 0) | ~(dist > 0)] = np.nan
        return u, half


@dataclass(frozen=True)
class CameraLight:
    """A light fixed in the camera's optical frame (x right, y down, z forward): the manual cell's tent seen by
    its fixed camera (:func:`view_light`, the same for every view) or a light on the tool. ``direction``
    unit, toward the light; ``half_angle_deg`` its angular radius. Turning the view about its optical axis
    moves the light's mirror image over the part, so a view is judged at the roll of ``rolls_rad`` (rad)
    under which it mirrors the light on the fewest samples, as the grip poses choose it
    (:func:`imgpipe.plan.gripper.grip_poses`)."""

    direction: tuple[float, float, float]
    half_angle_deg: float
    rolls_rad: tuple[float, ...] = (0.0,)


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
