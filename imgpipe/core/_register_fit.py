"""Registration's models: the geometry of a fitted transform (corners, decomposition), the robust and weighted
fits, their residuals and the auto model choice (private to :mod:`imgpipe.core.register`)."""

from __future__ import annotations

import math
from typing import Literal

import cv2
import numpy as np

from imgpipe.core.homography import apply_homography


Robust = Literal["magsac", "ransac"]


def _corners(size: tuple[int, int]) -> np.ndarray:
    w, h = size
    return np.array([[0, 0], [w - 1, 0], [w - 1, h - 1], [0, h - 1]], np.float64)


def corner_error(H_est: np.ndarray, H_true: np.ndarray, size: tuple[int, int]) -> float:
    """Mean distance, px, between the 4 image corners mapped by ``H_est`` and by ``H_true``."""
    c = _corners(size)
    return float(np.linalg.norm(apply_homography(H_est, c) - apply_homography(H_true, c), axis=1).mean())


def decompose(H: np.ndarray, size: tuple[int, int]) -> dict[str, float]:
    """Shift, rotation, scale and non-affine-ness of a shot -> calibration homography.

    Parameters
    ----------
    H : (3, 3) shot px -> calibration px, full resolution.
    size : full-resolution (w, h) px.

    Returns
    -------
    dict with ``shift_x_px``, ``shift_y_px`` (where the shot centre lands
    minus the centre, px), ``rotation_deg`` (of the local linear map at the
    centre, counter-clockwise in image axes, deg), ``scale`` (sqrt of its
    determinant), ``nonaffine_px`` (largest corner distance, px, between ``H``
    and the affine map that best fits it over a 5x5 grid).
    """
    H = np.asarray(H, np.float64)
    w, h = size
    c = np.array([(w - 1) / 2, (h - 1) / 2])
    cm = apply_homography(H, c[None])[0]
    # Jacobian at the centre by central differences (exact enough for a homography)
    e = 1.0
    d = apply_homography(H, c + np.array([[e, 0], [-e, 0], [0, e], [0, -e]]))
    J = np.column_stack([(d[0] - d[1]) / (2 * e), (d[2] - d[3]) / (2 * e)])
    rot = math.degrees(math.atan2(J[1, 0] - J[0, 1], J[0, 0] + J[1, 1]))
    det = float(np.linalg.det(J))
    scale = math.sqrt(det) if det > 0 else float("nan")
    gx, gy = np.meshgrid(np.linspace(0, w - 1, 5), np.linspace(0, h - 1, 5))
    g = np.column_stack([gx.ravel(), gy.ravel()])
    gh = apply_homography(H, g)
    X = np.column_stack([g, np.ones(len(g))])
    A, *_ = np.linalg.lstsq(X, gh, rcond=None)
    cc = _corners(size)
    nonaff = float(np.linalg.norm(np.column_stack([cc, np.ones(4)]) @ A - apply_homography(H, cc), axis=1).max())
    return {"shift_x_px": float(cm[0] - c[0]), "shift_y_px": float(cm[1] - c[1]), "rotation_deg": rot,
            "scale": scale, "nonaffine_px": nonaff}


