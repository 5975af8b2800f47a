"""The flat scene's part: 23 regions on a cylinder patch, with masks of every kind.

The sim camera's other scene (``[sim_camera] scene = "flat"``, :mod:`imgpipe.camera.sim`) renders a
region's synthetic texture (:func:`imgpipe.synth.render_view`) through the homography a missed pose
causes; it needs only each region's taught waypoint and TCP pose. This is the part the tests, the
fixtures and the benchmarks use with it (``imgpipe.demo.write_workspace(DIR)``, the default
scene): a cylinder patch of radius 0.25 m centred at :data:`PART_CENTRE_M`, seen from 0.30 m
along its normal on a 5 x 5 grid of span x tilt without two corners (:func:`waypoints`), its
masks rect, circle, polygon and PNG in turn (:func:`region_tables`).
"""

from __future__ import annotations

import math
from typing import Any, Optional, Sequence

import cv2
import numpy as np

from imgpipe.config.schema import SimRobotOptions
from imgpipe.config.template import toml_list
from imgpipe.imageio import atomic_write_bytes
from imgpipe.robot import kinematics
from imgpipe.workspace import Workspace, calibration_name, mask_name

__all__ = ["PART_CENTRE_M", "N_REGIONS", "waypoints", "mask_for", "mask_image", "region_tables"]

#: The flat scene's part: a cylinder patch centred here, base frame, m.
PART_CENTRE_M = (-0.50, -0.13, 0.05)
N_REGIONS = 23
_RADIUS_M = 0.25
_STANDOFF_M = 0.30


def waypoints() -> list[tuple[np.ndarray, np.ndarray]]:
    """The 23 (joint angles rad (6,), TCP pose (6,) m/rad) of the flat part, in region order:
    IK solutions nearest each other, from the sim arm's start joints."""
    c = np.asarray(PART_CENTRE_M)
    spans = np.linspace(-0.10, 0.10, 5)
    tilts = np.linspace(-0.45, 0.45, 5)
    grid = []
    for i, y in enumerate(spans):
        grid += [(y, t) for t in (tilts if i % 2 == 0 else tilts[::-1])]
    grid = grid[1:-1]  # 25 - 2 corners = 23 regions
    out = []
    prev = np.asarray(SimRobotOptions().start_joints)
    for y, t in grid:
        n = np.array([math.sin(t), 0.0, math.cos(t)])
        p = c + np.array([_RADIUS_M * math.sin(t), y, _RADIUS_M * (math.cos(t) - 1.0)])
        z = -n
        x = np.array([0.0, 1.0, 0.0])
        T = np.eye(4)
        T[:3, :3] = np.stack([x, np.cross(z, x), z], axis=1)
        T[:3, 3] = p + _STANDOFF_M * n
        q = kinematics.ik_nearest(T, prev)
        if q is None:  # the numbers are fixed: this is a bug in the geometry above
            raise RuntimeError(f"flat-scene waypoint at span {y} m, tilt {t} rad is out of reach")
        out.append((q, kinematics.matrix_to_pose(kinematics.fk(q))))
        prev = q
    return out


def mask_for(region: int, size: tuple[int, int]) -> tuple[str, Any]:
    """The mask of a region: (kind, value) in calibration px for an image of ``size`` (w, h)."""
    w, h = size
    k = (region - 1) % 4
    if k == 0:
        return "rect", [round(0.06 * w + 0.004 * w * region), round(0.08 * h), round(0.80 * w), round(0.78 * h)]
    if k == 1:
        return "circle", [round(0.5 * w + 0.01 * w * (region % 3)), round(0.5 * h), round(0.44 * h)]
    if k == 2:
        # A vane edge crossing the frame: everything on one side of a slanted line, corners cut.
        pts = [(0.05, 0.10), (0.70, 0.05), (0.95, 0.40), (0.85, 0.92), (0.20, 0.95), (0.04, 0.60)]
        return "polygon", [[round(x * w), round(y * h)] for x, y in pts]
    return "image", mask_name(region)


def mask_image(region: int, size: tuple[int, int]) -> np.ndarray:
    """An image mask: an ellipse of surface with a bolt hole out of it, uint8 0/255 (h, w)."""
    w, h = size
    m = np.zeros((h, w), np.uint8)
    cv2.ellipse(m, (w // 2, h // 2), (int(0.45 * w), int(0.42 * h)), 5.0 * region, 0, 360, 255, -1)
    cv2.circle(m, (int(0.68 * w), int(0.35 * h)), int(0.07 * h), 0, -1)
    return m


def region_tables(ws: Workspace, size: tuple[int, int], regions: Optional[Sequence[int]]) -> list[str]:
    """The part.toml ``[[region]]`` lines of part 1's ``regions`` (default all 23) for images of
    ``size`` px; the image masks are written into ``ws``'s masks folder of part 1 (always)."""
    ids = list(regions) if regions is not None else list(range(1, N_REGIONS + 1))
    wps = waypoints()
    lines: list[str] = []
    for rid in ids:
        q, pose = wps[rid - 1]
        kind, val = mask_for(rid, size)
        if kind == "image":
            mask = f'"{val}"'
            ok, buf = cv2.imencode(".png", mask_image(rid, size), [cv2.IMWRITE_PNG_BILEVEL, 1])
            atomic_write_bytes(ws.masks_dir(1) / val, buf.tobytes())
        elif kind == "polygon":
            mask = "{ polygon = [" + ", ".join(f"[{x}, {y}]" for x, y in val) + "] }"
        else:
            mask = f"{{ {kind} = [{', '.join(str(int(v)) for v in val)}] }}"
        lines += [
            "[[region]]",
            f"id = {rid}",
            f'calibration = "{calibration_name(rid)}"',
            f"mask = {mask}",
            f"waypoint = {toml_list(q)}",
            f"tcp_pose = {toml_list(pose)}",
            "",
        ]
    return lines
