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
from typing import Any

import cv2
import numpy as np

from imgpipe.core._register_fit import (Robust, _choose_auto, _fit_weighted, _residuals, _robust,
                                        _strong_residual, _weighted_rmse, _wres, corner_error, decompose)
from imgpipe.core.homography import apply_homography, pixel_scale
from imgpipe.core._register_match import _gray, _image_scale, _level, _match, _refine, _select_patches, _sift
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


# SIFT settings: the reference gets a lower contrast threshold (more candidates to
# match against, paid once); the shot's is higher (cheaper per shot).
_REF_CONTRAST = 0.02
_SHOT_CONTRAST = 0.03
_MAX_SHOT_FEATURES = 800  # strongest by response; caps the descriptor + matching cost
_FINE_CONTRAST = 0.015
_MAX_REF_FEATURES = 6000
_MAX_FINE_FEATURES = 6000
_COARSE_THR = 2.0  # robust-fit threshold, feature px
_GUIDE_COARSE_PX = 4.0  # window of the guided fine retry, coarse feature px
_REFINE_THR = 1.0  # robust-fit threshold, refine px
_MIN_REFINED = 12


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
            M = pixel_scale(*s) @ np.linalg.inv(pixel_scale(*self.refine_scale))
            pts = apply_homography(M, self.patches).astype(np.float32) if len(self.patches) else self.patches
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


# --------------------------------------------------------------------------- register


def _fail(reason: str, model: str, **kw: Any) -> Registration:
    return Registration(matrix=kw.pop("matrix", None), ok=False, reason=reason, model=model, **kw)


def _features_fit(gray: np.ndarray, have: tuple[float, float], full: tuple[int, int], reference: Reference,
                  coarse_model: str, limits: Limits, robust: Robust) -> dict[str, Any]:
    """The SIFT fit: coarse features, then (when the coarse fit falls short of the limits) finer ones guided by it.
    Returns the stage with the most inliers (H: shot px -> calibration px at full resolution, or None)."""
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
        Hf = None if H is None else np.linalg.inv(pixel_scale(*ref_scale)) @ H @ pixel_scale(*ls)
        cand = dict(H=Hf, features=len(kp), src=src, dst=dst, inl=inl, n_in=n_in, ls=ls, rs=ref_scale,
                    stage="fine" if fine else "coarse")
        if best is None or n_in > best["n_in"]:
            best = cand
        if Hf is not None and n_in >= limits.min_inliers and n_in >= limits.min_inlier_ratio * max(len(src), 1):
            break
        if len(kp) < 8:
            break  # blank or saturated: finer features will not help, and they are costly
    assert best is not None
    return best


def _patch_fit(gray: np.ndarray, have: tuple[float, float], full: tuple[int, int], reference: Reference,
               c: dict[str, Any], Hf: np.ndarray, model: str):
    """Patches re-found near the SIFT fit ``c`` (``Hf``) by cross-correlation, fitted with the SIFT inliers.

    Returns (Hf, model used, fit src, fit dst, fit weights, refined points, model reason, fit scale),
    or None when too few patches refine.
    """
    fit_src = None
    # refine at the reference's refine scale or the shot's own, whichever is smaller
    if have[0] < reference.refine_scale[0]:
        ref_img, patches, rsc = reference._refine_level(have)
    else:
        ref_img, patches, rsc = reference._refine_level(reference.refine_scale)
    shot_r, ssc = _level(gray, have, full, ref_img.shape[1])
    if shot_r.shape != ref_img.shape:
        ssc = (ssc[0] * ref_img.shape[1] / shot_r.shape[1], ssc[1] * ref_img.shape[0] / shot_r.shape[0])
        shot_r = cv2.resize(shot_r, (ref_img.shape[1], ref_img.shape[0]), interpolation=cv2.INTER_AREA)
    Dr, Ds = pixel_scale(*rsc), pixel_scale(*ssc)
    H_r = Dr @ Hf @ np.linalg.inv(Ds)
    fit = "homography" if model == "auto" else model
    # SIFT inliers in refine px: they constrain what patches on streaks cannot (along the streak)
    M_s = pixel_scale(*ssc) @ np.linalg.inv(pixel_scale(*c["ls"]))
    M_r = pixel_scale(*rsc) @ np.linalg.inv(pixel_scale(*c["rs"]))
    sift_src, sift_dst = apply_homography(M_s, c["src"]), apply_homography(M_r, c["dst"])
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
    if fit_src is None:
        return None
    to_full = 1.0 / rsc[0]
    why = ""
    if model == "auto":
        used_model, H_r, why = _choose_auto(all_src, all_dst, all_W, to_full, ref_img.shape[::-1], H_r)
    else:
        used_model = model
    return np.linalg.inv(Dr) @ H_r @ Ds, used_model, fit_src, fit_dst, fit_W, len(fit_src), why, rsc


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
    c = _features_fit(gray, have, full, reference, coarse_model, limits, robust)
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
    used_model = coarse_model
    fit_src = fit_dst = fit_W = None
    refined = 0
    _why = ""
    fit_scale: tuple[float, float] = c["ls"]
    if refine and len(reference.patches):
        got = _patch_fit(gray, have, full, reference, c, Hf, model)
        if got is not None:
            Hf, used_model, fit_src, fit_dst, fit_W, refined, _why, fit_scale = got
    if fit_src is None:
        # coarse fit only: model choice and residuals on SIFT inliers (isotropic weights)
        src, dst = c["src"][c["inl"]], c["dst"][c["inl"]]
        fit_W = np.tile(np.eye(2), (len(src), 1, 1))
        Dr, Ds = pixel_scale(*c["rs"]), pixel_scale(*c["ls"])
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
    D = pixel_scale(*fit_scale)
    H_lvl = D @ Hf @ np.linalg.inv(D)
    rmse = _weighted_rmse(H_lvl, fit_src, fit_dst, fit_W) / fit_scale[0] if len(fit_src) else float("nan")
    # SIFT inliers of the final fit
    Hm = pixel_scale(*c["rs"]) @ Hf @ np.linalg.inv(pixel_scale(*c["ls"]))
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
