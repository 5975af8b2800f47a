"""A dense residual correction on top of the registration's homography, for curved regions.

On a curved part a missed pose causes parallax: the true shot -> calibration map is a
homography only where the region is flat. After the fit, the shot is warped into the
calibration frame through the homography and the remaining displacement is measured densely
inside the mask by optical flow (OpenCV's DIS, calibration image against the warped shot),
then smoothed by normalised convolution (masked, glare and the outside left out), because
the parallax field of a smooth surface is smooth. The corrected warp takes calibration pixel
``c`` from shot pixel ``H^-1(c + f(c))``.

Quality gates (:func:`residual_problem`): a field that is too large (the pose error or the
surface is outside what the cell should see) or not smooth (the flow followed noise, glare
or a different surface) is a reason to quarantine the shot.

Pure functions: arrays in, arrays or a small frozen result out. Frames: full-resolution
calibration px (pixel centres at integers); an image at scale ``s`` has pixel ``i`` centred
on full-res ``(i + 0.5) / s - 0.5`` (as in :mod:`imgpipe.core.register`).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Optional

import cv2
import numpy as np

from imgpipe.core.output import OutputGeometry
from imgpipe.core.limits_text import shown_past

__all__ = ["ResidualOptions", "ResidualField", "estimate_residual", "residual_from_pose", "scaled_intrinsics",
           "pose_extrapolation_px", "residual_problem", "render_output_residual"]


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
    max_roughness_px : refuse a field when the 95th percentile of the measured flow's distance
        from the smoothed field exceeds this, full-res px (the flow did not follow one smooth surface).
    min_support : refuse when less than this share of the mask carries a measurement.
    max_extrapolation_px : refuse a pose-warp field when a pose change the measurements cannot tell
        apart (one moving the inliers by their median deviation) moves 5% of the mask by more than
        this, full-res px (:func:`pose_extrapolation_px`: depth the flow could not follow, e.g. a
        surface far out of focus in front of a flat one, carries the pose's parallax unmeasured).
    preset : OpenCV DIS optical-flow preset ("ultrafast", "fast", "medium").
    """

    smooth_px: float = 48.0
    erode_px: float = 24.0
    glare_level: int = 250
    max_px: float = 150.0
    max_roughness_px: float = 3.0
    min_support: float = 0.3
    preset: str = "fast"
    #: Below the 1 px target: the inliers' median deviation underestimates the flow's bias (the CAD
    #: demo's region 7 measured 1.1 px here for a true p95 of 1.9 px; the other regions 0.15-0.5 px).
    max_extrapolation_px: float = 0.75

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
    extrapolation_px : the pose warp's :func:`pose_extrapolation_px` over the mask, px (0: not a pose warp).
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


def _scale_matrix(sx: float, sy: float) -> np.ndarray:
    """Full-res px -> px of an image at scale (sx, sy)."""
    return np.array([[sx, 0, 0.5 * sx - 0.5], [0, sy, 0.5 * sy - 0.5], [0, 0, 1.0]])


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
    cal = _gray(calibration)
    sh = _gray(shot)
    if mask.shape != cal.shape:
        raise ValueError(f"mask must have the calibration image's shape {cal.shape}; got {mask.shape}")
    H = np.asarray(matrix, float)
    if H.shape != (3, 3) or not np.isfinite(H).all():
        raise ValueError("matrix must be a finite 3x3")
    cs, ss = tuple(map(float, calibration_scale)), tuple(map(float, shot_scale))
    h, w = cal.shape
    # calibration grid px -> full calib px -> full shot px -> shot image px
    P = _scale_matrix(*ss) @ np.linalg.inv(H) @ np.linalg.inv(_scale_matrix(*cs))
    if prior is None:
        warped = cv2.warpPerspective(sh, P, (w, h), flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP,
                                     borderMode=cv2.BORDER_CONSTANT, borderValue=0)
        inside = cv2.warpPerspective(np.full(sh.shape, 255, np.uint8), P, (w, h), flags=cv2.INTER_NEAREST | cv2.WARP_INVERSE_MAP,
                                     borderMode=cv2.BORDER_CONSTANT, borderValue=0) > 0
    else:
        Sc, Ss = np.linalg.inv(_scale_matrix(*cs)), _scale_matrix(*ss)
        ys, xs = np.mgrid[0:h, 0:w].astype(np.float64)
        c = np.stack([xs * Sc[0, 0] + Sc[0, 2], ys * Sc[1, 1] + Sc[1, 2]], -1).reshape(-1, 2) + prior.flow.reshape(-1, 2)
        q = _apply_h(Ss @ np.linalg.inv(H), c).reshape(h, w, 2).astype(np.float32)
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
    return _scale_matrix(*map(float, scale)) @ np.asarray(K, float)


