"""Image quality of a processed shot, measured inside its mask.

Pure functions: arrays in, numbers out. :func:`measure` computes the metrics
written into ``manifest.csv``; :func:`judge` compares them with the part's
:class:`QAThresholds` and returns the reasons a shot fails
(empty list: it passes). Shots that fail are *flagged*, not dropped.

All metrics are in the frame of the processed output (the 500x500 crop):
pixel counts are output px, luminance is 8-bit luma (Rec. 601, 0..255).

Sharpness is the variance of the Laplacian over the squared mean luma (so a
gain change is not mistaken for blur). It only means something as a
ratio against the calibration image of the same region processed the same
way (same crop and resize, identity transform): texture, scale and mask
size then cancel, and a ratio well below 1 is a focus or depth-of-field miss.
"""

from __future__ import annotations

import math
from typing import Mapping, Optional

import cv2
import numpy as np

from imgpipe.core.options import QAThresholds
from imgpipe.core.limits_text import shown_past

__all__ = ["QAThresholds", "METRICS", "sharpness", "tenengrad", "luma", "measure", "judge", "glare_mask", "no_part_reason",
           "BLACK_P99_LUMA", "FEATURELESS_SPREAD_LUMA"]

#: The keys of :func:`measure`, in manifest column order.
METRICS = (
    "sharpness",
    "sharpness_ratio",
    "luma_p1",
    "luma_p50",
    "luma_p99",
    "clipped_dark",
    "clipped_bright",
    "glare_fraction",
    "glare_blob_px",
)


# Border, px, dropped from the mask before a derivative filter: the step from
# the masked-out (black) surround would otherwise dominate the variance.
_EDGE_PX = 2


def _check(image: np.ndarray, mask: np.ndarray) -> np.ndarray:
    mask = np.asarray(mask)
    if mask.shape != image.shape[:2]:
        raise ValueError(f"mask shape {mask.shape} does not match image shape {image.shape[:2]}")
    mask = mask.astype(bool, copy=False)
    if not mask.any():
        raise ValueError("mask is empty: no pixels to measure")
    return mask


def luma(image: np.ndarray) -> np.ndarray:
    """8-bit luma (Rec. 601) of a BGR uint8 image; a 2-D image is returned as is."""
    if image.ndim == 2:
        return image
    if image.ndim == 3 and image.shape[2] == 1:
        return image[..., 0]
    return cv2.cvtColor(image, cv2.COLOR_BGR2GRAY)


def _inner(mask: np.ndarray) -> np.ndarray:
    inner = cv2.erode(mask.astype(np.uint8), np.ones((2 * _EDGE_PX + 1,) * 2, np.uint8), borderType=cv2.BORDER_REPLICATE)
    inner = inner.astype(bool)
    # A mask thinner than the filter: fall back to the mask itself.
    return inner if inner.any() else mask


def sharpness(gray: np.ndarray, mask: np.ndarray) -> float:
    """Variance of the Laplacian inside ``mask``, relative to the squared mean luma.

    Parameters
    ----------
    gray : (h, w) image (any numeric dtype; 8-bit luma is the convention) or
        BGR, which is converted to luma first.
    mask : (h, w) bool; pixels within 2 px of its border are left out so the
        mask edge does not count as detail.

    Returns
    -------
    float : variance of the 3x3 Laplacian over the squared mean grey level
        inside the mask, px^-4 (dimensionless in grey levels, so a uniform
        exposure gain leaves it unchanged). Compare it only with a value
        measured the same way at the same scale. 0 for an all-black region.
    """
    g = luma(gray) if gray.ndim == 3 else gray
    m = _check(g, mask)
    inner = _inner(m)
    f = g.astype(np.float32)
    mean = float(f[inner].mean())
    if mean <= 0:
        return 0.0
    lap = cv2.Laplacian(f, cv2.CV_32F, ksize=3, borderType=cv2.BORDER_REPLICATE)
    # Divided by mean^2: an exposure change (gain) must not read as blur.
    return float(lap[inner].astype(np.float64).var() / (mean * mean))


