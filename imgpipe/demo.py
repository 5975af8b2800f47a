"""The demo cell: a simulated UR5e and camera, and part 1, the demo stator vane.

Part 1 is the manual cell of the thesis (``mount = "part_in_gripper"``): the camera is fixed in
the base frame (:data:`CAMERA_POSE_MM`, looking straight down into the tent), the arm holds the
vane (``calibration/part_1/vane.stl``, :mod:`imgpipe.sim.vane`) by its root block
(:data:`GRIP_OFFSET_MM`) and presents each region to the camera, and the sim camera renders the
mesh at the pose the arm actually reaches (``[sim_camera] scene = "mesh"``).

:func:`write_workspace` writes the demo workspace (``cell.toml``, ``calibration/part_1/part.toml``
with waypoints and TCP poses, the mesh and the masks); the repository root holds its output.
With ``scene = "mesh"`` (the shipped demo) the regions are planned from the mesh
(:func:`plan_gripper_waypoints`): the planner gives each view as the camera's pose relative to the
part, and the arm's pose follows from the fixed camera and the grip,
``T_base_tcp = T_base_cam · T_cam_part · T_part_tcp``, checked with the UR5e inverse kinematics.
Each region's mask is the planner's circle AND the part's silhouette in its calibration view.
``scene = "flat"`` writes the older 23-region layout (:func:`demo_waypoints`, a synthetic texture
through a homography, masks of every kind) that tests and fixtures use.

:func:`run_demo` is ``imgpipe demo``: calibrate where needed, capture part 1 with processing, and
return where everything is plus a summary: registration's true error per region against the
twin's truth (mesh scene), or the corner error against the simulator's known homography (flat).

The cell.toml / part.toml text of both demo cells (this one and :mod:`imgpipe.demo_cad`) is made
here: :func:`cell_toml_text`, :func:`part_toml_header`.
"""

from __future__ import annotations

import json
import math
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Optional, Sequence

import cv2
import numpy as np

from imgpipe import sim, synth
from imgpipe.capture import calibrate
from imgpipe.capture import engine as capture
from imgpipe.capture.devices import devices
from imgpipe.capture.journal import Journal, select_shots
from imgpipe.config import ConfigError, load_workspace_cell
from imgpipe.dataset import live as live_processing
from imgpipe.dataset.records import read_dataset_manifest
from imgpipe.imageio import atomic_write_bytes, image_size
from imgpipe.plan import CameraModel, Plane, ReachConfig, plan_mesh
from imgpipe.plan.coverage import coverage_fraction
from imgpipe.plan.mesh import load_mesh
from imgpipe.plan.order import order_views
from imgpipe.plan.reach import camera_frames
from imgpipe.robot import kinematics as K
from imgpipe.workspace import Workspace, calibration_name, mask_name

__all__ = ["MASK_DEPTH_MARGIN", "mask_depth_band", "band_silhouette", "PART_CENTRE_M", "CAMERA_POSE_MM", "GRIP_OFFSET_MM", "MESH_NAME", "demo_waypoints", "GripperWaypoint",
           "plan_gripper_waypoints", "cell_toml_text", "part_toml_header", "write_workspace", "DemoResult", "run_demo",
           "ground_truth_errors", "true_error_summary"]

FULL_SIZE = (6240, 4160)
#: The flat scene's part: a cylinder patch centred here, base frame, m.
PART_CENTRE_M = (-0.50, -0.13, 0.05)
#: The manual cell's fixed camera: its optical frame (x right, y down, z forward) in the base frame,
#: (position mm, rotation vector rad): 650 mm above the table, looking straight down.
CAMERA_POSE_MM = ((-450.0, -130.0, 650.0), (math.pi, 0.0, 0.0))
#: Where the gripper holds the vane: the part frame (origin at the root block's bottom face, +z along
#: the span) in the TCP (tool0) frame, (position mm, rotation vector rad).
GRIP_OFFSET_MM = ((0.0, 0.0, 40.0), (0.0, 0.0, 0.0))
MESH_NAME = "vane.stl"
_RADIUS_M = 0.25
_STANDOFF_M = 0.30
_HOME_Q = (0.0, -1.5708, 1.5708, -1.5708, -1.5708, 0.0)
N_REGIONS = 23
#: The sim robot's default repeatability (1-sigma in the tool frame), mm and deg.
REPEATABILITY = ((1.5, 1.5, 0.3), (0.05, 0.05, 0.8))