def _project(K: np.ndarray, T: np.ndarray, P: np.ndarray) -> np.ndarray:
    pc = P @ T[:3, :3].T + T[:3, 3]
    uv = pc @ K.T
    with np.errstate(divide="ignore", invalid="ignore"):
        return uv[:, :2] / uv[:, 2:3]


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
    max_points: int = 6000,
    iterations: int = 3,
) -> tuple[ResidualField, np.ndarray]:
    """The residual field from the mesh and the calibration pose: a rigid pose fit, not a free field.

    The flow (as in :func:`estimate_residual`) gives where the shot sees each calibration
    pixel; with the surface point behind that pixel (the mesh at the calibration pose) the
    shot's pose is fitted (PnP, RANSAC, then Levenberg-Marquardt), and the field is what that
    pose predicts: ``f(c) = H(project(K, T_shot, P(c))) - c``. Six numbers explain the whole
    field, so flow noise averages out and occlusion edges stay sharp.

    Parameters
    ----------
    shot, calibration, matrix, mask, shot_scale, calibration_scale : as :func:`estimate_residual`.
    points_part : (h, w, 3) part-frame mm of the surface behind each calibration-grid pixel,
        NaN (or all 0) where there is none; e.g. the twin's ``render_geometry`` with
        :func:`scaled_intrinsics`.
    K : (3, 3) full-resolution intrinsics (the shot's and the calibration image's: one camera).
    T_calibration : (4, 4) part -> camera of the calibration image, mm (the first pass's guess).
    iterations : passes; each re-warps the shot through the last pose and measures what is left.

    Returns
    -------
    (ResidualField, T_shot (4, 4) the fitted pose, mm). ``roughness_px`` is the p95 distance of
    the measured flow from the pose's prediction (inliers), ``support`` the inlier share of the mask.
    """
    field_, T = None, np.asarray(T_calibration, float)
    for _ in range(max(1, int(iterations))):
        # Each pass measures what the last pose leaves (small, so the flow is accurate) and refits.
        field_, T = _pose_pass(shot, calibration, matrix, mask, points_part, K, T, shot_scale, calibration_scale,
                               options, max_points, field_)
    return field_, T


def _pose_pass(shot, calibration, matrix, mask, points_part, K, T_calibration, shot_scale, calibration_scale,
               options, max_points, prior):
    cal, warped, flow, ok = _measure(shot, calibration, matrix, mask, shot_scale, calibration_scale, options, prior)
    if prior is not None:
        flow = flow + prior.flow  # the correspondence: c -> H^-1(c + f_prior(c) + flow(c)), to first order
    cs = tuple(map(float, calibration_scale))
    P = np.asarray(points_part, np.float64)
    if P.shape != cal.shape + (3,):
        raise ValueError(f"points_part must be (h, w, 3) on the calibration grid {cal.shape}; got {P.shape}")
    have = np.isfinite(P).all(axis=2) & (np.abs(P).sum(axis=2) > 0)
    ok = ok & have
    K = np.asarray(K, float)
    H = np.asarray(matrix, float)
    Hi = np.linalg.inv(H)
    S_inv = np.linalg.inv(_scale_matrix(*cs))
    h, w = cal.shape
    ys, xs = np.nonzero(ok)
    T0 = np.asarray(T_calibration, float)
    grid = (cs[0], 0.5 * cs[0] - 0.5, cs[1], 0.5 * cs[1] - 0.5)
    if len(xs) < 50:
        return prior or ResidualField(np.zeros((h, w, 2), np.float32), grid, 0.0, float("nan"), 0.0), T0
    pick = np.linspace(0, len(xs) - 1, min(max_points, len(xs))).astype(int)
    xs, ys = xs[pick], ys[pick]
    c = np.c_[xs, ys].astype(float) @ S_inv[:2, :2].T + S_inv[:2, 2]
    target = c + flow[ys, xs].astype(float)
    obs = _apply_h(Hi, target)
    Pp = P[ys, xs]
    rvec0 = cv2.Rodrigues(T0[:3, :3])[0]
    tvec0 = T0[:3, 3].reshape(3, 1).copy()
    okp, rvec, tvec, inl = cv2.solvePnPRansac(Pp, obs, K, None, rvec0.copy(), tvec0.copy(), useExtrinsicGuess=True,
                                              iterationsCount=200, reprojectionError=0.5, confidence=0.999,
                                              flags=cv2.SOLVEPNP_ITERATIVE)
    if not okp or inl is None or len(inl) < 6:
        return prior or ResidualField(np.zeros((h, w, 2), np.float32), grid, 0.0, float("nan"), 0.0), T0
    inl = inl.ravel()
    rvec, tvec = cv2.solvePnPRefineLM(Pp[inl], obs[inl], K, None, rvec, tvec)
    T = np.eye(4)
    T[:3, :3] = cv2.Rodrigues(rvec)[0]
    T[:3, 3] = tvec.ravel()
    dev = np.linalg.norm(_project(K, T, Pp[inl]) - obs[inl], axis=1)
    # The field on the whole grid where the surface is known; elsewhere the nearest known value.
    gy, gx = np.nonzero(have)
    cg = np.c_[gx, gy].astype(float) @ S_inv[:2, :2].T + S_inv[:2, 2]
    fg = _apply_h(H, _project(K, T, P[gy, gx])) - cg
    fld = np.zeros((h, w, 2), np.float32)
    fld[gy, gx] = fg
    if (~have & mask).any():
        wgt = have.astype(np.float32)
        sig = max(2.0, options.erode_px * min(cs))
        den = cv2.GaussianBlur(wgt, (0, 0), sig)
        num = cv2.GaussianBlur(fld, (0, 0), sig)
        with np.errstate(invalid="ignore", divide="ignore"):
            fill = np.nan_to_num(num / den[..., None])
        fld[~have] = fill[~have]
    mag = np.linalg.norm(fld[mask], axis=1)
    p99 = float(np.percentile(mag, 99)) if len(mag) else 0.0
    support = float(len(inl) / len(pick) * ok.sum() / max(1, mask.sum()))
    my, mx = np.nonzero(mask & have)
    mp = np.linspace(0, len(mx) - 1, min(4 * max_points, len(mx))).astype(int)
    ext = pose_extrapolation_px(K, T, Pp[inl], P[my[mp], mx[mp]], float(np.median(dev)))
    return ResidualField(flow=fld, grid=grid, p99_px=p99, roughness_px=float(np.percentile(dev, 95)),
                         support=support, extrapolation_px=ext), T


