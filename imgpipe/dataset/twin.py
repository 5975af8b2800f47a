"""Processing with the digital twin: the pose warp on curved regions, and registration's true error.

For a part with a mesh (part.toml ``[part] mesh``) whose calibration image has its pose
(``IMG.truth.json`` beside it, written by the twin; in the twin the calibration pose is the
region's taught pose), :func:`correct` replaces the plain homography warp by the pose warp of
:func:`imgpipe.core.residual.residual_from_pose` (the shot's own truth is never used for it),
and its gates can quarantine the shot. When the shot has a truth too (a simulated run),
:func:`true_error_columns` measures the warp actually used against it
(:mod:`imgpipe.core.true_error`) for ``manifest.csv``: ``true_err_mean_px``,
``true_err_p95_px`` (full-resolution px, inside the region's mask; empty for real shots).

Everything here is skipped (None / empty columns) for parts without a mesh, calibration images
without a truth, or when the twin's extras (``imgpipe[sim]``, ``imgpipe[plan]``) are missing.
"""

from __future__ import annotations

import dataclasses

from dataclasses import dataclass
from pathlib import Path
from typing import Any, Optional

import cv2
import numpy as np

from imgpipe.config import Limits, Part
from imgpipe.core import residual as rs
from imgpipe.core import true_error as te
from imgpipe.core.masks import MaskError, rasterize
from imgpipe.imageio import ImageError, read_image

__all__ = ["TRUE_ERROR_COLUMNS", "TwinRegion", "twin_region", "correct", "true_error_values", "TRUE_ERROR_STEP",
           "part_surface", "fit_limits"]

TRUE_ERROR_COLUMNS = ("true_err_mean_px", "true_err_p95_px")
#: The true error is evaluated at every TRUE_ERROR_STEP-th full-resolution pixel inside the mask.
TRUE_ERROR_STEP = 8


@dataclass(frozen=True)
class TwinRegion:
    """A region's twin geometry, once per worker: the calibration pose and the surface behind
    its pixels, on the refinement grid (the pose warp) and on the true-error grid."""

    K: np.ndarray
    T_calibration: np.ndarray
    size: tuple[int, int]
    grid_scale: tuple[float, float]
    grid_image: np.ndarray  # the calibration image (gray) on the refinement grid
    grid_mask: np.ndarray
    grid_points: np.ndarray  # (h, w, 3) part mm, NaN off the part
    err_px: np.ndarray  # (n, 2) calibration px inside the mask, on the part
    err_depth: np.ndarray  # (n,) mm


_cache: dict[tuple, Optional[TwinRegion]] = {}
_meshes: dict[tuple, Any] = {}


def _stamp(p: Path) -> tuple:
    try:
        st = p.stat()
        return (str(p), st.st_mtime_ns, st.st_size)
    except OSError:
        return (str(p), -1, -1)


def _sim():
    try:
        from imgpipe import sim  # the twin: trimesh ([plan]) and moderngl ([sim]), only for parts with a mesh
    except ImportError:
        return None
    return sim


def twin_region(part: Part, region_id: int, context: Any) -> Optional[TwinRegion]:
    """The region's twin geometry (cached), or None when the part has no mesh, the calibration
    image no truth, or the twin cannot run here. ``context``: the region's
    :class:`imgpipe.dataset.process.RegionContext`."""
    if part.mesh is None:
        return None
    region = part.region(region_id)
    sim = _sim()
    if sim is None:
        return None
    tpath = sim.truth_path(region.calibration)
    key = (_stamp(region.calibration), _stamp(tpath), _stamp(part.mesh), region.mask, context.params)
    if key in _cache:
        return _cache[key]
    _cache.clear()  # one region's grids at a time per worker
    _cache[key] = tw = _build(sim, part, region, tpath, context)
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


