"""Registration's correspondences: image levels, SIFT features, windowed ratio-test matching and the patch
refinement by normalised cross-correlation (private to :mod:`imgpipe.core.register`)."""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import cv2
import numpy as np

from imgpipe.core.homography import apply_homography, pixel_scale
from imgpipe.core.options import Limits

if TYPE_CHECKING:  # an annotation only: imgpipe.core.register imports this module
    from imgpipe.core.register import Reference


_RATIO = 0.8  # Lowe's ratio, applied among candidates inside the allowed window


_KNN = 5


_PATCH_HALF = 15  # template 31 x 31 refine px


_SEARCH = 6  # search +-6 refine px around the coarse prediction


_PATCH_GRID = (12, 8)


_MIN_NCC = 0.5


def _gray(image: np.ndarray) -> np.ndarray:
    img = np.asarray(image)
    if img.dtype != np.uint8:
        raise ValueError(f"expected a uint8 image, got {img.dtype}")
    if img.ndim == 2:
        return img
    if img.ndim == 3 and img.shape[2] == 1:
        return img[..., 0]
    if img.ndim == 3 and img.shape[2] in (3, 4):
        return cv2.cvtColor(img, cv2.COLOR_BGR2GRAY if img.shape[2] == 3 else cv2.COLOR_BGRA2GRAY)
    raise ValueError(f"expected a BGR or gray image, got shape {img.shape}")


def _image_scale(img: np.ndarray, full_size: tuple[int, int], scale: float, what: str) -> tuple[float, float]:
    h, w = img.shape[:2]
    sx, sy = w / full_size[0], h / full_size[1]
    tol = 2.0 / min(full_size)
    if abs(sx - scale) > max(tol, 0.01 * scale) or abs(sy - scale) > max(tol, 0.01 * scale):
        raise ValueError(f"{what} is {w}x{h} px; at scale {scale} of {full_size[0]}x{full_size[1]} it should be "
                         f"{round(full_size[0] * scale)}x{round(full_size[1] * scale)}")
    # within a pixel of full * scale (DCT-reduced JPEG: ceil; resize: round): the pixel grid is
    # exactly ``scale``, a partial last pixel does not change it
    if abs(w - full_size[0] * scale) < 1 and abs(h - full_size[1] * scale) < 1:
        return float(scale), float(scale)
    return sx, sy


def _level(gray: np.ndarray, have: tuple[float, float], full_size: tuple[int, int], width: int) -> tuple[np.ndarray, tuple[float, float]]:
    """Area-downscale ``gray`` (at scale ``have``) to about ``width`` px wide; never upscale."""
    w_have = gray.shape[1]
    if width >= w_have:
        return gray, have
    f = width / full_size[0]
    sz = (max(8, round(full_size[0] * f)), max(8, round(full_size[1] * f)))
    out = cv2.resize(gray, sz, interpolation=cv2.INTER_AREA)
    # cv2.resize maps pixel centres by the ratio of the sizes
    return out, (have[0] * sz[0] / gray.shape[1], have[1] * sz[1] / gray.shape[0])


def _stretch(gray: np.ndarray) -> np.ndarray:
    """Map the 0.5th..99.5th percentile to 0..255. SIFT's contrast threshold is
    absolute, so without this a dim shot (exposure or lighting drift) loses its
    features while the calibration image keeps them. A flat image stays flat."""
    lo, hi = np.percentile(gray[::4, ::4], (0.5, 99.5))
    if hi - lo <= 4 or (lo <= 2 and hi >= 253):
        return gray
    a = 255.0 / (hi - lo)
    return cv2.convertScaleAbs(gray, alpha=a, beta=-lo * a)


def _sift(gray: np.ndarray, contrast: float, nfeatures: int = 0) -> tuple[np.ndarray, np.ndarray]:
    gray = _stretch(gray)
    sift = cv2.SIFT_create(nfeatures=nfeatures, contrastThreshold=contrast)
    kps, desc = sift.detectAndCompute(gray, None)
    if desc is None or not kps:
        return np.zeros((0, 2), np.float32), np.zeros((0, 128), np.float32)
    return np.array([k.pt for k in kps], np.float32), np.ascontiguousarray(desc, np.float32)


