"""A 3 x 3 homography applied to points: the one implementation registration, the pose warp and the true error use."""

from __future__ import annotations

import cv2
import numpy as np

__all__ = ["apply_homography", "pixel_scale"]


def apply_homography(H: np.ndarray, pts: np.ndarray) -> np.ndarray:
    """``H`` (3, 3) applied to points (n, 2) px (any array of pairs): (n, 2) px, double precision.

    One pass of OpenCV's ``perspectiveTransform`` (about 7x numpy's three on 10^5 points). OpenCV gives 0
    where it cannot divide (non-finite, or within float epsilon of infinity); those points are computed
    again as ``(H p)_xy / (H p)_z`` in numpy, so every result is that quotient (inf or NaN included)."""
    p = np.ascontiguousarray(pts, np.float64).reshape(-1, 1, 2)
    if not len(p):
        return np.zeros((0, 2))
    H = np.asarray(H, np.float64)
    out = cv2.perspectiveTransform(p, H).reshape(-1, 2)
    zero = np.flatnonzero((out[:, 0] == 0) & (out[:, 1] == 0))
    if len(zero):
        q = p[zero, 0]
        with np.errstate(divide="ignore", invalid="ignore"):
            out[zero] = (q @ H[:2, :2].T + H[:2, 2]) / (q @ H[2, :2] + H[2, 2])[:, None]
    return out


def pixel_scale(sx: float, sy: float) -> np.ndarray:
    """3x3 map from full-resolution px to px of the same image at scale (sx, sy) (px per full-res px),
    pixel centres at integers (OpenCV): ``x_s = sx (x + 0.5) - 0.5``."""
    return np.array([[sx, 0, 0.5 * sx - 0.5], [0, sy, 0.5 * sy - 0.5], [0, 0, 1.0]])
