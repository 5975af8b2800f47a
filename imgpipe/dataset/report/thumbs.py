"""The report's pictures of one shot: the input thumbnail with its registered mask outline, and the output thumbnail.

Drawn by the worker that processed the shot, from the image it has already
decoded (:func:`imgpipe.dataset.shot.process_shot`), and written
atomically beside the outputs, so the report does not decode a shot again.
The report falls back to decoding the shot where a thumbnail is missing (a
run processed by an older version), but only for a shot whose output was
written, and only the very bytes that were processed (its SHA-256): a refused
shot (of any size, up to the decoder's 100 Mpx cap) is never decoded again,
and gets :func:`placeholder_thumbnail` instead.

Files: :func:`imgpipe.workspace.thumb_paths`.
The name carries the shot's hash and status, so a thumbnail never describes
another version of the shot or another verdict (the outline's colour).
"""

from __future__ import annotations

from typing import Optional, Sequence

import cv2
import numpy as np

from imgpipe.workspace import THUMBS_DIR, thumb_paths  # the layout's one home; re-exported for the report

__all__ = [
    "THUMBS_DIR",
    "SHEET_PX",
    "defect_thumbnail",
    "INPUT_PX",
    "thumb_paths",
    "input_thumbnail",
    "output_thumbnail",
    "placeholder_thumbnail",
    "mask_outline_in_shot",
    "densify",
    "contours_of_mask",
]

#: Width of an output thumbnail on the contact sheet, px.
SHEET_PX = 220
#: Width of an input thumbnail in the shots table, px.
INPUT_PX = 360
_OUTLINE_BGR = {"ok": (60, 220, 60), "flagged": (0, 160, 255), "quarantined": (40, 40, 230)}


def _jpeg(img: np.ndarray, quality: int = 85) -> bytes:
    ok, buf = cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, quality])
    if not ok:
        raise ValueError("JPEG encoding failed")
    return buf.tobytes()


def _fit(img: np.ndarray, width: int) -> np.ndarray:
    f = width / img.shape[1]
    if f >= 1:
        return img
    return cv2.resize(img, (width, max(1, round(img.shape[0] * f))), interpolation=cv2.INTER_AREA)


def mask_outline_in_shot(contours: Sequence[np.ndarray], H: np.ndarray) -> list[np.ndarray]:
    """Map mask contours from calibration px into shot px (full res) with ``inv(H)``.

    Parameters
    ----------
    contours : (n, 2) arrays of (x, y), calibration px.
    H : 3x3, shot px -> calibration px (the manifest's matrix).

    Returns
    -------
    list of (n, 2) arrays, shot px.
    """
    Hi = np.linalg.inv(np.asarray(H, np.float64))
    out = []
    for c in contours:
        p = np.c_[c, np.ones(len(c))] @ Hi.T
        out.append(p[:, :2] / p[:, 2:3])
    return out


def densify(c: np.ndarray, step: float = 8.0) -> np.ndarray:
    """Points every ``step`` px along a closed polygon ((n, 2), px), so that a homography bends its edges right."""
    c = np.asarray(c, np.float64)
    pts = [c[0]]
    for a, b in zip(c, np.roll(c, -1, axis=0)):
        n = max(1, int(np.ceil(np.linalg.norm(b - a) / step)))
        pts += [a + (b - a) * t for t in np.linspace(0, 1, n + 1)[1:]]
    return np.asarray(pts)


def contours_of_mask(mask: np.ndarray) -> list[np.ndarray]:
    """Outer contours and holes (a bore in the part) of a boolean mask, densified, (n, 2) arrays in mask px."""
    contours, _ = cv2.findContours(mask.astype(np.uint8), cv2.RETR_CCOMP, cv2.CHAIN_APPROX_SIMPLE)
    return [densify(c[:, 0, :]) for c in contours if len(c) >= 2]