def _select_patches(gray: np.ndarray, half: int = _PATCH_HALF, grid: tuple[int, int] = _PATCH_GRID) -> np.ndarray:
    """Patch centres with the most 2-D texture (min eigenvalue of the structure tensor), up to 2 per grid cell."""
    h, w = gray.shape
    margin = half + _SEARCH + 2
    if w <= 2 * margin + 4 or h <= 2 * margin + 4:
        return np.zeros((0, 2), np.float32)
    g = cv2.GaussianBlur(gray, (0, 0), 0.8)
    ev = cv2.cornerMinEigenVal(g, blockSize=7, ksize=3)
    # texture over the whole template, not one corner: box-average the response
    ev = cv2.boxFilter(ev, -1, (half, half))
    floor = float(np.percentile(ev, 50)) * 0.5
    pts = []
    xs = np.linspace(margin, w - margin, grid[0] + 1).astype(int)
    ys = np.linspace(margin, h - margin, grid[1] + 1).astype(int)
    for j in range(grid[1]):
        for i in range(grid[0]):
            cell = ev[ys[j]:ys[j + 1], xs[i]:xs[i + 1]]
            if cell.size == 0:
                continue
            cy, cx = np.unravel_index(int(np.argmax(cell)), cell.shape)
            if cell[cy, cx] > floor and cell[cy, cx] > 0:
                pts.append((xs[i] + cx, ys[j] + cy))
    return np.array(pts, np.float32).reshape(-1, 2)


def _window_px(pts_full: np.ndarray, full_size: tuple[int, int], limits: Limits) -> np.ndarray:
    """Largest displacement, full-res px, the limits allow for shot points ``pts_full``."""
    w, h = full_size
    r = np.linalg.norm(pts_full - [(w - 1) / 2, (h - 1) / 2], axis=1)
    rot = 2 * math.sin(math.radians(limits.max_rotation_deg) / 2)
    return limits.max_shift_px + r * (rot + limits.max_scale_change) + limits.max_nonaffine_px + 8.0