def _build(sim, part: Part, region, tpath: Path, ctx) -> Optional[TwinRegion]:
    if not tpath.is_file():
        return None
    try:
        truth = sim.read_truth(tpath)
        surf = part_surface(sim, part.mesh)
        mask_img = read_image(region.mask.path, allow_gray=True).image if region.mask.kind == "image" else None
        mask = rasterize(region.mask, ctx.size, image=mask_img)
    except (ValueError, OSError, ImageError, MaskError):
        return None
    K, T = truth["K"], truth["T_camera_part"]
    if tuple(truth["size"]) != tuple(ctx.size):
        return None
    ref = ctx.reference
    gimg = ref.refine_image
    gs = tuple(float(v) for v in ref.refine_scale)
    gh, gw = gimg.shape
    try:
        g = sim.render_geometry(surf, rs.scaled_intrinsics(K, gs), T, (gw, gh))
        (ew, eh), px = te.grid_points(ctx.size, TRUE_ERROR_STEP)
        ge = sim.render_geometry(surf, te.grid_intrinsics(K, TRUE_ERROR_STEP), T, (ew, eh))
    except sim.RendererUnavailable:
        return None
    gmask = cv2.resize(mask.astype(np.uint8), (gw, gh), interpolation=cv2.INTER_NEAREST) > 0
    ix = px.astype(int)
    inside = ge.mask.ravel() & mask[ix[:, 1], ix[:, 0]]
    return TwinRegion(K=K, T_calibration=T, size=tuple(ctx.size), grid_scale=gs, grid_image=gimg, grid_mask=gmask,
                      grid_points=np.where(g.mask[..., None], g.point, np.nan).astype(np.float32),
                      err_px=px[inside], err_depth=ge.depth.ravel()[inside].astype(np.float64))


def fit_limits(limits: Limits, tw: Optional[TwinRegion]) -> Limits:
    """The registration limits where the pose warp follows: a homography's inlier RMSE and
    non-affine part on a steep region are parallax, which the pose warp explains and its own gate
    (the flow's deviation from the fitted pose) checks, so those two limits are relaxed x4."""
    if tw is None:
        return limits
    return dataclasses.replace(limits, max_rmse_px=4 * limits.max_rmse_px, max_nonaffine_px=4 * limits.max_nonaffine_px)


def correct(shot: np.ndarray, reduction: int, matrix: np.ndarray, tw: TwinRegion,
            options: rs.ResidualOptions = rs.ResidualOptions()) -> tuple[Optional[rs.ResidualField], Optional[str]]:
    """The pose warp's residual field for a shot decoded at ``1/reduction``, and the gates'
    reason to quarantine (None when it passes)."""
    s = 1.0 / reduction
    field, _ = rs.residual_from_pose(shot, tw.grid_image, matrix, tw.grid_mask, tw.grid_points, tw.K, tw.T_calibration,
                                     shot_scale=(s, s), calibration_scale=tw.grid_scale, options=options)
    return field, rs.residual_problem(field, options)


def true_error_values(shot_path: Path, matrix: np.ndarray, field: Optional[rs.ResidualField],
                      tw: Optional[TwinRegion]) -> dict[str, Optional[float]]:
    """``true_err_mean_px`` / ``true_err_p95_px`` (full-resolution px) of the warp used (``matrix`` and
    ``field``) against the shot's truth: fields of a ShotRecord; None when the shot has no truth (a real shot)."""
    empty: dict[str, Optional[float]] = {c: None for c in TRUE_ERROR_COLUMNS}
    if tw is None or len(tw.err_px) == 0:  # before _sim(): a part without a mesh must not import the twin
        return empty
    sim = _sim()
    if sim is None:
        return empty
    try:
        truth = sim.read_truth(shot_path)
    except ValueError:
        return empty
    f = None if field is None else field.at(tw.err_px)
    e = te.true_error(matrix, tw.err_px, tw.err_depth, tw.K, tw.T_calibration, truth["K"], truth["T_camera_part"],
                      residual_px=f)
    if e.n == 0:
        return empty
    return {"true_err_mean_px": float(e.mean_px), "true_err_p95_px": float(e.p95_px)}
