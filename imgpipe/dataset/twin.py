"""Processing with the digital twin: the pose warp on curved regions, and registration's true error.

For a part with a mesh (part.toml ``[part] mesh``) in a cell whose layout is known (cell.toml
``mount`` with its poses), :func:`correct` replaces the plain homography warp by the pose warp of
:func:`imgpipe.core.residual.residual_from_pose`, and its gates can quarantine the shot. The
pose warp needs the calibration image's ``T_camera_part``; it is derived, as a real cell has
to, from the robot's pose at the calibration shot (:func:`imgpipe.capture.journal.calibration_shot_pose`:
the calibration run's journal, else the region's taught ``tcp_pose``) and the mount
(:func:`calibration_pose`). No truth is used for it, neither the calibration image's nor the shot's.

When the images have a truth (``IMG.truth.json``, a simulated run), :func:`true_error_values`
measures the warp actually used against it (:mod:`imgpipe.core.true_error`) for
``manifest.csv``: ``true_err_mean_px``, ``true_err_p95_px`` (full-resolution px, inside the
region's mask; empty for real shots).

Skipped (None / empty columns): parts without a mesh, cells without a mount, regions without a
calibration pose. When the twin's extras (``imgpipe[sim]``, ``imgpipe[plan]``) are missing, a mesh
part is processed with the homography only, and that is announced once per process (a warning
naming the extra to install).
"""

from __future__ import annotations

import dataclasses
import warnings
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Optional

import cv2
import numpy as np

from imgpipe.capture.journal import calibration_shot_pose
from imgpipe.config import Cell, ConfigError, Limits, Part, load_workspace_cell
from imgpipe.core import residual, true_error
from imgpipe.core.masks import MaskError, rasterize
from imgpipe.imageio import ImageError, read_image
from imgpipe.workspace import Workspace

__all__ = ["TRUE_ERROR_COLUMNS", "TwinRegion", "twin_region", "correct", "true_error_values", "TRUE_ERROR_STEP",
           "part_surface", "fit_limits", "calibration_pose", "cell_camera_part", "workspace_cell"]

TRUE_ERROR_COLUMNS = ("true_err_mean_px", "true_err_p95_px")
#: The true error is evaluated at every TRUE_ERROR_STEP-th full-resolution pixel inside the mask.
TRUE_ERROR_STEP = 8


@dataclass(frozen=True)
class TwinRegion:
    """A region's twin geometry, once per worker: the calibration pose and the surface behind
    its pixels, on the refinement grid (the pose warp) and on the true-error grid."""

    K: np.ndarray
    #: The calibration image's T_camera_part (mm), derived from the robot's pose and the mount.
    T_calibration: np.ndarray
    #: Where that pose came from: "recorded" (the image's pose record), "journal" (an older calibration run's record) or "taught" (part.toml).
    pose_source: str
    size: tuple[int, int]
    grid_scale: tuple[float, float]
    grid_image: np.ndarray  # the calibration image (gray) on the refinement grid
    grid_mask: np.ndarray
    grid_points: np.ndarray  # (h, w, 3) part mm, NaN off the part
    # The true-error grid, from the calibration image's truth (empty without one: a real cell).
    err_px: np.ndarray  # (n, 2) calibration px inside the mask, on the part
    err_depth: np.ndarray  # (n,) mm
    err_K: Optional[np.ndarray] = None
    err_T: Optional[np.ndarray] = None
    #: (n, 3) part mm: the design's points behind err_px, and the calibration part's own offset from them
    #: (its form; None: the design's); err_surface the design's surface (imgpipe.sim.SurfaceMesh) they lie on.
    err_material: Optional[np.ndarray] = None
    err_face: Optional[np.ndarray] = None  # (n,) the design mesh's triangle of each
    err_offset: Optional[np.ndarray] = None
    err_surface: Any = None
    #: Why the calibration image's truth sidecar could not be used (None: read, or there is none).
    truth_problem: Optional[str] = None


_cache: dict[tuple, Optional[TwinRegion]] = {}
#: calibration_pose's default cell: the one of the workspace, read there.
_OWN = object()
_meshes: dict[tuple, Any] = {}


