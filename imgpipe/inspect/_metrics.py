"""Detection metrics against known truth: image and pixel AUROC, AUPRO (MVTec AD), detection rate, false alarms.

AUPRO follows the MVTec AD evaluation code (``generic_util.compute_pro`` and
``trapezoid``, Bergmann et al., "The MVTec Anomaly Detection Dataset", IJCV 2021): every
8-connected component of every truth mask is one region; at each threshold a region's overlap is
the fraction of its pixels scoring at or above the threshold, PRO is the mean overlap over all
regions of all images, FPR the fraction of normal pixels at or above it; the area under PRO(FPR)
is integrated by the trapezoid rule up to ``max_fpr`` (the curve interpolated linearly there) and
divided by ``max_fpr``, so a perfect detector scores 1.0.
"""

from __future__ import annotations

import math
from typing import Sequence

import numpy as np
from scipy import ndimage

__all__ = ["image_auroc", "pixel_auroc", "pro_curve", "aupro", "trapezoid"]

_EIGHT = np.ones((3, 3), bool)


def image_auroc(scores: Sequence[float], labels: Sequence[bool]) -> float:
    """ROC AUC of image scores against image labels (True = defective); NaN when one class is absent."""
    from sklearn.metrics import roc_auc_score

    y = np.asarray(labels, bool)
    if y.all() or not y.any():
        return math.nan
    return float(roc_auc_score(y, np.asarray(scores, float)))


def pixel_auroc(maps: Sequence[np.ndarray], truths: Sequence[np.ndarray], supports: Sequence[np.ndarray] | None = None) -> float:
    """ROC AUC over all pixels (inside ``supports`` where given) of score maps against truth masks."""
    from sklearn.metrics import roc_auc_score

    s, y = _pixels(maps, truths, supports)
    if y.all() or not y.any():
        return math.nan
    return float(roc_auc_score(y, s))


def _pixels(maps, truths, supports):
    ss, yy = [], []
    for i, (m, t) in enumerate(zip(maps, truths)):
        m, t = np.asarray(m), np.asarray(t) > 0
        if m.shape != t.shape:
            raise ValueError(f"score map {i} is {m.shape}, its truth mask {t.shape}: expected the same shape")
        if supports is not None:
            sup = np.asarray(supports[i], bool)
            ss.append(m[sup].ravel())
            yy.append(t[sup].ravel())
        else:
            ss.append(m.ravel())
            yy.append(t.ravel())
    if not ss:
        return np.zeros(0), np.zeros(0, bool)
    return np.concatenate(ss).astype(np.float64), np.concatenate(yy)


def pro_curve(maps: Sequence[np.ndarray], truths: Sequence[np.ndarray],
              supports: Sequence[np.ndarray] | None = None) -> tuple[np.ndarray, np.ndarray]:
    """(FPR, PRO) at every distinct score, ascending FPR, starting at (0, 0) (MVTec's ``compute_pro``).

    maps : per-image (H, W) scores. truths : per-image (H, W) masks (non-zero = defect); each
    8-connected component is one region. supports : per-image (H, W) bool, the pixels that count
    (the rest, e.g. outside a region's mask, are left out of both PRO and FPR); None: all.
    """
    fp_change, pro_change, scores = [], [], []
    n_ok, n_regions = 0, 0
    for i, (m, t) in enumerate(zip(maps, truths)):
        m, t = np.asarray(m, np.float64), np.asarray(t) > 0
        if m.shape != t.shape:
            raise ValueError(f"score map {i} is {m.shape}, its truth mask {t.shape}: expected the same shape")
        lab, n = ndimage.label(t, structure=_EIGHT)
        if supports is not None:
            sup = np.asarray(supports[i], bool)
            m, lab = m[sup], lab[sup]
            present = np.unique(lab[lab > 0])
            # a component wholly outside the support is not a region; renumber the rest 1..n
            remap = np.zeros(n + 1, np.int64)
            remap[present] = np.arange(1, len(present) + 1)
            lab, n = remap[lab], len(present)
        ok = lab == 0
        n_ok += int(ok.sum())
        fp = ok.astype(np.float64)
        pro = np.zeros(m.shape, np.float64)
        if n:
            sizes = np.bincount(lab.ravel(), minlength=n + 1).astype(np.float64)
            pro = np.where(ok, 0.0, 1.0 / sizes[lab])
        n_regions += n
        fp_change.append(fp.ravel())
        pro_change.append(pro.ravel())
        scores.append(m.ravel())
    if not scores or n_ok == 0 or n_regions == 0:
        raise ValueError("AUPRO needs at least one defect region and one normal pixel")
    s = np.concatenate(scores)
    order = np.argsort(-s, kind="mergesort")
    s = s[order]
    fpr = np.cumsum(np.concatenate(fp_change)[order]) / n_ok
    pro = np.cumsum(np.concatenate(pro_change)[order]) / n_regions
    # keep the last index of each distinct score: a threshold takes every pixel at that score at once
    keep = np.r_[np.flatnonzero(np.diff(s) != 0), len(s) - 1]
    fpr = np.clip(np.r_[0.0, fpr[keep]], 0.0, 1.0)
    pro = np.clip(np.r_[0.0, pro[keep]], 0.0, 1.0)
    return fpr, pro


def trapezoid(x: np.ndarray, y: np.ndarray, x_max: float) -> float:
    """Area under y(x) from x[0] to ``x_max`` by the trapezoid rule, y interpolated linearly at ``x_max``.

    x must be ascending; as MVTec's ``trapezoid``.
    """
    x, y = np.asarray(x, float), np.asarray(y, float)
    if x_max >= x[-1]:
        return float(np.trapezoid(y, x))
    i = int(np.searchsorted(x, x_max))  # first x >= x_max
    if i == 0:
        return 0.0
    xs, ys = x[:i], y[:i]
    y_at = y[i - 1] + (y[i] - y[i - 1]) * (x_max - x[i - 1]) / (x[i] - x[i - 1]) if x[i] != x[i - 1] else y[i]
    return float(np.trapezoid(np.r_[ys, y_at], np.r_[xs, x_max]))


def aupro(maps: Sequence[np.ndarray], truths: Sequence[np.ndarray], supports: Sequence[np.ndarray] | None = None,
          *, max_fpr: float = 0.3) -> float:
    """Normalised area under the PRO curve up to ``max_fpr`` (0.3 in MVTec AD): 1.0 is perfect."""
    if not 0 < max_fpr <= 1:
        raise ValueError(f"max_fpr must be in (0, 1]; got {max_fpr}")
    fpr, pro = pro_curve(maps, truths, supports)
    return trapezoid(fpr, pro, max_fpr) / max_fpr
