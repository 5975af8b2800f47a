"""Registration's true error against the digital twin's ground truth (both poses and the depth).

A registration maps SHOT px to CALIBRATION px (full resolution). On a curved part that map is
only approximately a homography: where depth varies across the region, a missed pose causes
parallax. The twin knows the truth: a calibration pixel ``c`` with depth ``z`` (mm along the
optical axis) is the part-frame point ``P = T_cal^-1 (z K_cal^-1 [c, 1])``, which the shot sees
at ``s*(c) = project(K_shot, T_shot P)``. The true error at ``c`` is

    e(c) = | H(s*(c)) - (c + f(c)) |        (calibration px)

where ``H`` is the fitted matrix and ``f`` an optional dense residual correction (the warp then
takes calibration pixel ``c`` from shot pixel ``H^-1(c + f(c))``; ``f = 0`` for a plain
homography: ``e = |H(s*) - c|``).

Pure functions: arrays in, a small frozen result out. Frames: image px with pixel centres at
integers (OpenCV); ``T`` 4x4 part frame -> OpenCV camera frame, mm (:mod:`imgpipe.sim.truth`).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Optional

import numpy as np

from imgpipe.core.homography import apply_homography

__all__ = ["TrueError", "true_correspondence", "true_error", "grid_intrinsics", "grid_points"]


@dataclass(frozen=True)
class TrueError:
    """The true error over the evaluated calibration pixels.

    mean_px, p95_px, max_px : over the valid points, calibration px (full resolution); NaN when none.
    n : valid points (seen by both cameras, in front of both).
    errors : (n,) per valid point, px. points : (n, 2) those calibration px.
    """

    mean_px: float
    p95_px: float
    max_px: float
    n: int
    errors: np.ndarray = field(repr=False)
    points: np.ndarray = field(repr=False)


def true_correspondence(
    calib_px: np.ndarray,
    depth_mm: np.ndarray,
    K_cal: np.ndarray,
    T_cal: np.ndarray,
    K_shot: np.ndarray,
    T_shot: np.ndarray,
    offset_mm: Optional[np.ndarray] = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Where the shot sees the surface points behind calibration pixels.

    Parameters
    ----------
    calib_px : (n, 2) calibration px (full resolution).
    depth_mm : (n,) depth along the calibration camera's optical axis, mm (<= 0: no surface).
    K_cal, K_shot : (3, 3) intrinsics, px. T_cal, T_shot : (4, 4) part -> camera, mm.
    offset_mm : (n, 3) part frame, mm: where the shot's part has each point relative to the
        calibration part (two parts of one design with their own form); None: the same place.

    Returns
    -------
    shot_px : (n, 2) shot px (NaN where invalid). valid : (n,) bool, a surface point in front of both cameras.
    """
    c = np.asarray(calib_px, float).reshape(-1, 2)
    z = np.asarray(depth_mm, float).reshape(-1)
    if len(c) != len(z):
        raise ValueError(f"calib_px and depth_mm must have the same length; got {len(c)} and {len(z)}")
    K_cal, T_cal, K_shot, T_shot = (np.asarray(a, float) for a in (K_cal, T_cal, K_shot, T_shot))
    ray = np.c_[c, np.ones(len(c))] @ np.linalg.inv(K_cal).T
    p_cal = ray * z[:, None]
    if offset_mm is not None:
        off = np.asarray(offset_mm, float).reshape(-1, 3)
        if len(off) != len(c):
            raise ValueError(f"offset_mm must have one row per calibration px; got {len(off)} for {len(c)}")
        p_cal = p_cal + off @ np.asarray(T_cal, float)[:3, :3].T  # a part-frame offset, in the calibration camera
    T = T_shot @ np.linalg.inv(T_cal)  # calibration camera -> shot camera
    p_shot = p_cal @ T[:3, :3].T + T[:3, 3]
    valid = (z > 0) & (p_shot[:, 2] > 1e-6) & np.isfinite(z)
    uv = p_shot @ K_shot.T
    with np.errstate(divide="ignore", invalid="ignore"):
        s = uv[:, :2] / uv[:, 2:3]
    s[~valid] = np.nan
    return s, valid


def true_error(
    matrix: np.ndarray,
    calib_px: np.ndarray,
    depth_mm: np.ndarray,
    K_cal: np.ndarray,
    T_cal: np.ndarray,
    K_shot: np.ndarray,
    T_shot: np.ndarray,
    *,
    residual_px: Optional[np.ndarray] = None,
    offset_mm: Optional[np.ndarray] = None,
) -> TrueError:
    """Registration's true error at calibration pixels (see the module docstring).

    Parameters
    ----------
    matrix : (3, 3) the fitted map, shot px -> calibration px, full resolution.
    calib_px, depth_mm : (n, 2) calibration px and their depth, mm (e.g. :func:`grid_points`
        inside the region's mask, with the depth the twin renders there).
    K_cal, T_cal, K_shot, T_shot : both images' truth (``K``, ``T_camera_part``).
    residual_px : (n, 2) the dense correction ``f(c)`` at those pixels, calibration px (None: 0).
    offset_mm : (n, 3) part frame mm, the shot's part's surface relative to the calibration
        part's at those points (:func:`true_correspondence`; None: one form).

    Returns
    -------
    TrueError : mean, p95 and max over the valid points, px.
    """
    H = np.asarray(matrix, float)
    if H.shape != (3, 3) or not np.isfinite(H).all():
        raise ValueError("matrix must be a finite 3x3")
    c = np.asarray(calib_px, float).reshape(-1, 2)
    s, valid = true_correspondence(c, depth_mm, K_cal, T_cal, K_shot, T_shot, offset_mm)
    pred = c.copy()
    if residual_px is not None:
        f = np.asarray(residual_px, float).reshape(-1, 2)
        if len(f) != len(c):
            raise ValueError(f"residual_px must have one row per calibration px; got {len(f)} for {len(c)}")
        pred = pred + f
        valid &= np.isfinite(f).all(axis=1)
    c_true = apply_homography(H, s[valid])
    e = np.linalg.norm(c_true - pred[valid], axis=1)
    if len(e) == 0:
        nan = float("nan")
        return TrueError(nan, nan, nan, 0, e, c[valid])
    return TrueError(float(e.mean()), float(np.percentile(e, 95)), float(e.max()), int(len(e)), e, c[valid])


def grid_intrinsics(K: np.ndarray, step: int) -> np.ndarray:
    """Intrinsics of a render whose pixel (i, j) is full-resolution pixel (step i, step j).

    So a twin render at ``ceil(w / step) x ceil(h / step)`` px with these intrinsics gives the
    exact depth at every ``step``-th full-resolution pixel (:func:`grid_points`)."""
    K = np.asarray(K, float).copy()
    if int(step) < 1:
        raise ValueError(f"step must be >= 1; got {step}")
    K[:2] /= float(step)
    return K


def grid_points(size: tuple[int, int], step: int) -> tuple[tuple[int, int], np.ndarray]:
    """The grid of every ``step``-th full-resolution pixel of an image of ``size`` (w, h).

    Returns ((gw, gh), points (gh * gw, 2) full-res px, row-major like a (gh, gw) render)."""
    w, h = size
    s = int(step)
    gw, gh = -(-int(w) // s), -(-int(h) // s)
    xs, ys = np.meshgrid(np.arange(gw) * s, np.arange(gh) * s)
    return (gw, gh), np.c_[xs.ravel(), ys.ravel()].astype(float)
