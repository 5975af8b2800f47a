"""``imgpipe masks preview``: each calibration image with its region's mask outlined, to check masks by eye.

Writes ``<out>/region_<kk>.jpg`` (default ``masks/part_<N>/preview/``): the
calibration image at reduced size, outside the mask dimmed, the mask's
outline drawn in green and its bounding box in yellow. A region whose mask
cannot be used (wrong size, empty, missing file) is reported and drawn in red
where possible; the batch goes on.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Optional

import cv2
import numpy as np

from imgpipe.core.masks import MaskError, bounding_box, rasterize
from imgpipe.imageio import ImageError, atomic_write_bytes, image_size, read_image
from imgpipe.workspace import Workspace, region_stem
from imgpipe.config import load_workspace_part

__all__ = ["PreviewRow", "overlay", "preview_masks"]

#: BGR colours.
OUTLINE = (0, 255, 0)
BBOX = (0, 220, 255)


@dataclass
class PreviewRow:
    region: int
    kind: str
    output: Optional[Path] = None
    #: Fraction of the calibration image the mask keeps.
    coverage: Optional[float] = None
    bbox: Optional[tuple[int, int, int, int]] = None
    problem: Optional[str] = None


def overlay(image: np.ndarray, mask: np.ndarray, *, dim: float = 0.45, thickness: int = 2) -> np.ndarray:
    """The image with everything outside ``mask`` dimmed and the mask's outline drawn.

    Parameters
    ----------
    image : (h, w, 3) uint8 BGR.
    mask : (h, w) bool, same size.
    dim : brightness factor outside the mask.
    thickness : outline width, px.

    Returns
    -------
    (h, w, 3) uint8 BGR, a new array.
    """
    if mask.shape != image.shape[:2]:
        raise ValueError(f"mask is {mask.shape[1]}x{mask.shape[0]} px, image {image.shape[1]}x{image.shape[0]} px")
    out = image.copy()
    out[~mask] = (out[~mask].astype(np.float32) * dim).astype(np.uint8)
    contours, _ = cv2.findContours(mask.astype(np.uint8), cv2.RETR_LIST, cv2.CHAIN_APPROX_SIMPLE)
    cv2.drawContours(out, contours, -1, OUTLINE, thickness, lineType=cv2.LINE_8)
    return out


def _reduction_for(width: int, max_width: int) -> int:
    for r in (1, 2, 4, 8):
        if width / r <= max_width:
            return r
    return 8


def preview_masks(
    ws: Workspace, part_id: int, *, out: Optional[Path] = None, max_width: int = 1600, quality: int = 85
) -> list[PreviewRow]:
    """Write one preview per region; return a row per region (with ``problem`` set where a mask is unusable)."""
    part = load_workspace_part(ws, part_id)
    out_dir = Path(out) if out is not None else ws.masks_dir(part_id) / "preview"
    rows = []
    for r in part.regions:
        row = PreviewRow(r.id, r.mask.kind if r.mask is not None else "none")
        rows.append(row)
        if not r.ready:
            row.problem = part.not_ready(r.id)
            continue
        try:
            size = image_size(r.calibration)
            red = _reduction_for(size[0], max_width)
            img = read_image(r.calibration, reduction=red).image
            mimg = read_image(r.mask.path, allow_gray=True).image if r.mask.kind == "image" else None
            mask = rasterize(r.mask, size, image=mimg)
        except ImageError as e:
            row.problem = str(e) if Path(r.calibration).is_file() else (
                f"{r.calibration}: calibration image not found; run 'imgpipe calibrate --part {part_id}'")
            continue
        except MaskError as e:
            row.problem = f"region {r.id}: {e}"
            continue
        row.coverage = float(mask.mean())
        row.bbox = bounding_box(mask)
        small = cv2.resize(mask.astype(np.uint8), (img.shape[1], img.shape[0]), interpolation=cv2.INTER_NEAREST) > 0
        vis = overlay(img, small)
        x, y, w, h = (round(v / red) for v in row.bbox)
        cv2.rectangle(vis, (x, y), (x + w - 1, y + h - 1), BBOX, 1)
        label = f"part {part_id} region {r.id}  mask {r.mask.kind}  keeps {100 * row.coverage:.1f}%"
        cv2.putText(vis, label, (12, 32), cv2.FONT_HERSHEY_SIMPLEX, 0.8, (0, 0, 0), 4, cv2.LINE_AA)
        cv2.putText(vis, label, (12, 32), cv2.FONT_HERSHEY_SIMPLEX, 0.8, (255, 255, 255), 1, cv2.LINE_AA)
        ok, buf = cv2.imencode(".jpg", vis, [cv2.IMWRITE_JPEG_QUALITY, quality])
        row.output = out_dir / (region_stem(r.id) + ".jpg")
        atomic_write_bytes(row.output, buf.tobytes())
    return rows