# --------------------------------------------------------------------------- the two cells' files


def _toml_list(values: Sequence[float]) -> str:
    return "[" + ", ".join(repr(round(float(v), 7)) for v in values) + "]"


def _pose_table(name: str, pose_mm: tuple[Sequence[float], Sequence[float]], comment: str) -> str:
    return (f"\n# {comment}\n[{name}]\nposition_mm = {_toml_list(pose_mm[0])}\n"
            f"rotvec_rad = {_toml_list(pose_mm[1])}\n")


def cell_toml_text(*, title: str, size: tuple[int, int], seed: int = 0, robot_seed: int = 1, delay_s: float = 0.0,
                   scene: str = "flat", defects: int = 24, mount: Optional[str] = None, repeatability_scale: float = 1.0,
                   tcp_offset: Optional[Sequence[float]] = None,
                   part_pose_mm: Optional[tuple[Sequence[float], Sequence[float]]] = None,
                   camera_pose_mm: Optional[tuple[Sequence[float], Sequence[float]]] = None,
                   grip_offset_mm: Optional[tuple[Sequence[float], Sequence[float]]] = None,
                   daemon: bool = True) -> str:
    """The cell.toml of a simulated demo cell (both demo cells' one template).

    ``title``: the first comment line. ``size``: sim image size, px. ``repeatability_scale``: times
    :data:`REPEATABILITY`. ``tcp_offset``: [motion] tcp_offset (m, rad); the poses: (position mm,
    rotation vector rad) for [part_pose], [camera_pose], [grip_offset] (written when given).
    """
    mm = [round(v * repeatability_scale, 6) for v in REPEATABILITY[0]]
    deg = [round(v * repeatability_scale, 6) for v in REPEATABILITY[1]]
    mesh = scene == "mesh"
    lines = [
        f"# {title}",
        "# Both backends are announced as SIMULATED on every run. For the real cell set",
        '# camera = "gphoto2", robot = "ur_rtde" and [ur_rtde] host.',
        'camera = "sim"',
        'robot = "sim"',
    ]
    if mount is not None:
        lines.append(f'mount = "{mount}"')
    lines += [
        "",
        "[sim_camera]",
        f"seed = {seed}",
        f"width = {size[0]}",
        f"height = {size[1]}",
    ]
    if mesh:
        lines += ["# The digital twin: the part's mesh rendered at the pose the robot actually reaches.",
                  'scene = "mesh"', f"defects = {defects}"]
    else:
        lines += ['# The flat synthetic texture through the homography a missed pose causes.', 'scene = "flat"']
    lines += [
        "# Per-shot delay, s. A real 6D Mark II takes about 1.5 s per JPEG (exposure, write,",
        "# USB download); 0 keeps the demo fast. The benchmarks set the realistic value.",
        f"delay_s = {delay_s}",
        "jpeg_quality = 92",
        "",
        "[sim_robot]",
        f"seed = {robot_seed}",
        "# Repeatability error, 1-sigma per tool axis: the pose errors the registration has to recover.",
        f"repeatability_mm = {mm}",
        f"repeatability_deg = {deg}",
        "# 0 = moves take no time; 1 = real time.",
        "time_scale = 0.0",
        "",
        "[motion]",
        "# Conservative: a real arm works near people.",
        "speed_rad_s = 0.25",
        "accel_rad_s2 = 0.5",
        "# The sim needs no settling; a real arm needs about 0.5 s.",
        "settle_s = 0.0",
        "# Arrival check: every joint within this of its waypoint, rad.",
        "joint_tol_rad = 0.002",
    ]
    if tcp_offset is not None:
        lines += ["# tool0 -> the camera's optical centre, m and rad.", f"tcp_offset = {_toml_list(tcp_offset)}"]
    text = "\n".join(lines) + "\n"
    if part_pose_mm is not None:
        text += _pose_table("part_pose", part_pose_mm, "Where the part stands, base frame.")
    if camera_pose_mm is not None:
        text += _pose_table("camera_pose", camera_pose_mm, "The fixed camera's optical frame (x right, y down, z forward), base frame.")
    if grip_offset_mm is not None:
        text += _pose_table("grip_offset", grip_offset_mm, "Where the gripper holds the part: the part frame in the TCP frame.")
    if daemon:
        text += '\n[daemon]\nhost = "127.0.0.1"\nport = 5077\n'
    return text


