"""Register a production shot to the calibration image of its region.

Pure functions: arrays in, a :class:`Registration` out; no I/O.

Pipeline (``register``)
-----------------------
1. Coarse: SIFT on a reduced grayscale copy (``FEATURE_WIDTH`` px wide, about
   1/8 of a 6240 px shot), FLANN KD-tree matching with Lowe's ratio test
   restricted to a window the :class:`Limits` allow (the cell
   moves little, so a match far from where the limits permit is a repeat of
   the texture, not the same feature), robust fit (OpenCV USAC MAGSAC++ by
   default, classic RANSAC on request).
2. Fine: ~100 textured patches of the calibration image (chosen once, in
   :func:`prepare_reference`, by the minimum eigenvalue of their structure
   tensor) are re-found in the shot near where the coarse fit maps them:
   the shot is warped into the calibration frame patch by patch and the
   patch is located by normalised cross-correlation, with a 2-D quadratic
   sub-pixel peak, at ``REFINE_WIDTH`` px (about 1/4 scale) or the shot's own
   scale if smaller. Each patch carries the curvature of its correlation
   peak as a 2x2 information matrix, so a patch on a brushing streak only
   constrains the position across the streak. Outliers are dropped with a
   1 px threshold (refine px) in the constrained directions; the final fit
   minimises the information-weighted residuals of the patches together
   with the SIFT inliers (which pin down what streaks cannot), each set
   weighted by its own residual variance.
3. Model choice (``model="auto"``), plausibility checks against ``Limits``.

When the coarse stage finds too few inliers (low-texture surfaces such as
machined or rolled metal, heavy blur), it is retried once with finer
features (SIFT on the refinement-scale image, twice the feature width, with
a lower contrast threshold; matching confined to a few px around the coarse
fit when that had at least 8 inliers) before the shot is rejected. The retry
costs ~0.5-1 s, and only for such shots.

Frames and units
----------------
The result's ``matrix`` maps SHOT pixel coordinates to CALIBRATION pixel
coordinates at full resolution, pixel centres at integer coordinates
(OpenCV). An image at scale ``s`` (image px per full-res px, area-averaged
or DCT-reduced) has pixel ``i`` centred on full-res ``(i + 0.5) / s - 0.5``.
"""

from __future__ import annotations

import io
import json
import math
from dataclasses import dataclass, field
from typing import Any, Literal

import cv2
import numpy as np

from imgpipe.core.options import MODEL_NAMES, Limits, ModelName
from imgpipe.core.limits_text import shown_past

__all__ = [
    "Limits",
    "ModelName",
    "MODEL_NAMES",
    "Reference",
    "Registration",
    "prepare_reference",
    "register",
    "plain_recipe",
    "corner_error",
    "decompose",
    "FEATURE_WIDTH",
    "REFINE_WIDTH",
]

#: Width, px, of the reduced image SIFT runs on (coarse stage).
FEATURE_WIDTH = 624
#: Width, px, of the image the patch refinement runs on.
REFINE_WIDTH = 1560
_FORMAT_VERSION = 2  # 2: features detected on a contrast-stretched copy

Robust = Literal["magsac", "ransac"]


# SIFT settings: the reference gets a lower contrast threshold (more candidates to
# match against, paid once); the shot's is higher (cheaper per shot).
_REF_CONTRAST = 0.02
_SHOT_CONTRAST = 0.03
_MAX_SHOT_FEATURES = 800  # strongest by response; caps the descriptor + matching cost
_FINE_CONTRAST = 0.015
_MAX_REF_FEATURES = 6000
_MAX_FINE_FEATURES = 6000
_RATIO = 0.8  # Lowe's ratio, applied among candidates inside the allowed window
_KNN = 5
_COARSE_THR = 2.0  # robust-fit threshold, feature px
_GUIDE_COARSE_PX = 4.0  # window of the guided fine retry, coarse feature px
_PATCH_HALF = 15  # template 31 x 31 refine px
_SEARCH = 6  # search +-6 refine px around the coarse prediction
_PATCH_GRID = (12, 8)
_MIN_NCC = 0.5
_REFINE_THR = 1.0  # robust-fit threshold, refine px
_MIN_REFINED = 12
# auto: homography only if statistically AND practically better than similarity
_AUTO_P = 1e-3
_AUTO_CORNER_PX = 0.5


