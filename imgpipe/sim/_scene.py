"""The twin's scene: the part's surface, the camera's intrinsics and pose, the defects.

Frames and units
----------------
part frame : the mesh's own frame, mm.
camera frame : OpenCV convention, mm: origin at the optical centre, x right,
    y down, z along the optical axis (away from the camera).
image px : OpenCV pixel coordinates, pixel centres at integers, x right, y down.

``T_camera_part`` (4x4, mm) maps part-frame points into the camera frame;
``K`` (3x3, px) maps camera-frame points to image px: ``u ~ K @ p``.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Optional, Sequence

import numpy as np
import trimesh
from scipy.spatial.transform import Rotation

from imgpipe.geometry.camera import CameraModel
from imgpipe.robot import kinematics

__all__ = ["SurfaceMesh", "Defect", "DEFECT_KINDS", "surface_mesh", "intrinsics", "look_at", "sample_defects",
           "project", "camera_centre_in_part", "camera_part_transform"]

#: Defect kinds; a defect's label id in the mask is its ``id`` (>= 1), 0 = no defect.
DEFECT_KINDS = ("scratch", "pit", "dent")


@dataclass(frozen=True, eq=False)
class SurfaceMesh:
    """A triangle mesh ready to render: float32 vertices (n, 3) mm and unit normals
    (n, 3), part frame, split at sharp edges (> ``crease_deg``) so edges shade sharp;
    int32 faces (m, 3). ``mesh`` is the closed source mesh (ray casting, inside tests)."""

    vertices: np.ndarray
    normals: np.ndarray
    faces: np.ndarray
    mesh: trimesh.Trimesh
    #: Closed and consistently wound outward: back faces can be culled (half the shading work).
    closed: bool = False


def surface_mesh(mesh: trimesh.Trimesh, *, crease_deg: float = 35.0) -> SurfaceMesh:
    """Prepare a part mesh (mm, part frame) for :func:`imgpipe.sim._render`."""
    closed = bool(mesh.is_watertight and mesh.is_winding_consistent)
    if closed and mesh.volume < 0:
        mesh = mesh.copy()
        mesh.invert()
    shaded = trimesh.graph.smooth_shade(mesh, angle=np.radians(crease_deg))
    v = np.ascontiguousarray(shaded.vertices, dtype=np.float32)
    n = np.ascontiguousarray(shaded.vertex_normals, dtype=np.float32)
    f = np.ascontiguousarray(shaded.faces, dtype=np.int32)
    return SurfaceMesh(vertices=v, normals=n, faces=f, mesh=mesh, closed=closed)


def intrinsics(camera: CameraModel = CameraModel(), size: tuple[int, int] | None = None) -> np.ndarray:
    """Pinhole intrinsics K (3x3, px) of ``camera`` rendered at ``size`` (w, h) px
    (default ``camera.image_px``): fx = f w / sensor_w, principal point at the centre."""
    w, h = size if size is not None else camera.image_px
    fx = camera.focal_mm * w / camera.sensor_mm[0]
    fy = camera.focal_mm * h / camera.sensor_mm[1]
    return np.array([[fx, 0.0, (w - 1) / 2], [0.0, fy, (h - 1) / 2], [0.0, 0.0, 1.0]])


def look_at(eye_mm, target_mm, up=(0.0, 0.0, 1.0)) -> np.ndarray:
    """``T_camera_part`` (4x4, mm) of a camera at ``eye_mm`` looking at ``target_mm``
    (both part frame), with image-up as close to ``up`` as possible."""
    eye, tgt = np.asarray(eye_mm, float), np.asarray(target_mm, float)
    z = tgt - eye
    z /= np.linalg.norm(z)
    u = np.asarray(up, float)
    if abs(float(np.dot(u, z))) > 0.99:
        u = np.array([0.0, 1.0, 0.0]) if abs(z[1]) < 0.9 else np.array([1.0, 0.0, 0.0])
    x = np.cross(z, u)
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    R = np.stack([x, y, z])  # rows: camera axes in the part frame
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = -R @ eye
    return T


@dataclass(frozen=True)
class Defect:
    """One seeded surface defect, part frame.

    centre_mm : a point on the surface, mm.
    normal : the surface's unit outward normal there.
    axis : a unit tangent (a scratch's direction).
    size_mm : (length, width) of a scratch; (diameter, diameter) of a pit or dent, mm.
    depth_mm : how deep it goes (shading strength), mm.
    """

    id: int
    kind: str
    centre_mm: tuple[float, float, float]
    normal: tuple[float, float, float]
    axis: tuple[float, float, float]
    size_mm: tuple[float, float]
    depth_mm: float

    @property
    def extent_mm(self) -> float:
        """Largest size, mm (the footprint's diameter)."""
        return float(max(self.size_mm))


def sample_defects(mesh: trimesh.Trimesh, *, count: int, seed: int) -> tuple[Defect, ...]:
    """``count`` seeded defects on the surface of ``mesh`` (mm), area-uniform, kinds in turn.

    Sizes are set so a defect covers about 11x11 px at the 500x500 output of a
    ~98 mm region (0.2 mm/px: ~2 mm): scratches 1.6-2.6 mm long and 0.12-0.3 mm
    wide, pits 0.5-0.9 mm across, dents 1.6-2.4 mm across and 0.05 mm deep.
    The same (mesh, count, seed) gives the same defects.
    """
    rng = np.random.default_rng([seed, 0x51D])
    areas = np.asarray(mesh.area_faces, float)
    p = areas / areas.sum()
    faces = rng.choice(len(areas), size=count, p=p)
    out = []
    for i, fi in enumerate(faces):
        a, b = rng.random(2)
        if a + b > 1:
            a, b = 1 - a, 1 - b
        tri = mesh.vertices[mesh.faces[fi]]
        c = tri[0] + a * (tri[1] - tri[0]) + b * (tri[2] - tri[0])
        n = np.asarray(mesh.face_normals[fi], float)
        t = np.cross(n, rng.normal(size=3))
        t /= np.linalg.norm(t)
        kind = DEFECT_KINDS[i % len(DEFECT_KINDS)]
        if kind == "scratch":
            size, depth = (rng.uniform(1.6, 2.6), rng.uniform(0.12, 0.3)), 0.03
        elif kind == "pit":
            d = rng.uniform(0.5, 0.9)
            size, depth = (d, d), 0.2
        else:
            d = rng.uniform(1.6, 2.4)
            size, depth = (d, d), 0.05
        out.append(Defect(id=i + 1, kind=kind, centre_mm=tuple(map(float, c)), normal=tuple(map(float, n)),
                          axis=tuple(map(float, t)), size_mm=tuple(map(float, size)), depth_mm=depth))
    return tuple(out)


def project(points_mm: np.ndarray, K: np.ndarray, T_camera_part: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Part-frame points (n, 3) mm -> image px (n, 2) and their depth along the optical axis (n,) mm."""
    P = np.asarray(points_mm, float).reshape(-1, 3)
    pc = P @ T_camera_part[:3, :3].T + T_camera_part[:3, 3]
    uv = pc @ np.asarray(K, float).T
    with np.errstate(divide="ignore", invalid="ignore"):
        return uv[:, :2] / uv[:, 2:3], pc[:, 2]


def camera_centre_in_part(T_camera_part: np.ndarray) -> np.ndarray:
    """The optical centre in the part frame, mm."""
    R, t = T_camera_part[:3, :3], T_camera_part[:3, 3]
    return -R.T @ t


def _pose_mm(position_mm, rotvec_rad) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = Rotation.from_rotvec(np.asarray(rotvec_rad, float)).as_matrix()
    T[:3, 3] = np.asarray(position_mm, float)
    return T


def camera_part_transform(
    mount: str,
    tcp_pose: Sequence[float],
    *,
    part_pose_mm: Optional[tuple[Sequence[float], Sequence[float]]] = None,
    camera_pose_mm: Optional[tuple[Sequence[float], Sequence[float]]] = None,
    grip_offset_mm: Optional[tuple[Sequence[float], Sequence[float]]] = None,
) -> np.ndarray:
    """``T_camera_part`` (4x4, mm) of one shot in either cell layout.

    Parameters
    ----------
    mount : ``"camera_on_arm"``: the camera's optical frame is the TCP (the tool offset is
        already in the robot's TCP pose), the part stands at ``part_pose_mm``.
        ``"part_in_gripper"``: the camera is fixed at ``camera_pose_mm`` (base frame) and the
        part frame is ``grip_offset_mm`` in the TCP frame.
    tcp_pose : the robot's TCP pose [x, y, z, rx, ry, rz], m and rotation vector rad, base
        frame (the ACTUAL pose: its error moves the scene).
    part_pose_mm, camera_pose_mm, grip_offset_mm : (position mm, rotation vector rad).
    """
    tcp = kinematics.pose_to_matrix(tcp_pose)
    tcp[:3, 3] *= 1000.0
    if mount == "camera_on_arm":
        if part_pose_mm is None:
            raise ValueError("camera_on_arm needs the part pose")
        return np.linalg.inv(tcp) @ _pose_mm(*part_pose_mm)
    if mount == "part_in_gripper":
        if camera_pose_mm is None or grip_offset_mm is None:
            raise ValueError("part_in_gripper needs the camera pose and the grip offset")
        return np.linalg.inv(_pose_mm(*camera_pose_mm)) @ tcp @ _pose_mm(*grip_offset_mm)
    raise ValueError(f"unknown mount {mount!r}; expected 'camera_on_arm' or 'part_in_gripper'")