def part_toml_header(part_id: int, name: str, *, comments: Sequence[str] = (), mesh: Optional[str] = None,
                     pose_mm: Optional[tuple[Sequence[float], Sequence[float]]] = None) -> list[str]:
    """The lines of a demo part.toml before its regions: [part] (id, name, mesh, pose), [camera], [processing]."""
    out = [f"# {c}" for c in comments] + ["[part]", f"id = {part_id}", f'name = "{name}"']
    if mesh is not None:
        out.append(f'mesh = "{mesh}"')
    if pose_mm is not None:
        out.append(f"pose = {{ position_mm = {_toml_list(pose_mm[0])}, rotvec_rad = {_toml_list(pose_mm[1])} }}")
    return out + ["", "[camera]", 'aperture = "22"', 'shutterspeed = "1/100"', 'iso = "5000"', "",
                  "[processing]", "output_size = [500, 500]", 'model = "auto"', 'aspect = "stretch"', ""]


# --------------------------------------------------------------------------- the flat scene's waypoints


def demo_waypoints() -> list[tuple[np.ndarray, np.ndarray]]:
    """The 23 (joint angles rad (6,), TCP pose (6,) m/rad) of the demo part, in region order."""
    c = np.asarray(PART_CENTRE_M)
    spans = np.linspace(-0.10, 0.10, 5)
    tilts = np.linspace(-0.45, 0.45, 5)
    grid = []
    for i, y in enumerate(spans):
        grid += [(y, t) for t in (tilts if i % 2 == 0 else tilts[::-1])]
    grid = grid[1:-1]  # 25 - 2 corners = 23 regions
    out = []
    prev = np.asarray(_HOME_Q)
    for y, t in grid:
        n = np.array([math.sin(t), 0.0, math.cos(t)])
        p = c + np.array([_RADIUS_M * math.sin(t), y, _RADIUS_M * (math.cos(t) - 1.0)])
        z = -n
        x = np.array([0.0, 1.0, 0.0])
        T = np.eye(4)
        T[:3, :3] = np.stack([x, np.cross(z, x), z], axis=1)
        T[:3, 3] = p + _STANDOFF_M * n
        q = K.ik_nearest(T, prev)
        if q is None:  # the numbers are fixed: this is a bug in the geometry above
            raise RuntimeError(f"demo waypoint at span {y} m, tilt {t} rad is out of reach")
        out.append((q, K.matrix_to_pose(K.fk(q))))
        prev = q
    return out


def _mask_for(region: int, size: tuple[int, int]) -> tuple[str, Any]:
    """The demo mask of a region: (kind, value) in calibration px for an image of ``size``."""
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