def _robust(model: str, src: np.ndarray, dst: np.ndarray, thr: float, robust: str) -> tuple[np.ndarray | None, np.ndarray]:
    """Robust fit; returns (H or None, inlier mask bool)."""
    src = np.ascontiguousarray(src, np.float32).reshape(-1, 1, 2)
    dst = np.ascontiguousarray(dst, np.float32).reshape(-1, 1, 2)
    n = len(src)
    empty = np.zeros(n, bool)
    need = 4 if model == "homography" else (3 if model == "affine" else 2)
    if n < need + 1:
        return None, empty
    method = cv2.USAC_MAGSAC if robust == "magsac" else cv2.RANSAC
    if model == "homography":
        H, m = cv2.findHomography(src, dst, method, thr, maxIters=5000, confidence=0.999)
    elif model == "affine":
        A, m = cv2.estimateAffine2D(src, dst, method=method, ransacReprojThreshold=thr, maxIters=5000, confidence=0.999)
        H = None if A is None else np.vstack([A, [0, 0, 1.0]])
    else:
        # USAC has no 4-dof solver; RANSAC + LM refinement for the similarity
        A, m = cv2.estimateAffinePartial2D(src, dst, method=cv2.RANSAC, ransacReprojThreshold=thr,
                                           maxIters=5000, confidence=0.999)
        H = None if A is None else np.vstack([A, [0, 0, 1.0]])
    if H is None or m is None or not np.all(np.isfinite(H)):
        return None, empty
    return np.asarray(H, np.float64), m.ravel().astype(bool)


def _residuals(H: np.ndarray, src: np.ndarray, dst: np.ndarray) -> np.ndarray:
    return np.linalg.norm(apply_homography(H, src) - np.asarray(dst, np.float64).reshape(-1, 2), axis=1)


def _normaliser(p: np.ndarray) -> np.ndarray:
    c = p.mean(axis=0)
    s = math.sqrt(2) / max(np.sqrt(((p - c) ** 2).sum(axis=1)).mean(), 1e-9)
    return np.array([[s, 0, -s * c[0]], [0, s, -s * c[1]], [0, 0, 1.0]])


def _fit_weighted(model: str, src: np.ndarray, dst: np.ndarray, W: np.ndarray, H0: np.ndarray | None = None
                  ) -> np.ndarray:
    """Fit minimising sum_i r_i^T W_i r_i, r_i = H(src_i) - dst_i (W_i: 2x2 information, dst frame).

    Linear least squares for similarity and affine; Gauss-Newton from ``H0``
    (or the affine fit) for the homography. Computed in normalised
    coordinates for conditioning.
    """
    Ts, Td = _normaliser(src), _normaliser(dst)
    k = Td[0, 0]
    s = apply_homography(Ts, src)
    d = apply_homography(Td, dst)
    Wn = W / (k * k)
    n = len(s)
    x, y = s[:, 0], s[:, 1]
    one, zero = np.ones(n), np.zeros(n)

    def solve_linear(M: np.ndarray) -> np.ndarray:  # M: (n, 2, p)
        WM = Wn @ M
        A = np.tensordot(M, WM, axes=([0, 1], [0, 1]))
        b = np.tensordot(WM, d, axes=([0, 1], [0, 1]))
        return np.linalg.solve(A + 1e-12 * np.eye(A.shape[0]), b)

    if model == "similarity":
        M = np.stack([np.stack([x, -y, one, zero], 1), np.stack([y, x, zero, one], 1)], 1)
        a, b_, tx, ty = solve_linear(M)
        Hn = np.array([[a, -b_, tx], [b_, a, ty], [0, 0, 1.0]])
    else:
        M = np.stack([np.stack([x, y, one, zero, zero, zero], 1), np.stack([zero, zero, zero, x, y, one], 1)], 1)
        p = solve_linear(M)
        Hn = np.array([[p[0], p[1], p[2]], [p[3], p[4], p[5]], [0, 0, 1.0]])
        if model == "homography":
            if H0 is not None:
                Hn = Td @ H0 @ np.linalg.inv(Ts)
                Hn = Hn / Hn[2, 2]
            h = Hn.ravel()[:8].copy()
            for _ in range(8):
                u = h[0] * x + h[1] * y + h[2]
                v = h[3] * x + h[4] * y + h[5]
                z = h[6] * x + h[7] * y + 1.0
                r = np.stack([u / z - d[:, 0], v / z - d[:, 1]], 1)
                J = np.zeros((n, 2, 8))
                J[:, 0, 0:3] = np.stack([x, y, one], 1) / z[:, None]
                J[:, 1, 3:6] = np.stack([x, y, one], 1) / z[:, None]
                J[:, 0, 6:8] = -np.stack([x, y], 1) * (u / z ** 2)[:, None]
                J[:, 1, 6:8] = -np.stack([x, y], 1) * (v / z ** 2)[:, None]
                WJ = Wn @ J
                A = np.tensordot(J, WJ, axes=([0, 1], [0, 1]))
                g = np.tensordot(WJ, r, axes=([0, 1], [0, 1]))
                step = np.linalg.solve(A + 1e-9 * np.trace(A) / 8 * np.eye(8), -g)
                h += step
                if np.abs(step).max() < 1e-10:
                    break
            Hn = np.append(h, 1.0).reshape(3, 3)
    H = np.linalg.inv(Td) @ Hn @ Ts
    return H / H[2, 2]