def _stamp(p: Path) -> tuple:
    try:
        st = p.stat()
        return (str(p), st.st_mtime_ns, st.st_size)
    except OSError:
        return (str(p), -1, -1)


#: What has been announced in this process (once each: a batch has many shots).
_warned: set[str] = set()


def _announce(reason: str) -> None:
    """Say once per process that mesh parts get the homography only here, and why (naming the extra)."""
    if reason in _warned:
        return
    _warned.add(reason)
    warnings.warn(f"imgpipe process: parts with a mesh are registered with the homography only (no pose warp, "
                  f"no true error): {reason}", RuntimeWarning, stacklevel=3)


def _sim():
    try:
        from imgpipe import sim  # the twin: trimesh ([plan]) and moderngl ([sim]), only for parts with a mesh
    except ImportError as e:
        module = getattr(e, "name", None) or str(e)
        extra = "plan" if module.split(".")[0] in ("trimesh", "embreex", "rtree", "scipy") else "sim"
        _announce(f"the twin needs the '{extra}' extra ({module} is not installed): pip install 'imgpipe[{extra}]'")
        return None
    return sim


def cell_camera_part(sim, cell: Cell, part: Part, tcp_pose, region_id: Optional[int] = None) -> Optional[np.ndarray]:
    """``T_camera_part`` (4x4, mm) of a TCP pose (m, rad, base frame) in the cell's layout
    (:func:`imgpipe.sim.camera_part_transform`); None when the cell has no mount or lacks the
    mount's poses (camera_on_arm: part.toml ``[part.pose]`` or cell.toml ``[part_pose]``;
    part_in_gripper: ``[camera_pose]`` and ``[grip_offset]``). ``region_id``: the part stands at that
    region's fixture set-up (:meth:`imgpipe.config.Part.pose_for`)."""
    pp = (part.pose if region_id is None else part.pose_for(region_id)) or cell.part_pose
    try:
        return sim.camera_part_transform(
            cell.mount, tcp_pose,
            part_pose_mm=None if pp is None else (pp.position_mm, pp.rotvec_rad),
            camera_pose_mm=None if cell.camera_pose is None else (cell.camera_pose.position_mm, cell.camera_pose.rotvec_rad),
            grip_offset_mm=None if cell.grip_offset is None else (cell.grip_offset.position_mm, cell.grip_offset.rotvec_rad))
    except ValueError:
        return None


def workspace_cell(workspace: Optional[Workspace], part: Part) -> Optional[Cell]:
    """The cell definition (cell.toml) of ``workspace``, else of the workspace around the part's
    calibration folder; None when there is none or it does not load (the pose warp then has no mount)."""
    ws = workspace or Workspace.of_part_folder(part.calibration_dir)
    if ws is None or not ws.cell_toml.is_file():
        return None
    try:
        return load_workspace_cell(ws)
    except ConfigError:
        return None


def calibration_pose(part: Part, region_id: int, *, workspace: Optional[Workspace] = None, cell: Any = _OWN,
                     calibration_sha256: Optional[str] = None) -> Optional[tuple[np.ndarray, str]]:
    """The calibration image's ``T_camera_part`` (4x4, mm: part frame -> OpenCV camera frame) and
    the pose's source ("journal" | "taught", see :func:`imgpipe.capture.journal.calibration_shot_pose`),
    from the robot's pose at the calibration shot and the cell's mount; None when either is missing
    (no workspace around the part, no mount, no pose). Uses no truth.

    Resolved once per region in the parent (:class:`imgpipe.dataset.shot.ShotTasks`), which passes
    what it has already: ``workspace`` (default: the one around the part's calibration folder),
    ``cell`` (:func:`workspace_cell`; default: read here) and the calibration image's SHA-256
    (default: hashed here).
    """
    sim = _sim()
    ws = workspace or Workspace.of_part_folder(part.calibration_dir)
    if sim is None or ws is None:
        return None
    if cell is _OWN:
        cell = workspace_cell(ws, part)
    if cell is None or cell.mount is None:
        return None
    tcp, source = calibration_shot_pose(ws, part, region_id, sha256=calibration_sha256)
    if tcp is None:
        return None
    T = cell_camera_part(sim, cell, part, tcp, region_id)
    return None if T is None else (T, source)