def _mask_image(region: int, size: tuple[int, int]) -> np.ndarray:
    """An ellipse of surface with a bolt hole out of it: uint8 0/255 (h, w)."""
    w, h = size
    m = np.zeros((h, w), np.uint8)
    cv2.ellipse(m, (w // 2, h // 2), (int(0.45 * w), int(0.42 * h)), 5.0 * region, 0, 360, 255, -1)
    cv2.circle(m, (int(0.68 * w), int(0.35 * h)), int(0.07 * h), 0, -1)
    return m




# --------------------------------------------------------------------------- the mesh scene's waypoints


@dataclass(frozen=True)
class GripperWaypoint:
    """One planned view of the part_in_gripper cell: the plan's view index and roll (rad), the
    joint angles (rad), the TCP pose [x, y, z, rx, ry, rz] (m, rad, base frame) and the nominal
    ``T_camera_part`` (4x4, mm) it gives."""

    view: int
    roll_rad: float
    q: tuple[float, ...]
    tcp_pose: tuple[float, ...]
    T_camera_part: np.ndarray


#: Rolls about the optical axis tried per view, rad (the circular mask makes every roll equivalent).
_ROLLS = tuple(math.radians(a) for a in (0, 30, -30, 60, -60, 90, -90, 120, -120, 150, -150, 180))
#: The planner's reach check's joint limits (the elbow within +-pi: self-collision).
_LIMITS = np.array(ReachConfig().joint_limits)
_LINK_CLEAR_M = 0.07  # arm capsule radius 0.05 m plus margin
_TABLE_CLEAR_M = 0.06


def _pose_m(pose_mm: tuple[Sequence[float], Sequence[float]]) -> np.ndarray:
    return K.pose_to_matrix([*(np.asarray(pose_mm[0], float) / 1000.0), *pose_mm[1]])


def _segment_distance(a: np.ndarray, b: np.ndarray, c: np.ndarray, d: np.ndarray, n: int = 21) -> float:
    """Least distance between segments ab and cd, m (sampled: capsules of 5 cm need no more)."""
    t = np.linspace(0.0, 1.0, n)[:, None]
    return float(np.min(np.linalg.norm((a + t * (b - a))[:, None] - (c + t * (d - c))[None], axis=2)))


def _gripper_states(T_part_cam: np.ndarray, target_m: np.ndarray, T_base_cam: np.ndarray, T_tcp_part: np.ndarray,
                    part_corners_m: np.ndarray) -> list[tuple[np.ndarray, np.ndarray]]:
    """Every (joint angles, base->tool0) that shows the part to the fixed camera as ``T_part_cam``
    (m): IK within the limits, the arm and the part clear of the table, the arm clear of the
    camera and out of its line of sight to the view's target point ``target_m`` (part frame)."""
    Tbt = T_base_cam @ np.linalg.inv(T_part_cam) @ np.linalg.inv(T_tcp_part)
    Tbp = Tbt @ T_tcp_part
    if ((part_corners_m @ Tbp[:3, :3].T + Tbp[:3, 3])[:, 2] < _TABLE_CLEAR_M / 3).any():
        return []
    cam = T_base_cam[:3, 3]
    tgt = Tbp[:3, :3] @ target_m + Tbp[:3, 3]
    sight_end = cam + 0.8 * (tgt - cam)  # the gripper behind the part is not in the way
    out = []
    for q in K.ik(Tbt, q_near=np.asarray(_HOME_Q), limits=_LIMITS):
        o = K.link_frames(q)[:, :3, 3]
        if (o[2:, 2] < _TABLE_CLEAR_M).any():
            continue
        segs = [(o[k], o[k + 1]) for k in range(1, 6)] + [(o[6], Tbp[:3, 3])]
        if min(_segment_distance(a, b, cam, sight_end) for a, b in segs) < _LINK_CLEAR_M:
            continue
        out.append((q, Tbt))
    return out


def plan_gripper_waypoints(
    mesh_path: Path | str,
    *,
    camera: CameraModel = CameraModel(),
    camera_pose_mm: tuple[Sequence[float], Sequence[float]] = CAMERA_POSE_MM,
    grip_offset_mm: tuple[Sequence[float], Sequence[float]] = GRIP_OFFSET_MM,
    seed: int = 0,
    area_per_sample_mm2: float = 100.0,
) -> tuple[list[GripperWaypoint], float, int]:
    """Plan the part_in_gripper cell's waypoints from the part's mesh (mm, part frame).

    The planner (:func:`imgpipe.plan.plan_mesh`, the gripper's side, below the part frame's z = 0,
    excluded like a table) gives each view as the camera's pose in the part frame; the arm's pose
    is ``T_base_tcp = T_base_cam · T_cam_part · T_part_tcp`` (``camera_pose_mm`` the fixed camera
    in the base frame, ``grip_offset_mm`` the part in the TCP frame), tried at the rolls about the
    optical axis in turn until one is reachable (:func:`_gripper_states`). The reachable views are
    ordered in joint space (:func:`imgpipe.plan.order.order_views`), each taking the IK branch
    nearest the previous waypoint (the first: nearest the home pose).

    Returns
    -------
    (waypoints in visiting order, coverage of the inspectable surface by them (planner's samples),
    number of planned views).
    """
    res = plan_mesh(mesh_path, camera=camera, seed=seed, area_per_sample_mm2=area_per_sample_mm2,
                    table=Plane((0.0, 0.0, 0.0), (0.0, 0.0, 1.0)), order=False)
    T_base_cam, T_tcp_part = _pose_m(camera_pose_mm), _pose_m(grip_offset_mm)
    lo, hi = res.mesh.bounds / 1000.0
    corners = np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])])
    P, D = res.views.positions, res.views.directions
    states: dict[int, list[tuple[float, np.ndarray, np.ndarray]]] = {}
    for i in range(res.n_views):
        target = (P[i] + camera.focus_mm * D[i] / np.linalg.norm(D[i])) / 1000.0
        for roll in _ROLLS:
            Tpc = camera_frames(P[i : i + 1], D[i : i + 1], np.array([roll]))[0]
            got = [(roll, q, Tbt) for q, Tbt in _gripper_states(Tpc, target, T_base_cam, T_tcp_part, corners)]
            if got:
                states[i] = got  # the first roll that works: every branch of it
                break
    ok = sorted(states)
    if not ok:
        return [], 0.0, res.n_views
    order = order_views(P[ok], np.array([states[i][0][1] for i in ok])).order
    out, prev = [], np.asarray(_HOME_Q)
    for k in order:
        i = ok[int(k)]
        roll, q, Tbt = min(states[i], key=lambda s: float(np.linalg.norm(s[1] - prev)))
        tcp = K.matrix_to_pose(Tbt)
        T = sim.camera_part_transform("part_in_gripper", tcp, camera_pose_mm=camera_pose_mm, grip_offset_mm=grip_offset_mm)
        out.append(GripperWaypoint(view=i, roll_rad=float(roll), q=tuple(float(v) for v in q),
                                   tcp_pose=tuple(float(v) for v in tcp), T_camera_part=T))
        prev = q
    return out, coverage_fraction(res.cov[ok], res.inspectable), res.n_views


