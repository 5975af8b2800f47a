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

__all__ = ["SurfaceMesh", "Defect", "DEFECT_KINDS", "Form", "surface_mesh", "vary_form", "form_offset", "intrinsics",
           "look_at", "sample_defects", "project", "camera_centre_in_part", "camera_part_transform"]

#: Defect kinds; a defect's label id in the mask is its ``id`` (>= 1), 0 = no defect.
DEFECT_KINDS = ("scratch", "pit", "dent")


@dataclass(frozen=True, eq=False)
class SurfaceMesh:
    """A triangle mesh ready to render: float32 vertices (n, 3) mm and unit normals
    (n, 3), part frame, split at sharp edges (> ``crease_deg``) so edges shade sharp;
    int32 faces (m, 3). ``mesh`` is the closed source mesh (ray casting, inside tests) of the design.

    ``material``: (n, 3) mm, the design's point of each vertex where the part's form differs from the
    design (:func:`vary_form`): grain and defects stay on the material (they move with the form).
    None: the design itself (``vertices``)."""

    vertices: np.ndarray
    normals: np.ndarray
    faces: np.ndarray
    mesh: trimesh.Trimesh
    #: Closed and consistently wound outward: back faces can be culled (half the shading work).
    closed: bool = False
    material: Optional[np.ndarray] = None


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


@dataclass(frozen=True)
class Form:
    """One physical part's form deviation from the design: a smooth displacement along the
    surface's normal, within +-``tolerance_mm`` (a profile tolerance), seeded per part.

    The field is six plane waves in the part frame (wavelengths 20-80 mm, random directions and
    phases, amplitudes 0.5-1) normalised by the sum of their amplitudes, so its peak never exceeds
    the tolerance; its rms is about a third of it. It is sampled at the design mesh's vertices and
    interpolated across each triangle (:func:`form_offset`), the shape the renderer draws.
    """

    seed: int
    tolerance_mm: float

    def __post_init__(self) -> None:
        if not (np.isfinite(self.tolerance_mm) and 0.0 <= self.tolerance_mm <= 1.0):
            raise ValueError(f"Form: tolerance_mm must be in [0, 1] mm; got {self.tolerance_mm}")

    def displacement(self, points_mm: np.ndarray) -> np.ndarray:
        """The normal displacement (n,) mm at part-frame points (n, 3) mm, |d| <= tolerance."""
        rng = np.random.default_rng([int(self.seed) % 2**63, 0xF02])
        u = rng.standard_normal((6, 3))
        u /= np.linalg.norm(u, axis=1, keepdims=True)
        k = 2 * np.pi / rng.uniform(20.0, 80.0, 6)
        phase = rng.uniform(0, 2 * np.pi, 6)
        amp = rng.uniform(0.5, 1.0, 6)
        P = np.asarray(points_mm, float).reshape(-1, 3)
        waves = np.cos(P @ (u * k[:, None]).T + phase)
        return self.tolerance_mm * (waves @ amp) / amp.sum()


def _vertex_offsets(mesh: trimesh.Trimesh, form: Form) -> np.ndarray:
    """(n_vertices, 3) mm: each design vertex moved along its area-weighted normal by the form
    (one normal per vertex, so a crease stays closed)."""
    return form.displacement(mesh.vertices)[:, None] * np.asarray(mesh.vertex_normals, float)


def _split_offsets(surface: SurfaceMesh, form: Form) -> np.ndarray:
    """:func:`_vertex_offsets` at the render's vertices (the split copies of a design vertex share its offset)."""
    _, idx = surface.mesh.kdtree.query(surface.vertices if surface.material is None else surface.material)
    return _vertex_offsets(surface.mesh, form)[idx]


def form_offset(surface: SurfaceMesh, form: Optional[Form], points_mm: np.ndarray,
                faces: Optional[np.ndarray] = None) -> np.ndarray:
    """Where the part of ``form`` has the design's surface points ``points_mm`` (n, 3), part frame
    mm: the offset (n, 3) mm from the design point to the part's point (zeros for no form).
    ``faces``: (n,) the triangle of ``surface.faces`` each point lies on (``render_geometry(...,
    faces=True).face``); None: the nearest (slower). Points off the design surface take their
    nearest surface point's offset."""
    P = np.asarray(points_mm, float).reshape(-1, 3)
    if form is None or form.tolerance_mm == 0 or len(P) == 0:
        return np.zeros_like(P)
    if faces is None:
        mesh = surface.mesh
        P, _, tri = trimesh.proximity.closest_point(mesh, P)
        corners, D = mesh.vertices[mesh.faces[tri]], _vertex_offsets(mesh, form)[mesh.faces[tri]]
    else:
        F = surface.faces[np.asarray(faces, np.int64).reshape(-1)]
        design = surface.vertices if surface.material is None else surface.material
        corners, D = design[F].astype(np.float64), _split_offsets(surface, form)[F]
    bary = trimesh.triangles.points_to_barycentric(corners, P)
    return np.einsum("nc,ncj->nj", bary, D)


_varied: dict[tuple, tuple] = {}


def vary_form(surface: SurfaceMesh, form: Optional[Form]) -> SurfaceMesh:
    """``surface`` as the physical part of ``form`` has it (the same surface for no form or a zero
    tolerance): every vertex moved by :func:`form_offset`, its normal tilted by the field's slope;
    ``material`` keeps the design's points. The last few are cached."""
    if form is None or form.tolerance_mm == 0:
        return surface
    key = (id(surface), form)
    got = _varied.get(key)
    if got is not None and got[0] is surface:
        return got[1]
    design = surface.vertices.astype(np.float64)
    off = _split_offsets(surface, form)
    n = surface.normals.astype(np.float64)
    # The normal tilts by the field's slope along the surface (central differences, 0.5 mm).
    h = 0.5
    g = np.stack([(form.displacement(design + h * e) - form.displacement(design - h * e)) / (2 * h)
                  for e in np.eye(3)], axis=1)
    g -= np.einsum("ij,ij->i", g, n)[:, None] * n
    n2 = n - g
    n2 /= np.linalg.norm(n2, axis=1, keepdims=True)
    out = SurfaceMesh(vertices=np.ascontiguousarray(design + off, np.float32), normals=np.ascontiguousarray(n2, np.float32),
                      faces=surface.faces, mesh=surface.mesh, closed=surface.closed, material=surface.vertices)
    if len(_varied) >= 4:
        _varied.clear()
    _varied[key] = (surface, out)
    return out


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