def _match(ref: Reference, kp: np.ndarray, desc: np.ndarray, scale: tuple[float, float], fine: bool,
           limits: Limits, guide: np.ndarray | None = None, guide_px: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """Ratio-test matches restricted to a window. Returns (shot pts, ref pts), level px.

    Without ``guide`` the window is what ``limits`` allow around the shot
    point's own position; with ``guide`` (a full-res shot -> calibration fit)
    it is ``guide_px`` full-res px around where the guide maps the point.
    """
    ref_kp = ref.fine_features()[0] if fine else ref.kp
    if len(kp) < 2 or len(ref_kp) < 2:
        return np.zeros((0, 2)), np.zeros((0, 2))
    k = min(_KNN, len(ref_kp))
    idx, dist = ref._flann(fine).knnSearch(np.ascontiguousarray(desc, np.float32), k, params={"checks": 48})
    dist = np.sqrt(np.maximum(dist, 0))  # FLANN L2 returns squared distances
    Dinv = np.linalg.inv(pixel_scale(*scale))
    full = apply_homography(Dinv, kp)
    if guide is None:
        win = _window_px(full, ref.full_size, limits) * max(scale)
        pred = kp
    else:
        rscale = ref.fine_scale if fine else ref.feat_scale
        pred = apply_homography(pixel_scale(*rscale) @ guide, full)
        win = np.full(len(kp), guide_px * max(rscale))
    disp = np.linalg.norm(ref_kp[idx] - pred[:, None, :], axis=2)
    inside = disp <= win[:, None]
    # first and second in-window candidates; if the second is absent, the k-th overall bounds it from below
    order = np.argsort(~inside, axis=1, kind="stable")
    first = order[:, 0]
    rows = np.arange(len(kp))
    has1 = inside[rows, first]
    n_in = inside.sum(axis=1)
    second = np.where(n_in >= 2, order[:, 1], k - 1)
    d1 = dist[rows, first]
    d2 = dist[rows, second]
    good = has1 & (d1 < _RATIO * np.maximum(d2, 1e-9)) & ((n_in >= 2) | (first != k - 1))
    sel = rows[good]
    return kp[sel].astype(np.float64), ref_kp[idx[sel, first[sel]]].astype(np.float64)


def _refine(shot_r: np.ndarray, ref_img: np.ndarray, patches: np.ndarray, H_r: np.ndarray
            ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Re-find reference patches in the shot near ``H_r`` (shot -> ref, refine px).

    Each patch's neighbourhood in the shot is warped into the reference frame
    with ``H_r`` and the patch is located there by normalised cross-correlation.
    The peak is refined with a 2-D quadratic fit of the 3x3 correlation values;
    the negated Hessian of that quadratic is the patch's information matrix
    (ref frame): a patch on a streak constrains the position across the streak
    only, and the fits below weight it accordingly.

    Returns
    -------
    (shot pts (n, 2), ref pts (n, 2), information (n, 2, 2)), refine px.
    """
    h_ = _PATCH_HALF
    m = _SEARCH
    sz = 2 * (h_ + m) + 1
    Hinv = np.linalg.inv(H_r)
    hs, ws = shot_r.shape
    nbhd, peaks, ref_pts = [], [], []
    centres = np.round(np.asarray(patches, np.float64).reshape(-1, 2))
    sc = apply_homography(Hinv, centres)
    lo = h_ + m
    inside = (sc[:, 0] > lo) & (sc[:, 0] < ws - lo - 1) & (sc[:, 1] > lo) & (sc[:, 1] < hs - lo - 1)
    for cx, cy in centres[inside]:  # patches whose neighbourhood the shot contains
        ox, oy = cx - h_ - m, cy - h_ - m
        T = np.array([[1, 0, ox], [0, 1, oy], [0, 0, 1.0]])
        local = cv2.warpPerspective(shot_r, Hinv @ T, (sz, sz), flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP,
                                    borderMode=cv2.BORDER_REPLICATE)
        tpl = ref_img[int(cy) - h_:int(cy) + h_ + 1, int(cx) - h_:int(cx) + h_ + 1]
        res = cv2.matchTemplate(local, tpl, cv2.TM_CCOEFF_NORMED)
        _, peak, _, (px, py) = cv2.minMaxLoc(res)
        if peak < _MIN_NCC or not (0 < px < res.shape[1] - 1 and 0 < py < res.shape[0] - 1):
            continue
        nbhd.append(res[py - 1:py + 2, px - 1:px + 2])
        peaks.append((cx + px - m, cy + py - m))
        ref_pts.append((cx, cy))
    if not nbhd:
        return np.zeros((0, 2)), np.zeros((0, 2)), np.zeros((0, 2, 2))
    R = np.array(nbhd, np.float64)  # (n, 3, 3)
    g = np.stack([(R[:, 1, 2] - R[:, 1, 0]) / 2, (R[:, 2, 1] - R[:, 0, 1]) / 2], 1)
    axx = R[:, 1, 2] - 2 * R[:, 1, 1] + R[:, 1, 0]
    ayy = R[:, 2, 1] - 2 * R[:, 1, 1] + R[:, 0, 1]
    axy = (R[:, 2, 2] - R[:, 2, 0] - R[:, 0, 2] + R[:, 0, 0]) / 4
    # information = -Hessian of the peak; eigen-decomposition of the 2x2, vectorised
    info = -np.stack([np.stack([axx, axy], 1), np.stack([axy, ayy], 1)], 1)
    ev, V = np.linalg.eigh(info)  # ascending
    ev = np.where(ev > 0.02 * ev[:, 1:2], ev, 0.0)  # (almost) flat directions carry no position information
    inv_ev = np.divide(1.0, ev, out=np.zeros_like(ev), where=ev > 0)
    # Newton step only along the directions with curvature
    d = np.einsum("nij,nj,nkj,nk->ni", V, inv_ev, V, g)
    W = np.einsum("nij,nj,nkj->nik", V, ev, V)
    ok = (ev[:, 1] > 1e-4) & (np.abs(d).max(axis=1) <= 1.0)
    # the feature at ref (cx, cy) appears at peak + d in the warped shot: its shot position is H_r^-1(that)
    found = np.array(peaks, np.float64)[ok] + d[ok]
    return apply_homography(Hinv, found), np.array(ref_pts, np.float64)[ok], W[ok]