def tenengrad(gray: np.ndarray, mask: np.ndarray) -> float:
    """Tenengrad focus measure: mean squared Sobel gradient magnitude inside ``mask``.

    Same conventions as :func:`sharpness` (over the squared mean grey level, px^-2). Less
    sensitive to sensor noise than the Laplacian, less sensitive to blur too.
    """
    g = luma(gray) if gray.ndim == 3 else gray
    m = _check(g, mask)
    inner = _inner(m)
    f = g.astype(np.float32)
    mean = float(f[inner].mean())
    if mean <= 0:
        return 0.0
    gx = cv2.Sobel(f, cv2.CV_32F, 1, 0, ksize=3, borderType=cv2.BORDER_REPLICATE)
    gy = cv2.Sobel(f, cv2.CV_32F, 0, 1, ksize=3, borderType=cv2.BORDER_REPLICATE)
    return float((gx * gx + gy * gy)[inner].astype(np.float64).mean() / (mean * mean))


def glare_mask(image: np.ndarray, mask: np.ndarray, *, level: int = 252) -> np.ndarray:
    """Specular glare: masked pixels saturated (>= ``level``) in every channel."""
    m = _check(image, mask)
    sat = image >= level if image.ndim == 2 else np.all(image >= level, axis=2)
    return sat & m


def measure(
    image: np.ndarray,
    mask: np.ndarray,
    *,
    reference_sharpness: Optional[float],
    thresholds: Optional[QAThresholds] = None,
) -> dict[str, float]:
    """Quality metrics of one processed shot, inside its mask.

    Parameters
    ----------
    image : (h, w, 3) BGR uint8 processed output (e.g. 500x500).
    mask : (h, w) bool, the region's mask in the output frame.
    reference_sharpness : :func:`sharpness` of the calibration image of the
        same region, processed the same way (same crop, resize and mask, with
        the identity transform); None when unknown (ratio is then NaN).
    thresholds : only ``dark_level`` and ``bright_level`` (the clipping
        levels) are used here; default :class:`QAThresholds()`. Pass the
        part's ``part.qa`` so per-part levels apply.

    Returns
    -------
    dict with the keys of :data:`METRICS`:
        sharpness (variance of Laplacian), sharpness_ratio (shot / reference),
        luma_p1, luma_p50, luma_p99 (percentiles of 8-bit luma),
        clipped_dark, clipped_bright (fraction of masked px with luma at or
        below ``dark_level`` / at or above ``bright_level``),
        glare_fraction (fraction of masked px saturated in all channels),
        glare_blob_px (area, output px, of the largest 8-connected glare blob).
    """
    t = thresholds or QAThresholds()
    m = _check(image, mask)
    y = luma(image)
    vals = y[m]
    n = vals.size
    p1, p50, p99 = np.percentile(vals, [1, 50, 99])
    s = sharpness(y, m)
    ratio = s / reference_sharpness if reference_sharpness and reference_sharpness > 0 else math.nan

    g = glare_mask(image, m, level=t.bright_level)
    n_glare = int(g.sum())
    blob = 0
    if n_glare:
        count, _, stats, _ = cv2.connectedComponentsWithStats(g.astype(np.uint8), connectivity=8)
        blob = int(stats[1:, cv2.CC_STAT_AREA].max()) if count > 1 else 0
    return {
        "sharpness": s,
        "sharpness_ratio": float(ratio),
        "luma_p1": float(p1),
        "luma_p50": float(p50),
        "luma_p99": float(p99),
        "clipped_dark": float(np.count_nonzero(vals <= t.dark_level) / n),
        "clipped_bright": float(np.count_nonzero(vals >= t.bright_level) / n),
        "glare_fraction": n_glare / n,
        "glare_blob_px": float(blob),
    }


def _num(metrics: Mapping[str, object], key: str) -> Optional[float]:
    v = metrics.get(key)
    if v is None or v == "":
        return None
    try:
        f = float(v)  # manifest rows carry strings
    except (TypeError, ValueError):
        return None
    return None if math.isnan(f) else f