# --------------------------------------------------------------------------- geometry helpers


def _scale_matrix(sx: float, sy: float) -> np.ndarray:
    """Full-res px -> px of an image at scale (sx, sy)."""
    return np.array([[sx, 0, 0.5 * sx - 0.5], [0, sy, 0.5 * sy - 0.5], [0, 0, 1.0]])


def _corners(size: tuple[int, int]) -> np.ndarray:
    w, h = size
    return np.array([[0, 0], [w - 1, 0], [w - 1, h - 1], [0, h - 1]], np.float64)


def _apply(H: np.ndarray, pts: np.ndarray) -> np.ndarray:
    p = np.asarray(pts, np.float64).reshape(-1, 2)
    q = p @ H[:2, :2].T + H[:2, 2]
    z = p @ H[2, :2] + H[2, 2]
    return q / z[:, None]


def corner_error(H_est: np.ndarray, H_true: np.ndarray, size: tuple[int, int]) -> float:
    """Mean distance, px, between the 4 image corners mapped by ``H_est`` and by ``H_true``."""
    c = _corners(size)
    return float(np.linalg.norm(_apply(np.asarray(H_est, float), c) - _apply(np.asarray(H_true, float), c), axis=1).mean())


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
    cm = _apply(H, c[None])[0]
    # Jacobian at the centre by central differences (exact enough for a homography)
    e = 1.0
    J = np.column_stack([(_apply(H, (c + [e, 0])[None])[0] - _apply(H, (c - [e, 0])[None])[0]) / (2 * e),
                         (_apply(H, (c + [0, e])[None])[0] - _apply(H, (c - [0, e])[None])[0]) / (2 * e)])
    rot = math.degrees(math.atan2(J[1, 0] - J[0, 1], J[0, 0] + J[1, 1]))
    det = float(np.linalg.det(J))
    scale = math.sqrt(det) if det > 0 else float("nan")
    gx, gy = np.meshgrid(np.linspace(0, w - 1, 5), np.linspace(0, h - 1, 5))
    g = np.column_stack([gx.ravel(), gy.ravel()])
    gh = _apply(H, g)
    X = np.column_stack([g, np.ones(len(g))])
    A, *_ = np.linalg.lstsq(X, gh, rcond=None)
    cc = _corners(size)
    nonaff = float(np.linalg.norm(np.column_stack([cc, np.ones(4)]) @ A - _apply(H, cc), axis=1).max())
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
    return np.linalg.norm(_apply(H, src) - np.asarray(dst, np.float64).reshape(-1, 2), axis=1)


# --------------------------------------------------------------------------- data