#: How far beyond the depth of field a region's mask reaches, in depths of field (each side): there the
#: blur is at most about twice the circle of confusion, ~11 px at full resolution, 1.4 px of a 500x500
#: output of a 98 mm footprint, well under an 11 px defect. Beyond it the surface has no texture the pose
#: warp can follow (its parallax is then not measured: the shot would be quarantined).
MASK_DEPTH_MARGIN = 1.0


def mask_depth_band(camera: CameraModel) -> tuple[float, float]:
    """(near, far) mm along the optical axis that a demo region's mask keeps: the depth of field
    widened by :data:`MASK_DEPTH_MARGIN` depths of field on each side."""
    return (camera.near_mm - MASK_DEPTH_MARGIN * camera.dof_mm, camera.far_mm + MASK_DEPTH_MARGIN * camera.dof_mm)


def band_silhouette(surface: Any, T_camera_part: np.ndarray, size: tuple[int, int], *, step: int = 4) -> np.ndarray:
    """The part's silhouette (bool (h, w)) in a calibration view (``T_camera_part``, mm; ``size`` px,
    the planner's camera), within :func:`mask_depth_band`: what of a region's circle both demos'
    masks keep (:func:`imgpipe.sim.silhouette`, ``step`` x coarser, upsampled)."""
    cam = CameraModel()
    return sim.silhouette(surface, sim.intrinsics(cam, size), T_camera_part, size, step=step, depth_mm=mask_depth_band(cam))