def _wres(H: np.ndarray, src: np.ndarray, dst: np.ndarray, W: np.ndarray) -> np.ndarray:
    """Per-point r^T W r."""
    r = apply_homography(H, src) - dst
    return (r * (W @ r[:, :, None])[:, :, 0]).sum(axis=1)


def _strong_residual(H: np.ndarray, src: np.ndarray, dst: np.ndarray, W: np.ndarray) -> np.ndarray:
    """Residual length, px, counting each direction by its share of the patch's information."""
    lam = np.linalg.eigvalsh(W)[:, 1]
    return np.sqrt(_wres(H, src, dst, W) / np.maximum(lam, 1e-12))


def _weighted_rmse(H: np.ndarray, src: np.ndarray, dst: np.ndarray, W: np.ndarray) -> float:
    """sqrt(sum r^T W r / sum tr(W)/2): the RMS residual length for isotropic W."""
    return float(np.sqrt(_wres(H, src, dst, W).sum() / max(0.5 * np.trace(W, axis1=1, axis2=2).sum(), 1e-12)))


def _f_survival_4(dof: int, F: float) -> float:
    """P(X > F) for X ~ F(4, dof): scipy.special.fdtrc(4, dof, F), in closed form.

    With 4 numerator degrees of freedom the regularized incomplete beta
    I_x(dof/2, 2) is x^a (1 + a (1 - x)), a = dof/2, x = dof / (dof + 4 F).
    Closed form because importing scipy.special costs each worker ~0.25 s on its
    first shot; tests check it against scipy.
    """
    a = dof / 2.0
    x = dof / (dof + 4.0 * F)
    return float(np.exp(a * np.log(x)) * (1.0 + a * (1.0 - x)))


# auto: homography only if statistically AND practically better than similarity
_AUTO_P = 1e-3


_AUTO_CORNER_PX = 0.5


def _choose_auto(src: np.ndarray, dst: np.ndarray, W: np.ndarray, to_full: float, size_level: tuple[int, int],
                 H0: np.ndarray | None = None) -> tuple[str, np.ndarray, str]:
    """Similarity unless the homography's extra freedom is real. See :func:`register`."""
    n = len(src)
    Hs = _fit_weighted("similarity", src, dst, W)
    if n < 12:
        return "similarity", Hs, "too few points for a homography"
    Hh = _fit_weighted("homography", src, dst, W, H0)
    rss_s = float(_wres(Hs, src, dst, W).sum())
    rss_h = float(_wres(Hh, src, dst, W).sum())
    dof = 2 * n - 8
    F = ((rss_s - rss_h) / 4.0) / max(rss_h / dof, 1e-12)
    p = _f_survival_4(dof, F) if F > 0 else 1.0
    c = _corners(size_level)
    gap = float(np.linalg.norm(apply_homography(Hs, c) - apply_homography(Hh, c), axis=1).max()) * to_full
    why = f"F={F:.1f} p={p:.1e} corner gap {gap:.2f} px"
    if p < _AUTO_P and gap > _AUTO_CORNER_PX:
        return "homography", Hh, why
    return "similarity", Hs, why
