"""Region bitmasks: rectangle, circle, polygon or mask image -> boolean mask and bounding box.

All coordinates are calibration-image pixels, x right, y down, pixel
centres at integer coordinates. Pure functions: a mask image is passed in
as an array (see :func:`imgpipe.imageio.read_image`), never read here.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Literal, Optional, get_args

import numpy as np

from imgpipe.errors import ImgpipeError

__all__ = ["MaskSpec", "MaskKind", "MASK_KINDS", "MaskError", "rasterize", "check_geometry", "mask_from_image", "bounding_box", "outline"]

MaskKind = Literal["image", "rect", "circle", "polygon"]
MASK_KINDS: tuple[str, ...] = get_args(MaskKind)
#: Largest |coordinate| of a mask's geometry, px: 16x the 6240 px sensor; beyond it is a typo, not a mask.
MAX_COORD_PX = 100_000

# Sub-pixel precision for cv2.fillPoly / cv2.circle (coordinates scaled by 2**_SHIFT).
_SHIFT = 4


class MaskError(ImgpipeError, ValueError):
    """A mask that cannot be used: empty, outside the image, or the wrong size."""

    code = "bad_mask"


@dataclass(frozen=True)
class MaskSpec:
    """A region's bitmask, in calibration-image px (x right, y down).

    Exactly the field named by ``kind`` is set: ``path`` (a mask image, any
    non-black pixel keeps; its pixels are passed to :func:`rasterize`, never
    read here), ``rect`` ([x, y, w, h]), ``circle`` ([cx, cy, r]) or
    ``polygon`` ([[x, y], ...], at least 3 points).
    """

    kind: MaskKind
    path: Optional[Path] = None
    rect: Optional[tuple[float, float, float, float]] = None
    circle: Optional[tuple[float, float, float]] = None
    polygon: Optional[tuple[tuple[float, float], ...]] = None

    def __post_init__(self) -> None:
        if self.kind not in MASK_KINDS:
            raise ValueError(f"mask kind must be one of {', '.join(MASK_KINDS)}, not {self.kind!r}")
        if getattr(self, self.kind if self.kind != "image" else "path") is None:
            raise ValueError(f"mask of kind {self.kind} has no value")
        values = [*(self.rect or ()), *(self.circle or ()), *(v for p in self.polygon or () for v in p)]
        if not all(math.isfinite(v) and abs(v) <= MAX_COORD_PX for v in values):
            raise ValueError(f"mask coordinates must be finite and within +-{MAX_COORD_PX} px")
        if self.rect is not None and (self.rect[2] <= 0 or self.rect[3] <= 0):
            raise ValueError("rect = [x, y, w, h] needs w > 0 and h > 0")
        if self.circle is not None and self.circle[2] <= 0:
            raise ValueError("circle = [cx, cy, r] needs r > 0")
        if self.polygon is not None and len(self.polygon) < 3:
            raise ValueError("polygon needs at least 3 [x, y] points")


def mask_from_image(image: np.ndarray) -> np.ndarray:
    """Mask image (1 or 3 channels, any dtype) -> bool (h, w). Any non-black pixel keeps."""
    if image.ndim == 3:
        if image.dtype.kind in "ui":  # integers: OR the channels, one pass each (np.any along the last axis is ~5x slower)
            acc = image[..., 0].copy()
            for c in range(1, image.shape[2]):
                acc |= image[..., c]
            return acc != 0
        return np.any(image != 0, axis=2)
    return image != 0


def _polygon_points(spec: MaskSpec) -> np.ndarray:
    if spec.kind == "rect":
        x, y, w, h = spec.rect
        # The rect covers pixels x .. x+w-1: its edges lie half a pixel outside those centres.
        return np.array([[x - 0.5, y - 0.5], [x + w - 0.5, y - 0.5], [x + w - 0.5, y + h - 0.5], [x - 0.5, y + h - 0.5]])
    if spec.kind == "circle":
        cx, cy, r = spec.circle
        n = max(64, int(2 * math.pi * r / 2))
        t = np.linspace(0, 2 * math.pi, n, endpoint=False)
        return np.stack([cx + r * np.cos(t), cy + r * np.sin(t)], axis=1)
    return np.asarray(spec.polygon, dtype=np.float64)


def _rect_window(spec: MaskSpec, w: int, h: int) -> tuple[int, int, int, int]:
    x, y, rw, rh = spec.rect
    return max(0, math.ceil(x)), max(0, math.ceil(y)), min(w, math.ceil(x + rw)), min(h, math.ceil(y + rh))


def _fill(pts: np.ndarray, shape: tuple[int, int], origin: tuple[int, int] = (0, 0)) -> np.ndarray:
    """uint8 raster of polygon ``pts`` (px) on a ``shape`` window whose pixel (0, 0) is image pixel ``origin``."""
    import cv2  # heavy: only drawing needs OpenCV; imgpipe.config imports this module (check_geometry), `imgpipe plan` draws nothing

    out = np.zeros(shape, np.uint8)
    # integer origins keep the fixed-point vertices exact: the window holds the very pixels of the whole raster
    fixed = np.round(pts * (1 << _SHIFT)).astype(np.int64) - np.array(origin, np.int64) * (1 << _SHIFT)
    cv2.fillPoly(out, [fixed.astype(np.int32)], 1, lineType=cv2.LINE_8, shift=_SHIFT)
    return out


def check_geometry(spec: MaskSpec, size: tuple[int, int]) -> None:
    """Raise :class:`MaskError` if a rect, circle or polygon keeps no pixel of a ``size`` (width, height) px image.

    The same verdict as :func:`rasterize`, without rasterising the whole
    image: only the mask's bounding window inside the image is drawn. An
    image mask is not checked here (compare its size with the image's).
    """
    w, h = size
    if spec.kind == "image":
        return
    if spec.kind == "rect":
        x0, y0, x1, y1 = _rect_window(spec, w, h)
        keeps = x1 > x0 and y1 > y0
    else:
        pts = _polygon_points(spec)
        x0, y0 = max(0, math.floor(pts[:, 0].min())), max(0, math.floor(pts[:, 1].min()))
        x1, y1 = min(w, math.ceil(pts[:, 0].max()) + 1), min(h, math.ceil(pts[:, 1].max()) + 1)
        keeps = x1 > x0 and y1 > y0 and bool(_fill(pts, (y1 - y0, x1 - x0), (x0, y0)).any())
    if not keeps:
        raise MaskError(f"mask keeps no pixel ({spec.kind} lies outside the {w}x{h} px image); fix the region's mask")


def rasterize(spec: MaskSpec, size: tuple[int, int], *, image: np.ndarray | None = None) -> np.ndarray:
    """Rasterise a region's mask at calibration-image resolution.

    Parameters
    ----------
    spec : the region's mask definition.
    size : (width, height) of the calibration image, px.
    image : the mask image's pixels, required when ``spec.kind == "image"``;
        it must be exactly ``size``.

    Returns
    -------
    mask : bool array (height, width); True = keep.

    Raises
    ------
    MaskError : the mask image has the wrong size, or the mask keeps no pixel
        inside the image (entirely black, or outside it).
    """
    w, h = size
    if spec.kind == "image":
        if image is None:
            raise ValueError("a mask of kind 'image' needs its pixels")
        if (image.shape[1], image.shape[0]) != (w, h):
            raise MaskError(f"mask image is {image.shape[1]}x{image.shape[0]} px, the calibration image {w}x{h} px; remake the mask at the calibration size")
        mask = mask_from_image(image)
    else:
        if spec.kind == "rect":
            mask8 = np.zeros((h, w), np.uint8)
            x0, y0, x1, y1 = _rect_window(spec, w, h)
            if x1 > x0 and y1 > y0:
                mask8[y0:y1, x0:x1] = 1
        else:
            mask8 = _fill(_polygon_points(spec), (h, w))
        mask = mask8.astype(bool)
    if not mask.any():
        what = "entirely black" if spec.kind == "image" else f"{spec.kind} lies outside the {w}x{h} px image"
        raise MaskError(f"mask keeps no pixel ({what}); fix the region's mask")
    return mask


def bounding_box(mask: np.ndarray) -> tuple[int, int, int, int]:
    """Tight bounding box (x, y, w, h) of the True pixels, px."""
    ys = np.flatnonzero(mask.any(axis=1))
    xs = np.flatnonzero(mask.any(axis=0))
    if ys.size == 0:
        raise MaskError("mask keeps no pixel")
    return int(xs[0]), int(ys[0]), int(xs[-1] - xs[0] + 1), int(ys[-1] - ys[0] + 1)


def outline(mask: np.ndarray) -> list[np.ndarray]:
    """Outer contours of the mask as float (n, 2) arrays of (x, y) px, for drawing."""
    import cv2  # heavy: only drawing needs OpenCV; imgpipe.config imports this module (check_geometry), `imgpipe plan` draws nothing

    contours, _ = cv2.findContours(mask.astype(np.uint8), cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
    return [c[:, 0, :].astype(np.float64) for c in contours]