def _silhouette_mask(surface: Any, T_camera_part: np.ndarray, size: tuple[int, int],
                     circle: tuple[float, float, float]) -> tuple[str, Any]:
    """A region's mask: the planner's circle (px) AND the part's silhouette in the calibration view,
    within :func:`mask_depth_band` (the tent walls around a thin part are not inspection surface,
    nor is a surface far out of focus). ("circle", [cx, cy, r]) when the part fills the circle,
    else ("image", uint8 0/255 (h, w))."""
    w, h = size
    c = np.zeros((h, w), np.uint8)
    cv2.circle(c, (int(round(circle[0])), int(round(circle[1]))), int(round(circle[2])), 255, -1)
    m = np.where(band_silhouette(surface, T_camera_part, size), c, 0).astype(np.uint8)
    if np.count_nonzero(c & ~m) <= 0.001 * np.count_nonzero(c):
        return "circle", [round(float(v), 1) for v in circle]
    return "image", m


def _mesh_regions(ws: Workspace, size: tuple[int, int], vane: Any, seed: int, area_per_sample_mm2: float,
                  regions: Optional[Sequence[int]]) -> tuple[list[str], str]:
    """Plan part 1 from its mesh and write its masks: the [[region]] lines, and a summary comment."""
    mesh_path = ws.part_dir(1) / MESH_NAME
    if not mesh_path.exists():
        atomic_write_bytes(mesh_path, sim.make_vane(vane).export(file_type="stl"))
    camera = CameraModel(image_px=tuple(size))
    wps, cov, n_views = plan_gripper_waypoints(mesh_path, camera=camera, seed=seed, area_per_sample_mm2=area_per_sample_mm2)
    surface = sim.surface_mesh(load_mesh(mesh_path).mesh)
    circle = camera.mask_circle_px()
    lines = []
    for rid, wp in enumerate(wps, start=1):
        if regions is not None and rid not in regions:
            continue
        kind, val = _silhouette_mask(surface, wp.T_camera_part, size, circle)
        if kind == "image":
            ok, buf = cv2.imencode(".png", val, [cv2.IMWRITE_PNG_BILEVEL, 1])
            atomic_write_bytes(ws.masks_dir(1) / mask_name(rid), buf.tobytes())
            mask = f'"{mask_name(rid)}"'
        else:
            mask = f"{{ circle = {_toml_list(val)} }}"
        lines += [
            f"[[region]]  # plan view {wp.view}, roll {wp.roll_rad:.3f} rad",
            f"id = {rid}",
            f'calibration = "{calibration_name(rid)}"',
            f"mask = {mask}",
            f"waypoint = {_toml_list(wp.q)}",
            f"tcp_pose = {_toml_list(wp.tcp_pose)}",
            "",
        ]
    note = (f"{len(wps)} regions: the reachable ones of {n_views} views planned from the mesh, "
            f"covering {cov:.1%} of its inspectable surface (imgpipe.demo.plan_gripper_waypoints).")
    return lines, note