def twin_region(part: Part, region_id: int, context: Any, pose: Optional[tuple[Any, str]]) -> Optional[TwinRegion]:
    """The region's twin geometry (cached), or None when the part has no mesh, the calibration
    image no pose, or the twin cannot run here. ``context``: the region's
    :class:`imgpipe.dataset.regions.RegionContext`; ``pose``: the calibration image's
    ``(T_camera_part, source)`` as :func:`calibration_pose` resolved it in the parent (the 4x4 as an
    array or nested tuples, mm)."""
    if part.mesh is None or pose is None:
        return None
    region = part.region(region_id)
    sim = _sim()
    if sim is None:
        return None
    tpath = sim.truth_path(region.calibration)
    key = (_stamp(region.calibration), _stamp(tpath), _stamp(part.mesh), np.asarray(pose[0], dtype=np.float64).tobytes(),
           pose[1], region.mask, context.params)
    if key in _cache:
        return _cache[key]
    _cache.clear()  # one region's grids at a time per worker
    _cache[key] = tw = _build(sim, part, region, tpath, context, pose)
    return tw


def part_surface(sim, mesh_path: Path):
    """The prepared surface (:func:`imgpipe.sim.surface_mesh`) of a part mesh, cached by file."""
    key = _stamp(mesh_path)
    s = _meshes.get(key)
    if s is None:
        from imgpipe.plan.mesh import load_mesh  # the planner's loader needs trimesh ([plan]), like the twin

        _meshes.clear()
        s = _meshes[key] = sim.surface_mesh(load_mesh(mesh_path).mesh)
    return s


def _build(sim, part: Part, region, tpath: Path, ctx, pose: tuple[Any, str]) -> Optional[TwinRegion]:
    T, source = np.asarray(pose[0], dtype=np.float64), pose[1]
    try:
        surf = part_surface(sim, part.mesh)
        mask_img = read_image(region.mask.path, allow_gray=True).image if region.mask.kind == "image" else None
        mask = rasterize(region.mask, ctx.size, image=mask_img)
    except (ValueError, OSError, ImageError, MaskError):
        return None
    truth, truth_problem = None, None
    if tpath.exists():  # the true error only: the pose warp goes on without it
        try:
            truth = sim.read_truth(tpath)
        except ValueError as e:
            truth_problem = f"calibration image's truth: {e}"
    if truth is not None and tuple(truth["size"]) != tuple(ctx.size):
        truth, truth_problem = None, f"{tpath}: truth of another image size than the calibration image {ctx.size[0]}x{ctx.size[1]} px; re-render it"
    K = sim.intrinsics(size=tuple(ctx.size))  # the planner's camera model at the calibration image's size
    ref = ctx.reference
    gimg = ref.refine_image
    gs = tuple(float(v) for v in ref.refine_scale)
    gh, gw = gimg.shape
    err_px, err_depth, err_mat, err_face, err_off = np.zeros((0, 2)), np.zeros(0), None, None, None
    form = None
    if truth is not None:
        try:
            form = sim.truth_form(truth)  # the calibration part's own surface, for the truth
        except ValueError as e:
            truth, truth_problem = None, f"calibration image's truth: {e}"
    try:
        g = sim.render_geometry(surf, residual.scaled_intrinsics(K, gs), T, (gw, gh))  # the design: all a real cell knows
        if truth is not None:
            (ew, eh), px = true_error.grid_points(ctx.size, TRUE_ERROR_STEP)
            ge = sim.render_geometry(sim.vary_form(surf, form), true_error.grid_intrinsics(truth["K"], TRUE_ERROR_STEP),
                                     truth["T_camera_part"], (ew, eh), faces=True)
            ix = px.astype(int)
            inside = ge.mask.ravel() & mask[ix[:, 1], ix[:, 0]]
            err_px, err_depth = px[inside], ge.depth.ravel()[inside].astype(np.float64)
            err_mat, err_face = ge.point.reshape(-1, 3)[inside].astype(np.float64), ge.face.ravel()[inside]
            err_off = None if form is None else sim.form_offset(surf, form, err_mat, err_face)
    except sim.RendererUnavailable as e:  # no moderngl ([sim]) or no EGL: the message names what to install
        _announce(str(e))
        return None
    gmask = cv2.resize(mask.astype(np.uint8), (gw, gh), interpolation=cv2.INTER_NEAREST) > 0
    return TwinRegion(K=K, T_calibration=T, pose_source=source, size=tuple(ctx.size), grid_scale=gs, grid_image=gimg,
                      grid_mask=gmask, grid_points=np.where(g.mask[..., None], g.point, np.nan).astype(np.float32),
                      err_px=err_px, err_depth=err_depth,
                      err_K=None if truth is None else truth["K"], err_T=None if truth is None else truth["T_camera_part"],
                      err_material=err_mat, err_face=err_face, err_offset=err_off, err_surface=surf, truth_problem=truth_problem)


