"""The composed warp from a registered shot to the classifier's output image.

The output is made straight from the shot in one geometric resampling: the
registration (shot -> calibration), the crop to the mask's bounding box and
the resize to the output size are composed into one map. Where that map
shrinks (the usual case: a 3000 px region into 500 px), the shot's region of
interest is first area-averaged down to about the output's sampling
(``INTER_AREA``, the same filter the plain path uses), so the final warp runs
near 1:1 and does not alias.

Frames: *shot* px (as decoded, possibly at ``1/reduction``), *full* shot px,
*calibration* px, *output* px. Pixel centres sit at integer coordinates.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from imgpipe.core.homography import apply_homography, pixel_scale
from imgpipe.core.masks import bounding_box
from imgpipe.core.options import ASPECTS, Aspect

__all__ = ["Aspect", "ASPECTS", "OutputGeometry", "output_geometry", "render_output", "reference_output", "choose_reduction", "scale_matrix"]

@dataclass(frozen=True)
class OutputGeometry:
    """Where a region's mask bounding box lands in the output image.

    Attributes
    ----------
    bbox : (x, y, w, h) of the mask in calibration px.
    size : output (width, height), px.
    content : (x, y, w, h) of the image content inside the output, px (the
        whole output for ``stretch``; letterboxed for ``pad``).
    weights : float32 (height, width) mask coverage of each output pixel, 0..1.
    """

    bbox: tuple[int, int, int, int]
    size: tuple[int, int]
    content: tuple[int, int, int, int]
    weights: np.ndarray

    def output_to_calibration(self) -> np.ndarray:
        """3x3 map from output px to calibration px (cv2.resize's pixel-centre convention)."""
        x0, y0, w, h = self.bbox
        ox, oy, cw, ch = self.content
        sx, sy = w / cw, h / ch
        return np.array([[sx, 0, x0 - ox * sx + 0.5 * sx - 0.5], [0, sy, y0 - oy * sy + 0.5 * sy - 0.5], [0, 0, 1.0]])

    @property
    def downscale(self) -> float:
        """Calibration px per output px, along the axis that shrinks least."""
        return min(self.bbox[2] / self.content[2], self.bbox[3] / self.content[3])


def _content(bbox_wh: tuple[int, int], size: tuple[int, int], aspect: Aspect) -> tuple[int, int, int, int]:
    W, H = size
    if aspect not in ASPECTS:
        raise ValueError(f"aspect must be one of {', '.join(ASPECTS)}, not {aspect!r}")
    if aspect == "stretch":
        return (0, 0, W, H)
    w, h = bbox_wh
    s = min(W / w, H / h)
    cw, ch = max(1, min(W, round(w * s))), max(1, min(H, round(h * s)))
    return ((W - cw) // 2, (H - ch) // 2, cw, ch)


def _place(content_img: np.ndarray, size: tuple[int, int], content: tuple[int, int, int, int]) -> np.ndarray:
    W, H = size
    ox, oy, cw, ch = content
    if (cw, ch) == (W, H):
        return content_img
    out = np.zeros((H, W) + content_img.shape[2:], content_img.dtype)
    out[oy : oy + ch, ox : ox + cw] = content_img
    return out


def output_geometry(mask: np.ndarray, *, size: tuple[int, int] = (500, 500), aspect: Aspect = "stretch") -> OutputGeometry:
    """Output geometry for a region's mask (bool, calibration px).

    ``stretch`` maps the bounding box onto the whole output; ``pad`` keeps its
    aspect ratio and letterboxes with black.
    """
    bbox = bounding_box(mask)
    x0, y0, w, h = bbox
    content = _content((w, h), size, aspect)
    crop = mask[y0 : y0 + h, x0 : x0 + w].astype(np.float32)
    weights = cv2.resize(crop, (content[2], content[3]), interpolation=cv2.INTER_AREA)
    return OutputGeometry(bbox=bbox, size=tuple(size), content=content, weights=_place(weights, size, content))


def scale_matrix(reduction: float) -> np.ndarray:
    """3x3 map from full-resolution px to px of an image decoded at ``1/reduction``."""
    r = float(reduction)
    return pixel_scale(1 / r, 1 / r)


def choose_reduction(geometry: OutputGeometry, *, max_reduction: int = 4) -> int:
    """Largest decode reduction (1, 2, 4, 8) that still samples the region at
    least as finely as the output does, capped at ``max_reduction``."""
    r = 1
    while r * 2 <= max_reduction and geometry.downscale / (r * 2) >= 1.0:
        r *= 2
    return r


def render_output(
    shot: np.ndarray,
    matrix: np.ndarray,
    geometry: OutputGeometry,
    *,
    reduction: int = 1,
    interpolation: int = cv2.INTER_CUBIC,
    oversample: int = 2,
) -> np.ndarray:
    """Make the output image from a shot in one composed resampling.

    Parameters
    ----------
    shot : (h, w, 3) or (h, w) uint8, the shot decoded at ``1/reduction``.
    matrix : 3x3 registration, full-resolution shot px -> calibration px.
    geometry : from :func:`output_geometry`.
    reduction : the shot's decode reduction (1, 2, 4 or 8).
    interpolation, oversample : the final warp runs at ``oversample`` x the
        output's sampling with this interpolation, then is area-averaged
        down. The defaults (cubic, 2) agree with the plain path to about one
        grey level on average, even on pixel-level noise.

    Returns
    -------
    (H, W[, 3]) uint8, the mask's bounding box of the registered shot,
    background black, in output px.
    """
    W, H = geometry.size
    k = max(1, int(oversample))
    # Warp at k x the output's sampling, then area-average by k: the final
    # interpolation blur shrinks by k, close to the plain path's full-res warp.
    up = np.array([[1 / k, 0, 0.5 / k - 0.5], [0, 1 / k, 0.5 / k - 0.5], [0, 0, 1.0]])
    # output px (oversampled) -> shot px (as decoded)
    p = scale_matrix(reduction) @ np.linalg.inv(matrix) @ geometry.output_to_calibration() @ up
    ox, oy, cw, ch = (v * k for v in geometry.content)
    corners = np.array([[ox, oy], [ox + cw - 1, oy], [ox + cw - 1, oy + ch - 1], [ox, oy + ch - 1]], float)
    src = apply_homography(p, corners)
    c = np.array([[ox + cw / 2, oy + ch / 2]])
    e = apply_homography(p, c + [[1.0, 0], [-1.0, 0], [0, 1.0], [0, -1.0]])  # central differences
    jac = np.stack([e[0] - e[1], e[2] - e[3]], axis=1) / 2
    # shot px per (oversampled) output px along each axis; rotations are small, so the axes stay apart
    step_x, step_y = float(np.hypot(*jac[:, 0])), float(np.hypot(*jac[:, 1]))
    img = shot
    if max(step_x, step_y) > 1.0:
        margin = int(np.ceil(2 * max(step_x, step_y))) + 2
        x0 = int(max(0, np.floor(src[:, 0].min()) - margin))
        y0 = int(max(0, np.floor(src[:, 1].min()) - margin))
        x1 = int(min(shot.shape[1], np.ceil(src[:, 0].max()) + margin + 1))
        y1 = int(min(shot.shape[0], np.ceil(src[:, 1].max()) + margin + 1))
        if x1 <= x0 or y1 <= y0:
            return np.zeros((H, W) + shot.shape[2:], np.uint8)
        roi = shot[y0:y1, x0:x1]
        sw, sh = max(1, round((x1 - x0) / max(step_x, 1.0))), max(1, round((y1 - y0) / max(step_y, 1.0)))
        img = cv2.resize(roi, (sw, sh), interpolation=cv2.INTER_AREA)
        fx, fy = sw / (x1 - x0), sh / (y1 - y0)
        small_to_shot = np.array([[1 / fx, 0, x0 + 0.5 / fx - 0.5], [0, 1 / fy, y0 + 0.5 / fy - 0.5], [0, 0, 1.0]])
        p = np.linalg.inv(small_to_shot) @ p
    warped = cv2.warpPerspective(
        img, p, (W * k, H * k), flags=interpolation | cv2.WARP_INVERSE_MAP, borderMode=cv2.BORDER_CONSTANT, borderValue=0
    )
    if k > 1:
        warped = cv2.resize(warped, (W, H), interpolation=cv2.INTER_AREA)
    wts = geometry.weights if warped.ndim == 2 else geometry.weights[..., None]
    return np.clip(warped.astype(np.float32) * wts + 0.5, 0, 255).astype(np.uint8)


def reference_output(
    shot_full: np.ndarray,
    matrix: np.ndarray,
    mask: np.ndarray,
    *,
    size: tuple[int, int] = (500, 500),
    aspect: Aspect = "stretch",
) -> np.ndarray:
    """The plain path, as the original cell did it: warp the full shot into the
    calibration frame, AND the mask, crop to its bounding box, resize with
    INTER_AREA. Slow; the reference that :func:`render_output` must agree with."""
    h, w = mask.shape
    warped = cv2.warpPerspective(shot_full, matrix, (w, h), flags=cv2.INTER_LINEAR, borderValue=0)
    warped[~mask] = 0
    x0, y0, bw, bh = bounding_box(mask)
    crop = warped[y0 : y0 + bh, x0 : x0 + bw]
    content = _content((bw, bh), size, aspect)
    return _place(cv2.resize(crop, (content[2], content[3]), interpolation=cv2.INTER_AREA), size, content)