@dataclass
class Reference:
    """A prepared calibration image: features for matching, image + patches for refinement.

    Coordinates are in px of the level they belong to (``feat_scale``,
    ``fine_scale``, ``refine_scale`` = image px per full-res px).
    """

    full_size: tuple[int, int]
    feat_scale: tuple[float, float]
    kp: np.ndarray  # (N, 2) float32
    desc: np.ndarray  # (N, 128) float32
    refine_scale: tuple[float, float]
    refine_image: np.ndarray  # (h, w) uint8 gray
    patches: np.ndarray  # (K, 2) float32 patch centres, refine px
    #: fine-level features (on ``refine_image``), computed on first need
    kp_fine: np.ndarray | None = None
    desc_fine: np.ndarray | None = None
    _index: dict = field(default_factory=dict, repr=False, compare=False)
    _levels: dict = field(default_factory=dict, repr=False, compare=False)

    _ARRAYS = ("kp", "desc", "refine_image", "patches")
    _OPTIONAL = ("kp_fine", "desc_fine")

    @property
    def fine_scale(self) -> tuple[float, float]:
        return self.refine_scale

    def fine_features(self) -> tuple[np.ndarray, np.ndarray]:
        """SIFT features of the refinement image with a low contrast threshold (low-texture fallback)."""
        if self.kp_fine is None or self.desc_fine is None:
            self.kp_fine, self.desc_fine = _sift(self.refine_image, _FINE_CONTRAST, _MAX_FINE_FEATURES)
        return self.kp_fine, self.desc_fine

    def to_bytes(self) -> bytes:
        """Serialise with ``np.savez`` (no pickle)."""
        meta = {"version": _FORMAT_VERSION, "full_size": list(self.full_size), "feat_scale": list(self.feat_scale),
                "refine_scale": list(self.refine_scale)}
        arrays = {k: getattr(self, k) for k in self._ARRAYS}
        arrays.update({k: getattr(self, k) for k in self._OPTIONAL if getattr(self, k) is not None})
        for k in ("desc", "desc_fine"):
            # OpenCV's SIFT descriptors are whole numbers 0..255: store them as bytes, 4x smaller
            d = arrays.get(k)
            if d is not None and d.size and d.min() >= 0 and d.max() <= 255 and np.array_equal(d, np.round(d)):
                arrays[k] = d.astype(np.uint8)
        buf = io.BytesIO()
        np.savez(buf, meta=np.frombuffer(json.dumps(meta).encode(), np.uint8), **arrays)
        return buf.getvalue()

    @classmethod
    def from_bytes(cls, data: bytes) -> "Reference":
        """Inverse of :meth:`to_bytes`; ValueError for other data or another format version."""
        try:
            with np.load(io.BytesIO(data), allow_pickle=False) as z:
                meta = json.loads(z["meta"].tobytes().decode())
                arrays = {k: z[k] for k in cls._ARRAYS}
                arrays.update({k: z[k] for k in cls._OPTIONAL if k in z.files})
            for k in ("desc", "desc_fine"):
                if k in arrays:
                    arrays[k] = np.ascontiguousarray(arrays[k], np.float32)
        except Exception as e:  # zipfile / KeyError / JSON: all mean "not a reference"
            raise ValueError(f"not a serialised Reference ({type(e).__name__})") from None
        if meta.get("version") != _FORMAT_VERSION:
            raise ValueError(f"Reference format version {meta.get('version')} != {_FORMAT_VERSION}; prepare it again")
        return cls(full_size=tuple(meta["full_size"]), feat_scale=tuple(meta["feat_scale"]),
                   refine_scale=tuple(meta["refine_scale"]), **arrays)

    # lazily built, per process
    def _flann(self, fine: bool) -> Any:
        key = "fine" if fine else "coarse"
        if key not in self._index:
            desc = self.fine_features()[1] if fine else self.desc
            cv2.setRNGSeed(0x5EED)  # FLANN's randomised KD-trees: same trees every run
            self._index[key] = cv2.flann_Index(np.ascontiguousarray(desc, np.float32), {"algorithm": 1, "trees": 4})
        return self._index[key]

    def _refine_level(self, scale: tuple[float, float]) -> tuple[np.ndarray, np.ndarray, tuple[float, float]]:
        """Refinement image and patch centres at ``scale`` (<= refine_scale)."""
        if abs(scale[0] - self.refine_scale[0]) < 1e-9 and abs(scale[1] - self.refine_scale[1]) < 1e-9:
            return self.refine_image, self.patches, self.refine_scale
        key = (round(scale[0], 9), round(scale[1], 9))
        if key not in self._levels:
            w, h = self.full_size
            sz = (max(1, round(w * scale[0])), max(1, round(h * scale[1])))
            img = cv2.resize(self.refine_image, sz, interpolation=cv2.INTER_AREA)
            s = (self.refine_scale[0] * sz[0] / self.refine_image.shape[1],
                 self.refine_scale[1] * sz[1] / self.refine_image.shape[0])
            M = _scale_matrix(*s) @ np.linalg.inv(_scale_matrix(*self.refine_scale))
            pts = _apply(M, self.patches).astype(np.float32) if len(self.patches) else self.patches
            self._levels[key] = (img, pts, s)
        return self._levels[key]