def write_workspace(
    root: Path | str,
    *,
    scene: str = "flat",
    size: tuple[int, int] = FULL_SIZE,
    regions: Optional[Sequence[int]] = None,
    delay_s: float = 0.0,
    seed: int = 0,
    robot_seed: int = 1,
    overwrite: bool = False,
    vane: sim.VaneParams = sim.VaneParams(),
    area_per_sample_mm2: float = 100.0,
) -> Workspace:
    """Write the demo workspace into ``root``.

    Parameters
    ----------
    scene : ``"mesh"``: the shipped demo, the manual cell (part_in_gripper) rendering the vane,
        regions planned from its mesh (needs the twin's extras, ``imgpipe[sim]``); ``"flat"``: the
        23-region flat-texture layout tests and fixtures use.
    size : sim camera (and calibration image) size, px; masks are laid out for it.
    regions : which regions to include (default all).
    delay_s : the sim camera's per-shot delay, s.
    overwrite : replace an existing cell.toml / part.toml (masks are always rewritten).
    vane, area_per_sample_mm2 : mesh scene: the part's design (written as ``vane.stl`` when the
        file is missing) and the planner's surface area per coverage sample, mm^2.

    Returns
    -------
    The workspace.
    """
    if scene not in ("flat", "mesh"):
        raise ValueError(f"scene {scene!r}: expected 'flat' or 'mesh'")
    root = Path(root)
    ws = Workspace(root)
    for d in (ws.calibration, ws.masks, ws.capture, ws.part_dir(1), ws.masks_dir(1)):
        d.mkdir(parents=True, exist_ok=True)
    if scene == "mesh":
        cell = cell_toml_text(
            title="The demo cell: a simulated UR5e holds the demo vane under a fixed, simulated Canon EOS 6D Mark II.",
            size=size, seed=seed, robot_seed=robot_seed, delay_s=delay_s, scene="mesh", mount="part_in_gripper",
            camera_pose_mm=CAMERA_POSE_MM, grip_offset_mm=GRIP_OFFSET_MM)
        region_lines, note = _mesh_regions(ws, size, vane, seed, area_per_sample_mm2, regions)
        part_lines = part_toml_header(1, "stator vane (demo)", mesh=MESH_NAME, comments=[
            "Part 1: the demo stator vane (vane.stl, mm, part frame), held by its root block.",
            note,
            "Waypoints: joint angles, rad (UR order base..wrist 3); tcp_pose: [x, y, z, rx, ry, rz], m and rad.",
            "Calibration images are made by 'imgpipe calibrate --part 1' and not committed.",
        ]) + region_lines
    else:
        cell = cell_toml_text(title="The demo cell (flat scene): a simulated UR5e and a simulated Canon EOS 6D Mark II.",
                              size=size, seed=seed, robot_seed=robot_seed, delay_s=delay_s, scene="flat")
        part_lines = part_toml_header(1, "stator vane (demo)", pose_mm=([1000 * v for v in PART_CENTRE_M], (0.0, 0.0, 0.0)),
                                      comments=["Part 1: a stator-vane-like part (23 regions), the flat demo part.",
                                                "Waypoints: joint angles, rad (UR order base..wrist 3); tcp_pose: [x, y, z, rx, ry, rz], m and rad.",
                                                "Calibration images are made by 'imgpipe calibrate --part 1' and not committed."])
        part_lines += _flat_regions(ws, size, regions)
    for path, text in ((ws.cell_toml, cell), (ws.part_toml(1), "\n".join(part_lines))):
        if overwrite or not path.exists():
            atomic_write_bytes(path, text.encode("utf-8"))
    return ws


def _flat_regions(ws: Workspace, size: tuple[int, int], regions: Optional[Sequence[int]]) -> list[str]:
    ids = list(regions) if regions is not None else list(range(1, N_REGIONS + 1))
    wps = demo_waypoints()
    lines: list[str] = []
    for rid in ids:
        q, pose = wps[rid - 1]
        kind, val = _mask_for(rid, size)
        if kind == "image":
            mask = f'"{val}"'
            ok, buf = cv2.imencode(".png", _mask_image(rid, size), [cv2.IMWRITE_PNG_BILEVEL, 1])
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
            f"waypoint = {_toml_list(q)}",
            f"tcp_pose = {_toml_list(pose)}",
            "",
        ]
    return lines


# --------------------------------------------------------------------------- the demo run


def ground_truth_errors(ws: Workspace, part: int, run: str) -> dict[int, float]:
    """Per region: mean corner error, px, between registration's matrix and the sim's true H.

    The true H is in the chosen shot's journal record (``exif["sim_H"]``); the
    recovered one is ``manifest.csv``'s ``matrix``. Regions without both are left out.
    """
    run_dir = ws.capture_dir(part) / run
    chosen = select_shots(Journal(run_dir).records())
    records = {r.file: r for r in read_dataset_manifest(ws.dataset_dir(part, run), missing_ok=True)}
    out = {}
    for region, sel in chosen.items():
        rec = records.get(sel.shot.file)
        H_true = (sel.shot.exif or {}).get("sim_H")
        if rec is None or rec.matrix is None or not H_true:
            continue
        size = image_size(run_dir / sel.shot.file)
        out[region] = synth.corner_error(rec.matrix, np.array(json.loads(H_true)), size)
    return out