def fit_limits(limits: Limits, tw: Optional[TwinRegion]) -> Limits:
    """The registration limits where the pose warp follows: a homography's inlier RMSE and
    non-affine part on a steep region are parallax, which the pose warp explains and its own gate
    (the flow's deviation from the fitted pose) checks, so those two limits are relaxed x4."""
    if tw is None:
        return limits
    return dataclasses.replace(limits, max_rmse_px=4 * limits.max_rmse_px, max_nonaffine_px=4 * limits.max_nonaffine_px)


def correct(shot: np.ndarray, reduction: int, matrix: np.ndarray, tw: TwinRegion,
            options: residual.ResidualOptions = residual.ResidualOptions()) -> tuple[Optional[residual.ResidualField], Optional[str]]:
    """The pose warp's residual field for a shot decoded at ``1/reduction``, and the gates'
    reason to quarantine (None when it passes)."""
    s = 1.0 / reduction
    field, _ = residual.residual_from_pose(shot, tw.grid_image, matrix, tw.grid_mask, tw.grid_points, tw.K, tw.T_calibration,
                                     shot_scale=(s, s), calibration_scale=tw.grid_scale, options=options)
    return field, residual.residual_problem(field, options)


def true_error_values(shot_path: Path, matrix: np.ndarray, field: Optional[residual.ResidualField],
                      tw: Optional[TwinRegion]) -> tuple[dict[str, Optional[float]], Optional[str]]:
    """``true_err_mean_px`` / ``true_err_p95_px`` (full-resolution px) of the warp used (``matrix`` and
    ``field``) against the shot's truth: fields of a ShotRecord, None when the shot has no truth (a real shot);
    and a one-line problem when the shot has a truth sidecar that cannot be used (unreadable, or the
    calibration image's is), so that the empty columns are not taken for a real shot's."""
    empty: dict[str, Optional[float]] = {c: None for c in TRUE_ERROR_COLUMNS}
    if tw is None:  # before _sim(): a part without a mesh must not import the twin
        return empty, None
    sim = _sim()
    if sim is None:
        return empty, None
    has_truth = sim.truth_path(shot_path).exists()
    if len(tw.err_px) == 0 or tw.err_T is None:
        if has_truth and tw.truth_problem:
            return empty, f"true error not measured: {tw.truth_problem}"
        return empty, None
    if not has_truth:
        return empty, None
    try:
        truth = sim.read_truth(shot_path)
    except ValueError as e:
        return empty, f"true error not measured: {e}"
    f = None if field is None else field.at(tw.err_px)
    try:
        offset = _form_offset(sim, truth, tw)
    except ValueError as e:
        return empty, f"true error not measured: {e}"
    e = true_error.true_error(matrix, tw.err_px, tw.err_depth, tw.err_K, tw.err_T, truth["K"], truth["T_camera_part"],
                      residual_px=f, offset_mm=offset)
    if e.n == 0:
        return empty, None
    return {"true_err_mean_px": float(e.mean_px), "true_err_p95_px": float(e.p95_px)}, None


def _form_offset(sim, truth: dict, tw: TwinRegion) -> Optional[np.ndarray]:
    """(n, 3) part mm at the true-error points: the shot's part's surface relative to the
    calibration part's (two parts of one design, each with its own form); None: one form."""
    form = sim.truth_form(truth)
    if tw.err_material is None or (form is None and tw.err_offset is None):
        return None
    own = sim.form_offset(tw.err_surface, form, tw.err_material, tw.err_face)
    return own if tw.err_offset is None else own - tw.err_offset
