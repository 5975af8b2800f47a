"""A residual correction on top of the registration's homography, for curved regions.

On a curved part a missed pose causes parallax: the true shot -> calibration map is a
homography only where the region is flat. After the fit, the shot is warped into the
calibration frame through the homography and what is left is measured inside the mask.

- The pose warp (:func:`residual_from_pose`, what processing uses where the part has a mesh):
  patches of the calibration image are re-found in the warped shot by normalised
  cross-correlation and the shot's pose is fitted to them with the surface behind each (the
  mesh at the calibration pose); the field is the parallax that pose predicts.
- A free field (:func:`estimate_residual`, kept for comparison): a dense optical flow (OpenCV's
  DIS), smoothed by normalised convolution (masked, glare and the outside left out).

The corrected warp takes calibration pixel ``c`` from shot pixel ``H^-1(c + f(c))``.

Quality gates (:func:`residual_problem`): a field that is too large (the pose error or the
surface is outside what the cell should see), not explained by one pose (the measurements
followed noise, glare or a different surface), measured on too little of the mask, or a pose
the measurements leave free to move the region is a reason to quarantine the shot.

Pure functions: arrays in, arrays or a small frozen result out. Frames: full-resolution
calibration px (pixel centres at integers); an image at scale ``s`` has pixel ``i`` centred
on full-res ``(i + 0.5) / s - 0.5`` (as in :mod:`imgpipe.core.register`).
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from typing import Any, Optional

import cv2
import numpy as np

from imgpipe.core.homography import apply_homography, pixel_scale
from imgpipe.core.output import OutputGeometry
from imgpipe.core.limits_text import shown_past

__all__ = ["ResidualOptions", "ResidualField", "estimate_residual", "residual_from_pose", "scaled_intrinsics",
           "pose_uncertainty_px", "residual_problem", "render_output_residual"]


@dataclass(frozen=True)
class ResidualOptions:
    """How the residual field is measured and when it is refused.

    smooth_px : sigma of the normalised-convolution smoothing, full-res px.
    erode_px : the mask is shrunk by this before measuring, full-res px (the flow is unreliable
        at the mask's and the part's edges).
    glare_level : grey level at or above which a pixel is left out (specular glare moves with
        the camera, not with the surface).
    max_px : refuse a field whose 99th-percentile magnitude exceeds this, full-res px (a gross
        error: the parallax of the cell's repeatability on a steep region is tens of px).
    max_roughness_px : refuse a field when the 95th percentile of the measurements' distance from
        the field exceeds this, full-res px (the free flow: from the smoothed field; the pose warp:
        the patches from the pose, in the direction each constrains): they did not follow one surface.
    min_support : refuse when less than this share of the mask carries a measurement.
    max_extrapolation_px : refuse a pose-warp field when the fitted pose's 1-sigma uncertainty
        moves 5% of the mask by more than this, full-res px (:func:`pose_uncertainty_px`: depth the
        patches could not cover, e.g. a surface far out of focus in front of a flat one, or too few
        patches, leaves the pose free to move it unmeasured).
    preset : OpenCV DIS optical-flow preset ("ultrafast", "fast", "medium") of the free flow
        (:func:`estimate_residual`).
    """

    smooth_px: float = 48.0
    erode_px: float = 24.0
    glare_level: int = 250
    max_px: float = 150.0
    max_roughness_px: float = 3.0
    min_support: float = 0.3
    preset: str = "fast"
    #: Half the 1 px target: on the full-size demo across parts (individual_share 0.1, 3 runs, 24 Dec
    #: 2026) the shots that passed read 0.07-0.31 px here for a true p95 of 0.2-1.0 px; the ones
    #: refused 1.2-1.7 px for a true p95 of 5-12 px.
    max_extrapolation_px: float = 0.5

    def __post_init__(self) -> None:
        vals = (self.smooth_px, self.erode_px, self.max_px, self.max_roughness_px, self.min_support,
                self.max_extrapolation_px)
        if not all(np.isfinite(vals)) or self.smooth_px <= 0 or self.erode_px < 0 or self.max_px <= 0 \
                or self.max_roughness_px <= 0 or not 0 <= self.min_support <= 1 or not 0 < self.glare_level <= 255 \
                or self.max_extrapolation_px <= 0:
            raise ValueError("ResidualOptions: smooth_px, max_px, max_roughness_px, max_extrapolation_px > 0; erode_px >= 0; "
                             "min_support in [0, 1]; glare_level in 1..255")
        if self.preset not in ("ultrafast", "fast", "medium"):
            raise ValueError(f"ResidualOptions: preset must be 'ultrafast', 'fast' or 'medium'; got {self.preset!r}")


@dataclass(frozen=True)
class ResidualField:
    """The correction ``f`` (calibration px, full resolution) on a grid of the calibration frame.

    flow : (gh, gw, 2) float32, ``f`` at grid pixel (i, j); 0 where the mask had no support.
    grid : (ax, bx, ay, by): calibration px ``c`` is grid px ``(ax c_x + bx, ay c_y + by)``.
    p99_px : 99th percentile of ``|f|`` inside the mask, px.
    roughness_px : 95th percentile of the measured flow's distance from ``f``, px.
    support : share of the mask with a measurement.
    extrapolation_px : the pose warp's :func:`pose_uncertainty_px` over the mask, px (0: not a pose warp).
    """

    flow: np.ndarray = field(repr=False)
    grid: tuple[float, float, float, float]
    p99_px: float
    roughness_px: float
    support: float
    extrapolation_px: float = 0.0

    def at(self, calib_px: np.ndarray) -> np.ndarray:
        """``f`` at calibration px (n, 2), bilinear; (n, 2) px."""
        p = np.asarray(calib_px, np.float64).reshape(-1, 2)
        ax, bx, ay, by = self.grid
        n = len(p)
        cols = 4096  # cv2.remap takes at most SHRT_MAX columns: fold the points into rows
        rows = -(-n // cols) if n else 0
        g = np.zeros((rows * cols, 2), np.float32)
        g[:n, 0] = p[:, 0] * ax + bx
        g[:n, 1] = p[:, 1] * ay + by
        g = g.reshape(rows, cols, 2)
        out = cv2.remap(self.flow, g[..., 0], g[..., 1], cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
        return out.reshape(-1, 2)[:n].astype(np.float64)


def _checked_pair(calibration: np.ndarray, shot: np.ndarray, mask: np.ndarray, matrix: Any) -> tuple:
    """(calibration gray, shot gray, the 3x3 as float); ValueError for a mask of another shape or a bad matrix."""
    cal = _gray(calibration)
    sh = _gray(shot)
    if mask.shape != cal.shape:
        raise ValueError(f"mask must have the calibration image's shape {cal.shape}; got {mask.shape}")
    H = np.asarray(matrix, float)
    if H.shape != (3, 3) or not np.isfinite(H).all():
        raise ValueError("matrix must be a finite 3x3")
    return cal, sh, H


def _gray(img: np.ndarray) -> np.ndarray:
    return cv2.cvtColor(img, cv2.COLOR_BGR2GRAY) if img.ndim == 3 else img


def _dis(preset: str) -> cv2.DISOpticalFlow:
    p = {"ultrafast": cv2.DISOPTICAL_FLOW_PRESET_ULTRAFAST, "fast": cv2.DISOPTICAL_FLOW_PRESET_FAST,
         "medium": cv2.DISOPTICAL_FLOW_PRESET_MEDIUM}[preset]
    return cv2.DISOpticalFlow_create(p)


def _measure(shot, calibration, matrix, mask, shot_scale, calibration_scale, options, prior=None):
    """Warp the shot into the calibration grid through ``matrix`` (and ``prior``, a field on this
    grid, when given) and measure the flow there.
    Returns (calibration gray, warped gray, flow (h, w, 2) full-res calibration px, usable bool)."""
    cal, sh, H = _checked_pair(calibration, shot, mask, matrix)
    cs, ss = tuple(map(float, calibration_scale)), tuple(map(float, shot_scale))
    h, w = cal.shape
    # calibration grid px -> full calib px -> full shot px -> shot image px
    P = pixel_scale(*ss) @ np.linalg.inv(H) @ np.linalg.inv(pixel_scale(*cs))
    if prior is None:
        warped = cv2.warpPerspective(sh, P, (w, h), flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP,
                                     borderMode=cv2.BORDER_CONSTANT, borderValue=0)
        inside = cv2.warpPerspective(np.full(sh.shape, 255, np.uint8), P, (w, h), flags=cv2.INTER_NEAREST | cv2.WARP_INVERSE_MAP,
                                     borderMode=cv2.BORDER_CONSTANT, borderValue=0) > 0
    else:
        Sc, Ss = np.linalg.inv(pixel_scale(*cs)), pixel_scale(*ss)
        ys, xs = np.mgrid[0:h, 0:w].astype(np.float64)
        c = np.stack([xs * Sc[0, 0] + Sc[0, 2], ys * Sc[1, 1] + Sc[1, 2]], -1).reshape(-1, 2) + prior.flow.reshape(-1, 2)
        q = apply_homography(Ss @ np.linalg.inv(H), c).reshape(h, w, 2).astype(np.float32)
        warped = cv2.remap(sh, q[..., 0], q[..., 1], cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=0)
        inside = cv2.remap(np.full(sh.shape, 255, np.uint8), q[..., 0], q[..., 1], cv2.INTER_NEAREST,
                           borderMode=cv2.BORDER_CONSTANT, borderValue=0) > 0
    flow = _dis(options.preset).calc(cal, warped, None)  # cal(x) ~ warped(x + flow(x)), grid px
    s = np.array(cs, np.float32)
    flow /= s  # -> full-res calibration px
    r = max(1, int(round(options.erode_px * min(cs))))
    m = mask.astype(np.uint8)
    core = cv2.erode(m, cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * r + 1, 2 * r + 1))) > 0
    ok = core & inside & (cal < options.glare_level) & (warped < options.glare_level) & (warped > 0)
    # The glare of both images dilated: the flow is dragged around a moving highlight.
    glare = ((cal >= options.glare_level) | (warped >= options.glare_level)).astype(np.uint8)
    ok &= cv2.dilate(glare, np.ones((9, 9), np.uint8)) == 0
    return cal, warped, flow, ok


def estimate_residual(
    shot: np.ndarray,
    calibration: np.ndarray,
    matrix: np.ndarray,
    mask: np.ndarray,
    *,
    shot_scale: tuple[float, float],
    calibration_scale: tuple[float, float],
    options: ResidualOptions = ResidualOptions(),
) -> ResidualField:
    """Measure the residual field left by ``matrix`` inside ``mask``.

    Parameters
    ----------
    shot : the shot (BGR or gray uint8) at ``shot_scale`` (image px per full-res px, (sx, sy)).
    calibration : the region's calibration image (BGR or gray uint8) at ``calibration_scale``;
        the field is measured on this image's grid.
    matrix : (3, 3) shot px -> calibration px, full resolution (the accepted fit).
    mask : (h, w) bool, the region's mask on ``calibration``'s grid (same shape).
    options : :class:`ResidualOptions`.

    Returns
    -------
    ResidualField : ``f`` on the calibration image's grid, and its gate statistics.
    """
    cal, warped, flow, ok = _measure(shot, calibration, matrix, mask, shot_scale, calibration_scale, options)
    cs = tuple(map(float, calibration_scale))
    wgt = ok.astype(np.float32)
    sigma = options.smooth_px * min(cs)
    den = cv2.GaussianBlur(wgt, (0, 0), sigma)
    num = cv2.GaussianBlur(flow * wgt[..., None], (0, 0), sigma)
    with np.errstate(invalid="ignore", divide="ignore"):
        smooth = num / den[..., None]
    smooth[~(den > 1e-3)] = 0.0
    smooth = np.nan_to_num(smooth).astype(np.float32)
    support = float(ok.sum() / max(1, mask.sum()))
    inm = mask & (den > 1e-3)
    mag = np.linalg.norm(smooth[inm], axis=1)
    p99 = float(np.percentile(mag, 99)) if len(mag) else 0.0
    dev = np.linalg.norm((flow - smooth)[ok], axis=1)
    rough = float(np.percentile(dev, 95)) if len(dev) else float("nan")
    grid = (cs[0], 0.5 * cs[0] - 0.5, cs[1], 0.5 * cs[1] - 0.5)
    return ResidualField(flow=smooth, grid=grid, p99_px=p99, roughness_px=rough, support=support)


def scaled_intrinsics(K: np.ndarray, scale: tuple[float, float]) -> np.ndarray:
    """Intrinsics of an image at ``scale`` (image px per full-res px): a render with these sees,
    at its pixel i, the ray of full-res px ``(i + 0.5) / s - 0.5`` (the grid of :func:`estimate_residual`)."""
    return pixel_scale(*map(float, scale)) @ np.asarray(K, float)


def _project_h(H: np.ndarray, K: np.ndarray, T: np.ndarray, P: np.ndarray) -> np.ndarray:
    """``H(project(K, T, P))``, (n, 2) px, for part-frame points ``P`` (n, 3) mm: the pinhole and the
    homography are one 3 x 4 matrix, applied in one pass (OpenCV, double precision)."""
    M = np.asarray(H, np.float64) @ np.asarray(K, np.float64) @ np.asarray(T, np.float64)[:3, :4]
    P = np.ascontiguousarray(P, np.float64).reshape(-1, 1, 3)
    if not len(P):
        return np.zeros((0, 2))
    uv = cv2.transform(P, M).reshape(-1, 3)
    with np.errstate(divide="ignore", invalid="ignore"):
        return uv[:, :2] / uv[:, 2:3]


#: The pose warp's patches: template half-size and search radius (first pass, later passes), grid px;
#: the lowest normalised cross-correlation taken as a match.
_PATCH_HALF = 15
_PATCH_SEARCH = (6, 3)
_PATCH_MIN_NCC = 0.4


def residual_from_pose(
    shot: np.ndarray,
    calibration: np.ndarray,
    matrix: np.ndarray,
    mask: np.ndarray,
    points_part: np.ndarray,
    K: np.ndarray,
    T_calibration: np.ndarray,
    *,
    shot_scale: tuple[float, float],
    calibration_scale: tuple[float, float],
    options: ResidualOptions = ResidualOptions(),
    max_points: int = 900,
    iterations: int = 3,
) -> tuple[ResidualField, np.ndarray]:
    """The residual field from the mesh and the calibration pose: a rigid pose fit, not a free field.

    The shot is warped into the calibration grid (first through ``matrix``, then through the last
    fitted pose) and up to ``max_points`` patches of the calibration image on a regular grid inside
    the mask (31 x 31 grid px, glare and the mask's edge left out) are re-found there by normalised
    cross-correlation, each with the curvature of its peak as a 2 x 2 information matrix (a patch
    on a brushing streak constrains the position across it only). With the surface point behind
    each patch (the mesh at the calibration pose) the shot's pose is fitted to them by
    information-weighted least squares (Gauss-Newton, Huber weights), and the field is what that
    pose predicts: ``f(c) = H(project(K, T_shot, P(c))) - c``. Six numbers explain the whole field.

    Why patches and not a dense flow: two physical parts of one design share their form and the
    character of their finish, not their fine grain. A dense flow between them follows the grain
    where it differs (at ``[sim_camera] individual_share = 0.1`` it refused every full-size demo
    shot); a 31 px correlation is carried by what the parts share, and its error averages out
    over hundreds of patches in the six pose numbers.

    Parameters
    ----------
    shot, calibration, matrix, mask, shot_scale, calibration_scale : as :func:`estimate_residual`.
    points_part : (h, w, 3) part-frame mm of the surface behind each calibration-grid pixel,
        NaN (or all 0) where there is none; e.g. the twin's ``render_geometry`` with
        :func:`scaled_intrinsics`.
    K : (3, 3) full-resolution intrinsics (the shot's and the calibration image's: one camera).
    T_calibration : (4, 4) part -> camera of the calibration image, mm (the first pass's guess).
    max_points : patches at most (their grid's step follows from the measurable area).
    iterations : passes; each re-warps the shot through the last pose and re-finds the patches.

    Returns
    -------
    (ResidualField, T_shot (4, 4) the fitted pose, mm). ``roughness_px`` is the p95 of the inlier
    patches' deviation from the pose (full-res px, in the direction each patch constrains);
    ``support`` the share of the mask measurable (glare and edges left out) times the share of its
    patches that agree with the pose; ``extrapolation_px`` :func:`pose_uncertainty_px`.
    """
    cal, sh, H = _checked_pair(calibration, shot, mask, matrix)
    P = np.asarray(points_part, np.float64)
    if P.shape != cal.shape + (3,):
        raise ValueError(f"points_part must be (h, w, 3) on the calibration grid {cal.shape}; got {P.shape}")
    cs, ss = tuple(map(float, calibration_scale)), tuple(map(float, shot_scale))
    K = np.asarray(K, float)
    have = np.isfinite(P).all(axis=2) & (np.abs(np.nan_to_num(P)).sum(axis=2) > 0)
    P = np.where(have[..., None], P, 0.0)
    h, w = cal.shape
    grid = (cs[0], 0.5 * cs[0] - 0.5, cs[1], 0.5 * cs[1] - 0.5)
    T0 = np.asarray(T_calibration, float)
    nothing = ResidualField(np.zeros((h, w, 2), np.float32), grid, 0.0, float("nan"), 0.0, float("nan"))
    r = max(1, int(round(options.erode_px * min(cs))))
    core = cv2.erode(mask.astype(np.uint8), cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * r + 1, 2 * r + 1))) > 0
    # Glare dilated: a highlight moves with the camera, not with the surface.
    glare = (cal >= options.glare_level).astype(np.uint8)
    ok = core & have & (cv2.dilate(glare, np.ones((9, 9), np.uint8)) == 0)
    measurable = float(ok.sum() / max(1, mask.sum()))
    centres = _patch_centres(ok, max(1, int(max_points)))
    if len(centres) < 12:  # no room for patches: nothing this warp can measure
        return replace(nothing, support=0.0), T0
    S_inv = np.linalg.inv(pixel_scale(*cs))
    T, fitted, found = T0, None, 0.0
    for k in range(max(1, int(iterations))):
        # where each calibration grid px is seen, in H's calibration frame: c itself (pass 1), then the pose's
        q = _pose_map(H, K, None if fitted is None else T, P, have, S_inv, (h, w))
        warped = _warp_grid(sh, H, q, ss)
        d, W, idx = _find_patches(cal, warped, centres, _PATCH_SEARCH[min(k, 1)])
        found = len(idx) / len(centres)
        if len(idx) < 12:
            break
        p = centres[idx]
        # cal(p) ~ warped(p + d): the surface point behind calibration px p is seen where q(p + d) is
        at = (p + d).astype(np.float32).reshape(-1, 1, 2)
        target = cv2.remap(q, at[..., 0], at[..., 1], cv2.INTER_LINEAR).reshape(-1, 2).astype(np.float64)
        fitted = _fit_pose(K, H, T, P[p[:, 1], p[:, 0]], target, W * cs[0] * cs[1])
        T = fitted["T"]
    if fitted is None:  # the patches were not found in the shot (support: the share that was)
        return replace(nothing, support=measurable * found), T0
    inl = fitted["inliers"]
    if inl.sum() < 6:
        return replace(nothing, support=measurable * float(inl.sum()) / len(centres)), T0
    gy, gx = np.nonzero(have)
    cg = np.c_[gx, gy].astype(float) @ S_inv[:2, :2].T + S_inv[:2, 2]
    fld = np.zeros((h, w, 2), np.float32)
    fld[gy, gx] = _project_h(H, K, T, P[gy, gx]) - cg
    if (~have & mask).any():  # off the surface: the nearby field (the output's edge pixels)
        wgt = have.astype(np.float32)
        sig = max(2.0, options.erode_px * min(cs))
        den = cv2.GaussianBlur(wgt, (0, 0), sig)
        num = cv2.GaussianBlur(fld, (0, 0), sig)
        with np.errstate(invalid="ignore", divide="ignore"):
            fill = np.nan_to_num(num / den[..., None])
        fld[~have] = fill[~have]
    mag = np.linalg.norm(fld[mask], axis=1)
    p99 = float(np.percentile(mag, 99)) if len(mag) else 0.0
    # deviation in the direction each patch constrains (along a streak it says nothing)
    _, V = np.linalg.eigh(fitted["W"][inl])
    dev = np.abs(np.einsum("ni,ni->n", V[:, :, 1], fitted["residual"][inl]))
    my, mx = np.nonzero(mask & have)
    pick = np.linspace(0, len(mx) - 1, min(3000, len(mx))).astype(int)
    ext = pose_uncertainty_px(K, H, T, P[my[pick], mx[pick]], fitted["covariance"])
    return ResidualField(flow=fld, grid=grid, p99_px=p99, roughness_px=float(np.percentile(dev, 95)),
                         support=measurable * float(inl.sum()) / len(centres), extrapolation_px=ext), T


def _patch_centres(ok: np.ndarray, n: int) -> np.ndarray:
    """Grid px (m, 2) int of up to about ``n`` patch centres on a regular grid where the whole
    template and its widest search lie on measurable pixels."""
    reach = _PATCH_HALF + max(_PATCH_SEARCH) + 1
    inner = cv2.erode(ok.astype(np.uint8), np.ones((2 * _PATCH_HALF + 1, 2 * _PATCH_HALF + 1), np.uint8)) > 0
    h, w = ok.shape
    inner[:reach], inner[h - reach:], inner[:, :reach], inner[:, w - reach:] = False, False, False, False
    step = max(4, int(np.ceil(np.sqrt(max(1, int(ok.sum())) / n))))
    ys, xs = np.mgrid[reach:h - reach:step, reach:w - reach:step]
    keep = inner[ys, xs]
    out = np.c_[xs[keep], ys[keep]]
    if len(out) > n:
        out = out[np.linspace(0, len(out) - 1, n).astype(int)]
    return out.astype(int).reshape(-1, 2)


def _pose_map(H, K, T, P, have, S_inv, shape) -> np.ndarray:
    """(h, w, 2) float32: for each calibration grid px c (full-res px ``c``), where the shot sees
    it in ``H``'s calibration frame: ``H(project(K, T, P(c)))`` where the surface is known, else ``c``
    (everywhere when ``T`` is None: the homography alone)."""
    h, w = shape
    ys, xs = np.mgrid[0:h, 0:w].astype(np.float64)
    q = np.stack([xs * S_inv[0, 0] + S_inv[0, 2], ys * S_inv[1, 1] + S_inv[1, 2]], -1)
    if T is not None:
        q[have] = _project_h(H, K, T, P[have])
    return q.astype(np.float32)


def _warp_grid(shot_gray, H, q, shot_scale) -> np.ndarray:
    """The shot on the calibration grid: grid px c takes shot px ``H^-1(q(c))``; 0 outside the shot."""
    s = apply_homography(pixel_scale(*shot_scale) @ np.linalg.inv(H), q.reshape(-1, 2).astype(np.float64))
    s = s.reshape(q.shape).astype(np.float32)
    return cv2.remap(shot_gray, s[..., 0], s[..., 1], cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=0)


def _find_patches(cal, warped, centres, search):
    """Each calibration patch re-found in ``warped`` within ``search`` grid px by normalised
    cross-correlation, with a quadratic sub-pixel peak. Returns (displacement (n, 2) grid px,
    information (n, 2, 2) per grid px^2 (the peak's negated Hessian, flat directions 0), index
    of the centre), for the patches found."""
    hh, m = _PATCH_HALF, int(search)
    d, info, idx = [], [], []
    for i, (x, y) in enumerate(centres):
        nb = warped[y - hh - m:y + hh + m + 1, x - hh - m:x + hh + m + 1]
        if nb.shape != (2 * (hh + m) + 1,) * 2 or not nb.all():  # the shot does not cover it
            continue
        res = cv2.matchTemplate(nb, cal[y - hh:y + hh + 1, x - hh:x + hh + 1], cv2.TM_CCOEFF_NORMED)
        _, peak, _, (px, py) = cv2.minMaxLoc(res)
        if peak < _PATCH_MIN_NCC or not (0 < px < res.shape[1] - 1 and 0 < py < res.shape[0] - 1):
            continue
        info.append(res[py - 1:py + 2, px - 1:px + 2])
        d.append((px - m, py - m))
        idx.append(i)
    if not idx:
        return np.zeros((0, 2)), np.zeros((0, 2, 2)), np.zeros(0, int)
    R = np.array(info, np.float64)
    g = np.stack([(R[:, 1, 2] - R[:, 1, 0]) / 2, (R[:, 2, 1] - R[:, 0, 1]) / 2], 1)
    axx = R[:, 1, 2] - 2 * R[:, 1, 1] + R[:, 1, 0]
    ayy = R[:, 2, 1] - 2 * R[:, 1, 1] + R[:, 0, 1]
    axy = (R[:, 2, 2] - R[:, 2, 0] - R[:, 0, 2] + R[:, 0, 0]) / 4
    A = -np.stack([np.stack([axx, axy], 1), np.stack([axy, ayy], 1)], 1)
    ev, V = np.linalg.eigh(A)
    ev = np.where(ev > 0.02 * ev[:, 1:2], ev, 0.0)
    inv = np.divide(1.0, ev, out=np.zeros_like(ev), where=ev > 0)
    step = np.einsum("nij,nj,nkj,nk->ni", V, inv, V, g)  # Newton step along the curved directions
    W = np.einsum("nij,nj,nkj->nik", V, ev, V)
    good = (ev[:, 1] > 1e-4) & (np.abs(step).max(axis=1) <= 1.0)
    return (np.array(d, np.float64) + step)[good], W[good], np.array(idx, int)[good]


def _h_jacobian(H: np.ndarray, q: np.ndarray) -> np.ndarray:
    """d H(q) / d q at points q (n, 2): (n, 2, 2)."""
    x, y = q[:, 0], q[:, 1]
    z = H[2, 0] * x + H[2, 1] * y + H[2, 2]
    u = (H[0, 0] * x + H[0, 1] * y + H[0, 2]) / z
    v = (H[1, 0] * x + H[1, 1] * y + H[1, 2]) / z
    J = np.empty((len(q), 2, 2))
    J[:, 0, 0], J[:, 0, 1] = (H[0, 0] - u * H[2, 0]) / z, (H[0, 1] - u * H[2, 1]) / z
    J[:, 1, 0], J[:, 1, 1] = (H[1, 0] - v * H[2, 0]) / z, (H[1, 1] - v * H[2, 1]) / z
    return J


def _pose_jacobian(K, H, T, P):
    """``H(project(K, T, P))`` (n, 2) and its Jacobian by (rvec, tvec) (n, 2, 6), full-res px."""
    rvec = cv2.Rodrigues(T[:3, :3])[0]
    uv, J = cv2.projectPoints(np.ascontiguousarray(P, np.float64), rvec, T[:3, 3].reshape(3, 1).copy(), K, None)
    uv = uv.reshape(-1, 2)
    return apply_homography(H, uv), np.einsum("nij,njk->nik", _h_jacobian(H, uv), J[:, :6].reshape(-1, 2, 6))


def _fit_pose(K, H, T0, P, target, W, *, passes: int = 10, huber: float = 2.0) -> dict:
    """The pose minimising ``sum r^T W r``, ``r = H(project(K, T, P)) - target`` (full-res px), by
    Gauss-Newton with Huber weights on the whitened residuals (scale: their MAD). Returns the pose,
    the residuals, the inliers (whitened residual <= 3 scales), the information and the pose's
    covariance (rvec, tvec) from the inliers' residual variance."""
    T = np.asarray(T0, float).copy()
    for _ in range(passes):
        pred, A = _pose_jacobian(K, H, T, P)
        r = pred - target
        e = np.sqrt(np.maximum(np.einsum("ni,nij,nj->n", r, W, r), 0.0))
        scale = 1.4826 * float(np.median(e)) + 1e-12
        wt = np.where(e <= huber * scale, 1.0, huber * scale / np.maximum(e, 1e-12))
        WW = W * wt[:, None, None]
        N = np.einsum("nji,njk,nkl->il", A, WW, A)
        b = -np.einsum("nji,njk,nk->i", A, WW, r)
        try:
            dx = np.linalg.solve(N + 1e-12 * np.trace(N) * np.eye(6), b)
        except np.linalg.LinAlgError:
            break
        rvec = cv2.Rodrigues(T[:3, :3])[0].ravel() + dx[:3]
        T[:3, :3] = cv2.Rodrigues(rvec)[0]
        T[:3, 3] += dx[3:]
        if np.abs(dx).max() < 1e-8:
            break
    pred, A = _pose_jacobian(K, H, T, P)
    r = pred - target
    e = np.sqrt(np.maximum(np.einsum("ni,nij,nj->n", r, W, r), 0.0))
    inl = e <= 3 * (1.4826 * float(np.median(e)) + 1e-12)
    Ni = np.einsum("nji,njk,nkl->il", A[inl], W[inl], A[inl])
    dof = max(1, 2 * int(inl.sum()) - 6)
    try:
        cov = float(np.sum(e[inl] ** 2) / dof) * np.linalg.inv(Ni)
    except np.linalg.LinAlgError:
        cov = np.full((6, 6), np.inf)
    return {"T": T, "residual": r, "inliers": inl, "W": W, "covariance": cov}


def pose_uncertainty_px(K: np.ndarray, H: np.ndarray, T: np.ndarray, region_part: np.ndarray, covariance: np.ndarray,
                        *, quantile: float = 95.0) -> float:
    """How far a fitted pose's uncertainty moves the region, px: the ``quantile`` over the
    ``region_part`` points of the RMS image motion (2-D, full-res px, through ``H``) that the pose's
    1-sigma ``covariance`` (6 x 6, rotation vector rad then translation mm, from the fit) predicts.
    Depth the measurements did not cover (a surface out of focus in front of a flat measured one)
    moves under the shift-and-tilt the measurements cannot tell apart: large here.

    Returns px (NaN without region points; inf for an unbounded covariance).
    """
    Pr = np.asarray(region_part, np.float64).reshape(-1, 3)
    C = np.asarray(covariance, float)
    if len(Pr) == 0:
        return float("nan")
    if not np.isfinite(C).all():
        return float("inf")
    _, A = _pose_jacobian(np.asarray(K, float), np.asarray(H, float), np.asarray(T, float), Pr)
    sd = np.sqrt(np.maximum(np.einsum("nij,jk,nik->n", A, C, A), 0.0))
    return float(np.percentile(sd, quantile))


def residual_problem(f: ResidualField, options: ResidualOptions = ResidualOptions()) -> Optional[str]:
    """Why a residual field cannot be used (a quarantine reason), or None."""
    if not f.support >= options.min_support:
        return (f"residual field: only {f.support:.0%} of the mask measurable (< {options.min_support:.0%}); "
                "glare or no texture")
    if f.p99_px > options.max_px:
        return (f"residual field too large: p99 {shown_past(f.p99_px, options.max_px, 1, limit_text=f'{options.max_px:g}')} px "
                f"> {options.max_px:g} px")
    if not f.roughness_px <= options.max_roughness_px:
        shown = shown_past(f.roughness_px, options.max_roughness_px, 2, limit_text=f"{options.max_roughness_px:g}")
        return f"residual field not smooth: p95 deviation {shown} px > {options.max_roughness_px:g} px"
    if not f.extrapolation_px <= options.max_extrapolation_px:
        return (f"pose warp not pinned down by the patches: within its noise the pose can move 5% of the mask by "
                f"{shown_past(f.extrapolation_px, options.max_extrapolation_px, 2, limit_text=f'{options.max_extrapolation_px:g}')} px "
                f"> {options.max_extrapolation_px:g} px (depth the patches could not cover, "
                "e.g. surface far out of focus)")
    return None


def render_output_residual(
    shot: np.ndarray,
    matrix: np.ndarray,
    residual: ResidualField,
    geometry: OutputGeometry,
    *,
    reduction: int = 1,
    interpolation: int = cv2.INTER_CUBIC,
    oversample: int = 2,
) -> np.ndarray:
    """The output image through the corrected warp: like :func:`imgpipe.core.output.render_output`
    (one resampling of the shot, area pre-filter where it shrinks, ``oversample`` x then
    area-averaged), with calibration px ``c`` taken from shot px ``H^-1(c + f(c))``.

    Parameters
    ----------
    shot : (h, w[, 3]) uint8 at ``1/reduction``. matrix : (3, 3) shot -> calibration px, full res.
    residual : from :func:`estimate_residual`. geometry : from :func:`imgpipe.core.output.output_geometry`.

    Returns
    -------
    (H, W[, 3]) uint8 output, background black.
    """
    W, H = geometry.size
    k = max(1, int(oversample))
    up = np.array([[1 / k, 0, 0.5 / k - 0.5], [0, 1 / k, 0.5 / k - 0.5], [0, 0, 1.0]])
    A = geometry.output_to_calibration() @ up
    xs, ys = np.meshgrid(np.arange(W * k, dtype=np.float64), np.arange(H * k, dtype=np.float64))
    c = np.stack([xs * A[0, 0] + A[0, 2], ys * A[1, 1] + A[1, 2]], -1).reshape(-1, 2)
    c = c + residual.at(c)
    s_full = apply_homography(np.linalg.inv(np.asarray(matrix, float)), c)
    r = float(reduction)
    sx = (s_full[:, 0] + 0.5) / r - 0.5
    sy = (s_full[:, 1] + 0.5) / r - 0.5
    # shot px per (oversampled) output px: the local step of the map
    step = float(np.hypot(A[0, 0], A[1, 0])) / r
    img = shot
    if step > 1.0:
        margin = int(np.ceil(2 * step)) + 2
        x0 = int(max(0, np.floor(np.nanmin(sx)) - margin))
        y0 = int(max(0, np.floor(np.nanmin(sy)) - margin))
        x1 = int(min(shot.shape[1], np.ceil(np.nanmax(sx)) + margin + 1))
        y1 = int(min(shot.shape[0], np.ceil(np.nanmax(sy)) + margin + 1))
        if x1 <= x0 or y1 <= y0:
            return np.zeros((H, W) + shot.shape[2:], np.uint8)
        sw, sh = max(1, round((x1 - x0) / step)), max(1, round((y1 - y0) / step))
        img = cv2.resize(shot[y0:y1, x0:x1], (sw, sh), interpolation=cv2.INTER_AREA)
        fx, fy = sw / (x1 - x0), sh / (y1 - y0)
        sx = (sx - x0 + 0.5) * fx - 0.5
        sy = (sy - y0 + 0.5) * fy - 0.5
    mx = sx.reshape(H * k, W * k).astype(np.float32)
    my = sy.reshape(H * k, W * k).astype(np.float32)
    warped = cv2.remap(img, mx, my, interpolation, borderMode=cv2.BORDER_CONSTANT, borderValue=0)
    if k > 1:
        warped = cv2.resize(warped, (W, H), interpolation=cv2.INTER_AREA)
    wts = geometry.weights if warped.ndim == 2 else geometry.weights[..., None]
    return np.clip(warped.astype(np.float32) * wts + 0.5, 0, 255).astype(np.uint8)