@dataclass
class DemoResult:
    workspace: Path
    created: bool
    calibration: Any = None
    capture: Any = None
    #: The processed dataset (process_run's result), when the capture ran.
    processed: Any = None
    dataset_dir: Optional[Path] = None
    counts: dict[str, int] = field(default_factory=dict)
    #: Flat scene: region -> mean corner error, px, vs the simulator's true homography.
    gt_error_px: dict[int, float] = field(default_factory=dict)
    #: Mesh scene: region -> (mean, p95) true registration error, full-resolution px, of the warp
    #: used, against the twin's truth (manifest.csv's true_err_* columns).
    true_error_px: dict[int, tuple[float, float]] = field(default_factory=dict)
    #: The sim camera's scene ("mesh" | "flat").
    scene: str = "flat"
    seconds: dict[str, float] = field(default_factory=dict)


def run_demo(
    ws: Workspace,
    *,
    part: int = 1,
    progress: Optional[Callable[[dict], None]] = None,
    confirm: Optional[Callable[[Any], bool]] = None,
    yes: bool = False,
    reshoot: int = 1,
    on_open: Optional[Callable[[Any, Any], None]] = None,
) -> DemoResult:
    """Calibrate where needed, capture ``part`` with processing, summarise.

    An empty (or new) workspace folder gets the demo workspace written first.
    """
    created = False
    if not ws.cell_toml.exists():
        if ws.root.exists() and any(ws.root.iterdir()):
            raise ConfigError(
                f"{ws.cell_toml}: not found, and {ws.root} is not empty; run 'imgpipe demo' in the repository root "
                "(the demo workspace) or pass --workspace NEW_FOLDER to have the demo workspace written there"
            )
        write_workspace(ws.root, scene="mesh")
        created = True
    res = DemoResult(workspace=ws.root, created=created)
    cell = load_workspace_cell(ws)
    res.scene = cell.sim_camera.scene if cell.camera == "sim" else "real"
    t0 = time.perf_counter()
    with devices(cell, ws, on_open=(lambda d: on_open(cell, d)) if on_open else None) as dev:
        res.calibration = calibrate.run_calibration(
            ws, part, robot=dev.robot, camera=dev.camera, daemon=dev.daemon, cell=cell, only_missing=True,
            progress=progress, confirm=confirm, yes=yes,
        )
        t1 = time.perf_counter()
        res.seconds["calibrate"] = t1 - t0
        if res.calibration is not None and res.calibration.fault:
            return res
        plan = capture.plan_capture(ws, part, cell=cell)
        engine = capture.CaptureEngine(plan, robot=dev.robot, shooter=dev.shooter(),
                                       options=capture.RunOptions(yes=yes, confirm=confirm))
        if progress is not None:
            engine.subscribe(progress)
        live = live_processing.attach(engine, workspace=ws, reshoot=reshoot)
        res.capture = engine.run()
        res.processed = live.processed
        res.seconds["capture"] = time.perf_counter() - t1
    res.dataset_dir = ws.dataset_dir(part, plan.run)
    processed = res.processed
    if processed is not None:
        for r in processed.records:
            res.counts[r.status.value] = res.counts.get(r.status.value, 0) + 1
            if r.true_err_mean_px is not None:
                res.true_error_px[r.region] = (r.true_err_mean_px, r.true_err_p95_px)
    if cell.camera == "sim" and res.scene == "flat":
        res.gt_error_px = ground_truth_errors(ws, part, plan.run)
    res.seconds["total"] = time.perf_counter() - t0
    return res


def true_error_summary(true_error_px: dict[int, tuple[float, float]]) -> dict[str, Any]:
    """Mean (of the per-region means), median and worst p95 of a run's true errors, px, and the
    region count (None values when there are none): what both demos print."""
    errs = list(true_error_px.values())
    return {
        "mean": round(float(np.mean([e[0] for e in errs])), 3) if errs else None,
        "p95_median": round(float(np.median([e[1] for e in errs])), 3) if errs else None,
        "p95_worst": round(float(max(e[1] for e in errs)), 3) if errs else None,
        "regions": len(errs),
    }