def pose_extrapolation_px(K: np.ndarray, T: np.ndarray, measured_part: np.ndarray, region_part: np.ndarray,
                          noise_px: float, *, quantile: float = 95.0) -> float:
    """How far the measurements leave a fitted pose free to move the region, px.

    Of all small pose changes, the one that moves the ``region_part`` points most (RMS) for a
    given RMS motion of the ``measured_part`` points is scaled to move the measured points by
    ``noise_px`` RMS (what the flow cannot tell apart); returned is the ``quantile`` of the
    region points' motion under it. A flat measured patch cannot separate a sideways shift from
    a tilt, so surface at another depth the flow did not follow moves unmeasured: large here.

    Parameters
    ----------
    K : (3, 3) px. T : (4, 4) the fitted pose, part -> camera, mm.
    measured_part : (n, 3) part mm of the points the pose was fitted to (the inliers).
    region_part : (m, 3) part mm of the region's surface (e.g. a sample of the mask).
    noise_px : the measurements' typical deviation from the fit, px (e.g. the inliers' median).

    Returns
    -------
    px, full resolution (NaN with fewer than 6 measured or no region points).
    """
    Pm = np.asarray(measured_part, np.float64).reshape(-1, 3)
    Pr = np.asarray(region_part, np.float64).reshape(-1, 3)
    if len(Pm) < 6 or len(Pr) == 0 or not np.isfinite(noise_px):
        return float("nan")
    T = np.asarray(T, float)
    rvec, tvec = cv2.Rodrigues(T[:3, :3])[0], T[:3, 3].reshape(3, 1)
    Jm = cv2.projectPoints(Pm, rvec, tvec, np.asarray(K, float), None)[1][:, :6]
    Jr = cv2.projectPoints(Pr, rvec, tvec, np.asarray(K, float), None)[1][:, :6]
    B = Jm.T @ Jm / len(Pm)
    A = Jr.T @ Jr / len(Pr)
    # Generalised eigenproblem A d = l B d (invariant to the units of rotation and translation).
    B = B + 1e-9 * np.diag(np.diag(B)) + 1e-300 * np.eye(6)
    L = np.linalg.cholesky(B)
    Li = np.linalg.inv(L)
    _, V = np.linalg.eigh(Li @ A @ Li.T)
    d = Li.T @ V[:, -1]
    rms_m = float(np.sqrt(np.mean(np.sum((Jm @ d).reshape(-1, 2) ** 2, axis=1))))
    if not rms_m > 0:
        return float("inf")
    move = np.linalg.norm((Jr @ d).reshape(-1, 2), axis=1) * (float(noise_px) / rms_m)
    return float(np.percentile(move, quantile))


def _apply_h(H: np.ndarray, pts: np.ndarray) -> np.ndarray:
    q = pts @ H[:2, :2].T + H[:2, 2]
    z = pts @ H[2, :2] + H[2, 2]
    return q / z[:, None]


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
        return (f"pose warp not pinned down by the flow: within its noise the pose can move 5% of the mask by "
                f"{shown_past(f.extrapolation_px, options.max_extrapolation_px, 2, limit_text=f'{options.max_extrapolation_px:g}')} px "
                f"> {options.max_extrapolation_px:g} px (depth the flow could not follow, "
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
    Hi = np.linalg.inv(np.asarray(matrix, float))
    q = c @ Hi[:2, :2].T + Hi[:2, 2]
    z = c @ Hi[2, :2] + Hi[2, 2]
    s_full = q / z[:, None]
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