def judge(metrics: Mapping[str, object], thresholds: QAThresholds) -> list[str]:
    """Reasons a shot fails its QA thresholds (empty list: it passes).

    Parameters
    ----------
    metrics : output of :func:`measure` (or a manifest row: strings are
        parsed). Missing or NaN metrics are not judged: a shot without a
        reference sharpness is not flagged for blur.
    thresholds : the part's ``[qa]`` table.

    Returns
    -------
    list of short, human reasons, e.g. ``"blurred: sharpness 0.41x calibration (min 0.60)"``.
    """
    t = thresholds
    out: list[str] = []
    r = _num(metrics, "sharpness_ratio")
    if r is not None and r < t.min_sharpness_ratio:
        out.append(f"blurred: sharpness {shown_past(r, t.min_sharpness_ratio, 2)}x calibration (min {t.min_sharpness_ratio:.2f})")
    p50 = _num(metrics, "luma_p50")
    if p50 is not None and p50 < t.min_median_luma:
        out.append(f"underexposed: median luma {p50:.0f} (min {t.min_median_luma:.0f})")
    if p50 is not None and p50 > t.max_median_luma:
        out.append(f"overexposed: median luma {p50:.0f} (max {t.max_median_luma:.0f})")
    d = _num(metrics, "clipped_dark")
    if d is not None and d > t.max_clipped_dark:
        out.append(f"clipped shadows: {shown_past(d, t.max_clipped_dark, 1, percent=True)} at luma <= {t.dark_level} "
                   f"(max {t.max_clipped_dark:.1%})")
    b = _num(metrics, "clipped_bright")
    if b is not None and b > t.max_clipped_bright:
        out.append(f"clipped highlights: {shown_past(b, t.max_clipped_bright, 1, percent=True)} at luma >= {t.bright_level} "
                   f"(max {t.max_clipped_bright:.1%})")
    gf = _num(metrics, "glare_fraction")
    if gf is not None and gf > t.max_glare_fraction:
        out.append(f"glare: {shown_past(gf, t.max_glare_fraction, 2, percent=True)} saturated (max {t.max_glare_fraction:.2%})")
    gb = _num(metrics, "glare_blob_px")
    if gb is not None and gb > t.max_glare_blob_px:
        out.append(f"glare spot: {gb:.0f} px blob (max {t.max_glare_blob_px} px)")
    return out


#: A calibration image whose 99th-percentile luma (8-bit) is below this is black: the view shows no
#: lit surface (the tent's dark wall renders at about 15, a lit part at 100-250).
BLACK_P99_LUMA = 32.0
#: ... and one whose smoothed luma spans fewer grey levels than this (1st to 99th percentile) is
#: featureless: nothing to register (sensor noise is smoothed away first).
FEATURELESS_SPREAD_LUMA = 10.0


def no_part_reason(image: np.ndarray, mask: Optional[np.ndarray] = None) -> Optional[str]:
    """Why an image cannot be a region's calibration image because it shows no part, or None.

    ``image``: BGR or gray uint8, any scale (a 1/8 decode is plenty); ``mask``: bool (h, w), the
    region's pixels (default all). "black" when the 99th-percentile luma is below
    :data:`BLACK_P99_LUMA`; "featureless" when the luma, smoothed over ~1 % of the width, spans
    fewer than :data:`FEATURELESS_SPREAD_LUMA` grey levels.
    """
    g = luma(image).astype(np.float32)
    m = np.ones(g.shape, bool) if mask is None else _check(g, mask)
    p99 = float(np.percentile(g[m], 99))
    if p99 < BLACK_P99_LUMA:
        return f"shows no part: black (99th percentile luma {p99:.0f} < {BLACK_P99_LUMA:.0f})"
    smooth = cv2.GaussianBlur(g, (0, 0), max(1.0, 0.01 * g.shape[1]))
    lo, hi = np.percentile(smooth[m], [1, 99])
    if hi - lo < FEATURELESS_SPREAD_LUMA:
        return f"shows no part: featureless (luma spans {hi - lo:.1f} grey levels < {FEATURELESS_SPREAD_LUMA:.0f})"
    return None