def input_thumbnail(
    image: np.ndarray, full_size: tuple[int, int], *, contours: Optional[Sequence[np.ndarray]], H: Optional[np.ndarray],
    status: str,
) -> tuple[bytes, str]:
    """The input thumbnail (JPEG, :data:`INPUT_PX` wide) with the mask outline drawn in the status colour.

    Parameters
    ----------
    image : the shot as decoded, at any reduction (BGR or gray).
    full_size : (width, height) of the shot at full resolution, px.
    contours : the region's mask contours, calibration px (None: unknown).
    H : 3x3 shot px -> calibration px of an accepted fit, or None.

    Returns
    -------
    (JPEG bytes, note): the note says why no outline was drawn ("" when it was).
    """
    img = _fit(image, INPUT_PX)
    if img.ndim == 2:
        img = cv2.cvtColor(img, cv2.COLOR_GRAY2BGR)
    s = img.shape[1] / full_size[0]  # full-res shot px -> thumbnail px (pixel centres at integers)
    if H is None:
        return _jpeg(img), "no registration: mask outline not drawn"
    if contours is None:
        return _jpeg(img), "part definition not found: mask outline not drawn"
    try:
        shot_pts = mask_outline_in_shot(contours, H)
    except np.linalg.LinAlgError:
        return _jpeg(img), "singular matrix: mask outline not drawn"
    lines = [np.round(((p + 0.5) * s - 0.5) * 16).astype(np.int32).reshape(-1, 1, 2) for p in shot_pts]
    img = img.copy()
    cv2.polylines(img, lines, True, _OUTLINE_BGR.get(status, (255, 255, 255)), 2, cv2.LINE_AA, shift=4)
    return _jpeg(img), ""


def output_thumbnail(output: np.ndarray) -> bytes:
    """The contact-sheet thumbnail (JPEG, :data:`SHEET_PX` wide) of a 500x500 output."""
    return _jpeg(_fit(output, SHEET_PX))


#: Grey level of an anomaly map at the threshold (imgpipe.inspect's scale: 64 x score).
_ANOMALY_AT_THRESHOLD = 64
_DEFECT_BGR = (40, 40, 230)


def defect_thumbnail(output: np.ndarray, anomaly: np.ndarray) -> bytes:
    """The contact-sheet thumbnail of an output with its defects (JPEG, :data:`SHEET_PX` wide).

    ``anomaly`` is the output's anomaly map (8-bit, the output's size, grey = 64 x score): the
    pixels over the threshold are tinted red in proportion to their score and each blob is
    outlined in red, so a defect reads at a glance on the 220 px card.
    """
    if anomaly.shape[:2] != output.shape[:2]:
        raise ValueError(f"anomaly map {anomaly.shape[1]}x{anomaly.shape[0]} px is not the output's "
                         f"{output.shape[1]}x{output.shape[0]} px")
    img = output if output.ndim == 3 else cv2.cvtColor(output, cv2.COLOR_GRAY2BGR)
    a = anomaly if anomaly.ndim == 2 else anomaly[..., 0]
    over = a >= _ANOMALY_AT_THRESHOLD
    alpha = np.where(over, np.clip(a.astype(np.float32) / (4 * _ANOMALY_AT_THRESHOLD), 0.35, 0.8), 0.0)[..., None]
    tinted = (img.astype(np.float32) * (1 - alpha) + np.array(_DEFECT_BGR, np.float32) * alpha).astype(np.uint8)
    small = _fit(tinted, SHEET_PX)
    scale = small.shape[1] / img.shape[1]
    contours, _ = cv2.findContours(over.astype(np.uint8), cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
    for c in contours:
        x, y, w, h = cv2.boundingRect(c)
        # a box 2 px outside the blob on the card: an 11 px defect is 5 px there
        p0 = (int(x * scale) - 2, int(y * scale) - 2)
        p1 = (int((x + w) * scale) + 2, int((y + h) * scale) + 2)
        cv2.rectangle(small, p0, p1, _DEFECT_BGR, 1, cv2.LINE_AA)
    return _jpeg(small)


def placeholder_thumbnail(text: str = "not decoded") -> bytes:
    """The stand-in for a shot the report does not decode (JPEG, :data:`INPUT_PX` x 3/8 of it, px): grey, crossed, ``text``."""
    w, h = INPUT_PX, INPUT_PX * 3 // 8
    img = np.full((h, w, 3), 64, np.uint8)
    cv2.rectangle(img, (0, 0), (w - 1, h - 1), (110, 110, 110), 2)
    cv2.line(img, (0, 0), (w - 1, h - 1), (90, 90, 90), 1, cv2.LINE_AA)
    cv2.line(img, (0, h - 1), (w - 1, 0), (90, 90, 90), 1, cv2.LINE_AA)
    (tw, th), _ = cv2.getTextSize(text, cv2.FONT_HERSHEY_SIMPLEX, 0.6, 1)
    cv2.putText(img, text, ((w - tw) // 2, (h + th) // 2), cv2.FONT_HERSHEY_SIMPLEX, 0.6, (220, 220, 220), 1, cv2.LINE_AA)
    return _jpeg(img)