@dataclass
class Registration:
    """Result of :func:`register`.

    ``matrix`` maps shot px -> calibration px at full resolution (None when no
    fit was found). ``ok`` is False with a one-line ``reason`` when any check
    failed. ``matches``: putative SIFT matches; ``inliers``: those within
    2 feature px of the final fit; ``rmse_px``: RMS residual, full-res px, of
    the refined patches under the final fit (weighted by each patch's
    information; the SIFT inliers when refinement was not possible).
    ``features``: SIFT keypoints in the shot; ``refined_points``: patches
    used; ``stage``: "coarse" or "fine" (the low-texture retry).
    """

    matrix: np.ndarray | None
    ok: bool
    reason: str | None
    model: str
    matches: int = 0
    inliers: int = 0
    inlier_ratio: float = 0.0
    rmse_px: float = float("nan")
    shift_px: tuple[float, float] = (float("nan"), float("nan"))
    rotation_deg: float = float("nan")
    scale: float = float("nan")
    nonaffine_px: float = float("nan")
    features: int = 0
    refined_points: int = 0
    stage: str = ""
    #: why auto chose its model (F statistic, p, corner gap); empty otherwise
    model_reason: str = ""

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready dict (NaN -> None, matrix as nested lists)."""

        def f(x: float) -> float | None:
            return None if x is None or not math.isfinite(x) else float(x)

        return {
            "ok": bool(self.ok), "reason": self.reason, "model": self.model,
            "matrix": None if self.matrix is None else [[float(v) for v in row] for row in self.matrix],
            "matches": int(self.matches), "inliers": int(self.inliers), "inlier_ratio": f(self.inlier_ratio),
            "rmse_px": f(self.rmse_px), "shift_x_px": f(self.shift_px[0]), "shift_y_px": f(self.shift_px[1]),
            "rotation_deg": f(self.rotation_deg), "scale": f(self.scale), "nonaffine_px": f(self.nonaffine_px),
            "features": int(self.features), "refined_points": int(self.refined_points), "stage": self.stage,
            "model_reason": self.model_reason,
        }


# --------------------------------------------------------------------------- preparation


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


def prepare_reference(image: np.ndarray, *, scale: float = 1.0, full_size: tuple[int, int] | None = None,
                      fine: bool = True) -> Reference:
    """Prepare a calibration image for :func:`register` (once per region; cache ``to_bytes()``).

    Parameters
    ----------
    image : calibration image, BGR or gray uint8, at ``scale``.
    scale : image px per full-resolution px (1, 0.5, 0.25, ...).
    full_size : full-resolution (w, h) px; default the image size / scale.
    fine : also compute the fine-level features of the low-texture retry now
        (~0.5 s, then part of ``to_bytes()``); False defers them to the
        first shot that needs them.

    Returns
    -------
    Reference
    """
    gray = _gray(image)
    h, w = gray.shape
    if full_size is None:
        full_size = (round(w / scale), round(h / scale))
    full_size = (int(full_size[0]), int(full_size[1]))
    have = _image_scale(gray, full_size, scale, "calibration image")
    feat, fs = _level(gray, have, full_size, FEATURE_WIDTH)
    kp, desc = _sift(feat, _REF_CONTRAST, _MAX_REF_FEATURES)
    ref_img, rs = _level(gray, have, full_size, REFINE_WIDTH)
    patches = _select_patches(ref_img)
    ref = Reference(full_size=full_size, feat_scale=fs, kp=kp, desc=desc, refine_scale=rs,
                    refine_image=np.ascontiguousarray(ref_img), patches=patches)
    if fine:
        ref.fine_features()
    return ref


# --------------------------------------------------------------------------- matching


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
    Dinv = np.linalg.inv(_scale_matrix(*scale))
    full = _apply(Dinv, kp)
    if guide is None:
        win = _window_px(full, ref.full_size, limits) * max(scale)
        pred = kp
    else:
        rscale = ref.fine_scale if fine else ref.feat_scale
        pred = _apply(_scale_matrix(*rscale) @ guide, full)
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


# --------------------------------------------------------------------------- refinement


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
    sc = _apply(Hinv, centres)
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
    return _apply(Hinv, found), np.array(ref_pts, np.float64)[ok], W[ok]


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
    s = _apply(Ts, src)
    d = _apply(Td, dst)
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
    r = _apply(H, src) - dst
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
    gap = float(np.linalg.norm(_apply(Hs, c) - _apply(Hh, c), axis=1).max()) * to_full
    why = f"F={F:.1f} p={p:.1e} corner gap {gap:.2f} px"
    if p < _AUTO_P and gap > _AUTO_CORNER_PX:
        return "homography", Hh, why
    return "similarity", Hs, why


# --------------------------------------------------------------------------- register


def _fail(reason: str, model: str, **kw: Any) -> Registration:
    return Registration(matrix=kw.pop("matrix", None), ok=False, reason=reason, model=model, **kw)


def register(
    shot: np.ndarray,
    reference: Reference,
    *,
    scale: float = 1.0,
    model: ModelName = "auto",
    limits: Limits = Limits(),
    robust: Robust = "magsac",
    refine: bool = True,
) -> Registration:
    """Register a shot to its region's calibration image.

    Parameters
    ----------
    shot : production shot, BGR or gray uint8, at ``scale`` of the
        reference's full resolution.
    reference : from :func:`prepare_reference`.
    scale : shot image px per full-res px (1, 0.5, 0.25).
    model : "similarity" (4 dof), "affine" (6), "homography" (8) or "auto".
        auto fits both similarity and homography (least squares) to the
        refined inlier correspondences and takes the homography only when
        (a) the F-test of the residual sums of squares,
        F = ((RSS_sim - RSS_hom) / 4) / (RSS_hom / (2n - 8)),
        rejects the similarity at p < 1e-3, and (b) the two fits differ by
        more than 0.5 full-res px at some image corner (the extra freedom
        matters at the accuracy we need). ``Registration.model`` tells which.
    limits : plausibility limits; any failed check gives ``ok=False`` and a
        one-line reason naming the check and the values.
    robust : "magsac" (OpenCV USAC MAGSAC++) or "ransac" for the robust fits
        (the similarity always uses RANSAC: USAC has no 4-dof solver).
    refine : re-find patches near the coarse fit (default); False returns the
        coarse SIFT fit.

    Returns
    -------
    Registration, ``matrix`` shot px -> calibration px at full resolution.
    """
    if model not in MODEL_NAMES:
        raise ValueError(f"model must be {', '.join(MODEL_NAMES[:-1])} or {MODEL_NAMES[-1]}, not {model!r}")
    full = reference.full_size
    gray = _gray(shot)
    have = _image_scale(gray, full, scale, "shot")

    coarse_model = "homography" if model == "auto" else model
    best = None
    for fine in (False, True):
        width = reference.refine_image.shape[1] if fine else FEATURE_WIDTH
        lvl, ls = _level(gray, have, full, width)
        kp, desc = _sift(lvl, _FINE_CONTRAST if fine else _SHOT_CONTRAST, _MAX_FINE_FEATURES if fine else _MAX_SHOT_FEATURES)
        ref_scale = reference.fine_scale if fine else reference.feat_scale
        # the retry is guided by the coarse fit when it has some support: a tight window
        # keeps the ratio test meaningful among the many similar fine features
        guided = fine and best is not None and best["H"] is not None and best["n_in"] >= 8
        src, dst = _match(reference, kp, desc, ls, fine, limits, guide=best["H"] if guided else None,
                          guide_px=_GUIDE_COARSE_PX / reference.feat_scale[0])
        thr = _COARSE_THR
        H, inl = _robust(coarse_model, src, dst, thr, robust) if len(src) else (None, np.zeros(0, bool))
        if H is None and coarse_model == "homography" and len(src) >= 3:
            H, inl = _robust("similarity", src, dst, thr, robust)
        n_in = int(inl.sum())
        # to full res: D_ref^-1 H D_shot
        Hf = None if H is None else np.linalg.inv(_scale_matrix(*ref_scale)) @ H @ _scale_matrix(*ls)
        cand = dict(H=Hf, features=len(kp), src=src, dst=dst, inl=inl, n_in=n_in, ls=ls, rs=ref_scale,
                    stage="fine" if fine else "coarse")
        if best is None or n_in > best["n_in"]:
            best = cand
        if Hf is not None and n_in >= limits.min_inliers and n_in >= limits.min_inlier_ratio * max(len(src), 1):
            break
        if len(kp) < 8:
            break  # blank or saturated: finer features will not help, and they are costly
    assert best is not None
    c = best
    n_feat = c["features"]
    base = dict(features=n_feat, matches=len(c["src"]), stage=c["stage"])
    if n_feat < max(limits.min_inliers, 8):
        return _fail(f"too few features ({n_feat}) in the shot: blank, saturated, out of focus or textureless "
                     f"(need {max(limits.min_inliers, 8)})", model, **base)
    if c["H"] is None:
        return _fail(f"no consistent fit: {len(c['src'])} matches, none agree (wrong region or no overlap?)",
                     model, **base)
    if not np.all(np.isfinite(c["H"])) or abs(float(np.linalg.det(c["H"]))) < 1e-12:
        # A few chance matches (e.g. between parts that share too little texture) can agree on a
        # collapsed transform; it maps the image to a line and cannot be refined or inverted.
        return _fail(f"no consistent fit: {len(c['src'])} matches agree only on a degenerate (singular) transform "
                     "(wrong region, no overlap or too little shared texture?)", model, **base)

    Hf = c["H"]
    to_full = 1.0
    used_model = coarse_model
    fit_src = fit_dst = fit_W = None
    refined = 0
    _why = ""
    fit_scale: tuple[float, float] = c["ls"]
    if refine and len(reference.patches):
        # refine at the reference's refine scale or the shot's own, whichever is smaller
        if have[0] < reference.refine_scale[0]:
            ref_img, patches, rsc = reference._refine_level(have)
        else:
            ref_img, patches, rsc = reference._refine_level(reference.refine_scale)
        shot_r, ssc = _level(gray, have, full, ref_img.shape[1])
        if shot_r.shape != ref_img.shape:
            ssc = (ssc[0] * ref_img.shape[1] / shot_r.shape[1], ssc[1] * ref_img.shape[0] / shot_r.shape[0])
            shot_r = cv2.resize(shot_r, (ref_img.shape[1], ref_img.shape[0]), interpolation=cv2.INTER_AREA)
        Dr, Ds = _scale_matrix(*rsc), _scale_matrix(*ssc)
        H_r = Dr @ Hf @ np.linalg.inv(Ds)
        fit = "homography" if model == "auto" else model
        # SIFT inliers in refine px: they constrain what patches on streaks cannot (along the streak)
        M_s = _scale_matrix(*ssc) @ np.linalg.inv(_scale_matrix(*c["ls"]))
        M_r = _scale_matrix(*rsc) @ np.linalg.inv(_scale_matrix(*c["rs"]))
        sift_src, sift_dst = _apply(M_s, c["src"]), _apply(M_r, c["dst"])
        sift_thr = _COARSE_THR * rsc[0] / c["rs"][0]
        for _ in range(2):  # second pass: warp with the refined fit, smaller residual motion
            s_pts, r_pts, W = _refine(shot_r, ref_img, patches, H_r)
            if len(s_pts) < _MIN_REFINED:
                break
            # outliers: residual in the directions each patch constrains, iteratively re-fitted
            keep = _strong_residual(H_r, s_pts, r_pts, W) < 3 * _REFINE_THR
            Hn = H_r
            for _ in range(3):
                if keep.sum() < _MIN_REFINED:
                    break
                Hn = _fit_weighted(fit, s_pts[keep], r_pts[keep], W[keep], Hn if fit == "homography" else None)
                keep = _strong_residual(Hn, s_pts, r_pts, W) < _REFINE_THR
            if keep.sum() < _MIN_REFINED:
                break
            fit_src, fit_dst, fit_W = s_pts[keep], r_pts[keep], W[keep]
            # combine with the SIFT inliers, each set weighted by its own residual variance
            s_in = _residuals(Hn, sift_src, sift_dst) < sift_thr
            var_p = max(_wres(Hn, fit_src, fit_dst, fit_W).sum() / max(2 * len(fit_src) - 8, 1), 1e-9)
            var_s = max((_residuals(Hn, sift_src[s_in], sift_dst[s_in]) ** 2).sum() / max(2 * s_in.sum() - 8, 1), 1e-6)
            all_src = np.vstack([fit_src, sift_src[s_in]])
            all_dst = np.vstack([fit_dst, sift_dst[s_in]])
            all_W = np.concatenate([fit_W / var_p, np.tile(np.eye(2) / var_s, (int(s_in.sum()), 1, 1))])
            H_r = _fit_weighted(fit, all_src, all_dst, all_W, Hn if fit == "homography" else None)
        if fit_src is not None:
            refined = len(fit_src)
            to_full = 1.0 / rsc[0]
            if model == "auto":
                used_model, H_r, _why = _choose_auto(all_src, all_dst, all_W, to_full, ref_img.shape[::-1], H_r)
            else:
                used_model = model
            Hf = np.linalg.inv(Dr) @ H_r @ Ds
            fit_scale = rsc
    if fit_src is None:
        # coarse fit only: model choice and residuals on SIFT inliers (isotropic weights)
        src, dst = c["src"][c["inl"]], c["dst"][c["inl"]]
        fit_W = np.tile(np.eye(2), (len(src), 1, 1))
        Dr, Ds = _scale_matrix(*c["rs"]), _scale_matrix(*c["ls"])
        to_full = 1.0 / c["ls"][0]
        H_l = Dr @ Hf @ np.linalg.inv(Ds)
        if len(src) >= 4:
            if model == "auto":
                used_model, H_l, _why = _choose_auto(src, dst, fit_W, to_full,
                                                     (round(full[0] * c["ls"][0]), round(full[1] * c["ls"][1])), H_l)
            else:
                H_l = _fit_weighted(model, src, dst, fit_W, H_l if model == "homography" else None)
            Hf = np.linalg.inv(Dr) @ H_l @ Ds
        fit_src, fit_dst = src, dst
        fit_scale = c["ls"]
    Hf = Hf / Hf[2, 2]
    # residuals of the fit, full-res px (both point sets at the same level scale)
    D = _scale_matrix(*fit_scale)
    H_lvl = D @ Hf @ np.linalg.inv(D)
    rmse = _weighted_rmse(H_lvl, fit_src, fit_dst, fit_W) / fit_scale[0] if len(fit_src) else float("nan")
    # SIFT inliers of the final fit
    Hm = _scale_matrix(*c["rs"]) @ Hf @ np.linalg.inv(_scale_matrix(*c["ls"]))
    n_in = int((_residuals(Hm, c["src"], c["dst"]) < _COARSE_THR).sum()) if len(c["src"]) else 0
    ratio = n_in / len(c["src"]) if len(c["src"]) else 0.0
    g = decompose(Hf, full)
    out = Registration(matrix=Hf, ok=True, reason=None, model=used_model, matches=len(c["src"]), inliers=n_in,
                       inlier_ratio=ratio, rmse_px=rmse, shift_px=(g["shift_x_px"], g["shift_y_px"]),
                       rotation_deg=g["rotation_deg"], scale=g["scale"], nonaffine_px=g["nonaffine_px"],
                       features=n_feat, refined_points=refined, stage=c["stage"], model_reason=_why)
    out.reason = _check(out, limits)
    out.ok = out.reason is None
    return out


def _check(r: Registration, lim: Limits) -> str | None:
    """First failed plausibility check as one line, or None."""
    if r.inliers < lim.min_inliers:
        return (f"too few inliers ({r.inliers} of {r.matches} matches, need {lim.min_inliers}): "
                "wrong region, heavy blur or too little texture")
    if r.inlier_ratio < lim.min_inlier_ratio:
        return (f"inlier ratio {shown_past(r.inlier_ratio, lim.min_inlier_ratio, 2)} below limit {lim.min_inlier_ratio:.2f} "
                f"({r.inliers} of {r.matches})")
    if not math.isfinite(r.rmse_px) or r.rmse_px > lim.max_rmse_px:
        return f"inlier RMSE {shown_past(r.rmse_px, lim.max_rmse_px, 2)} px exceeds limit {lim.max_rmse_px:.2f} px"
    if abs(r.rotation_deg) > lim.max_rotation_deg:
        sign = "-" if r.rotation_deg < 0 else ""
        return f"rotation {sign}{shown_past(abs(r.rotation_deg), lim.max_rotation_deg, 1)} deg exceeds limit {lim.max_rotation_deg:.1f} deg"
    shift = math.hypot(*r.shift_px)
    if shift > lim.max_shift_px:
        return f"shift {shown_past(shift, lim.max_shift_px, 0)} px exceeds limit {lim.max_shift_px:.0f} px"
    if not math.isfinite(r.scale) or abs(r.scale - 1) > lim.max_scale_change:
        change = 100 * (r.scale - 1)
        shown = ("+" if change >= 0 else "-") + shown_past(abs(change), 100 * lim.max_scale_change, 1)
        return f"scale change {shown} % exceeds limit {100 * lim.max_scale_change:.1f} %"
    if r.nonaffine_px > lim.max_nonaffine_px:
        return (f"non-affine distortion {shown_past(r.nonaffine_px, lim.max_nonaffine_px, 1)} px exceeds limit "
                f"{lim.max_nonaffine_px:.1f} px")
    return None


# --------------------------------------------------------------------------- baseline


def plain_recipe(shot: np.ndarray, calibration: np.ndarray, *, ratio: float = 0.7, ransac_px: float = 5.0
                 ) -> tuple[np.ndarray | None, int, int]:
    """The textbook baseline: SIFT on both images as given, FLANN, ratio 0.7, RANSAC homography 5 px.

    Both images at the same scale; returns (H shot px -> calibration px or
    None, matches, inliers). Used by tests and benchmarks as the yardstick.
    """
    sift = cv2.SIFT_create()
    k1, d1 = sift.detectAndCompute(_gray(shot), None)
    k2, d2 = sift.detectAndCompute(_gray(calibration), None)
    if d1 is None or d2 is None or len(k1) < 2 or len(k2) < 2:
        return None, 0, 0
    fl = cv2.FlannBasedMatcher({"algorithm": 1, "trees": 5}, {"checks": 50})
    good = [m[0] for m in fl.knnMatch(d1, d2, k=2) if len(m) == 2 and m[0].distance < ratio * m[1].distance]
    if len(good) < 4:
        return None, len(good), 0
    src = np.float32([k1[m.queryIdx].pt for m in good])
    dst = np.float32([k2[m.trainIdx].pt for m in good])
    H, mask = cv2.findHomography(src, dst, cv2.RANSAC, ransac_px)
    if H is None:
        return None, len(good), 0
    return H / H[2, 2], len(good), int(mask.sum())
