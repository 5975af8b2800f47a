"""Ground truth beside every simulated image: ``IMG.truth.json`` next to ``IMG.jpg``.

This is a contract that other tools read (registration error, dataset export). Version 1:

.. code-block:: json

    {
      "version": 1,
      "image": "region_03.jpg",
      "size": [6240, 4160],
      "K": [[fx, 0, cx], [0, fy, cy], [0, 0, 1]],
      "T_camera_part": [[r11, r12, r13, tx], [..], [..], [0, 0, 0, 1]],
      "defects": [
        {"id": 1, "kind": "scratch", "centre_mm": [x, y, z], "normal": [nx, ny, nz],
         "axis": [ax, ay, az], "size_mm": [length, width], "depth_mm": 0.03,
         "centre_px": [u, v], "depth_along_axis_mm": 301.2, "visible_px": 812}
      ],
      "mesh": "vane.stl",
      "pose": {"mount": "camera_on_arm", "actual_tcp": [...], "nominal_tcp": [...]}
    }

- ``size``: [w, h] px of the image.
- ``K``: 3x3 pinhole intrinsics, px, at ``size`` (full resolution), OpenCV pixel centres at
  integers. No lens distortion.
- ``T_camera_part``: 4x4 row-major, mm. Maps part-frame points (the mesh's frame, mm) into
  the OpenCV camera frame: x right, y down, z along the optical axis. So
  ``cv2.projectPoints(P_part, rvec(R), t, K, None)`` with ``R = T[:3, :3]``, ``t = T[:3, 3]``
  reprojects the mesh onto the image.
- ``defects``: the part's defects that can show in this view (in front of the camera, facing
  it, projecting near the image). ``centre_px`` is where the centre projects; ``visible_px``
  counts the pixels of the defect in the rendered label mask (0: hidden, e.g. occluded).
  ``size_mm``: (length, width) of a scratch, (diameter, diameter) of a pit or dent.
- ``visit`` (a capture's shot): the run, attempt and the physical part's draws
  (:class:`imgpipe.camera.sim.Variation`); ``visit.form`` = ``{"seed": int, "tolerance_mm": float}``
  is the part's own form (:class:`imgpipe.sim.Form`): its surface is the design's moved by
  :func:`imgpipe.sim.form_offset` (:func:`truth_form` reads it; absent: the design's form).
- Extra keys (``mesh``, ``pose``, ...) are informative; readers ignore keys they do not know.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any, Mapping, Optional, Sequence

import numpy as np

from imgpipe.imageio import atomic_write_bytes
from imgpipe.sim._scene import Defect, Form, project

__all__ = ["TRUTH_VERSION", "truth_path", "make_truth", "write_truth", "read_truth", "truth_defects", "truth_form"]

TRUTH_VERSION = 1


def truth_path(image_path: Path | str) -> Path:
    """``dir/IMG.jpg`` -> ``dir/IMG.truth.json``."""
    p = Path(image_path)
    return p.with_name(p.stem + ".truth.json")


def make_truth(
    K: np.ndarray,
    T_camera_part: np.ndarray,
    size: tuple[int, int],
    defects: Sequence[Defect] = (),
    *,
    labels: Optional[np.ndarray] = None,
    extra: Optional[Mapping[str, Any]] = None,
) -> dict:
    """The truth record of one image (see the module docstring for the schema).

    ``labels`` (the render's (h, w) defect label mask) fills each defect's ``visible_px``.
    """
    K = np.asarray(K, float)
    T = np.asarray(T_camera_part, float)
    counts = None
    if labels is not None and defects:
        lab = np.asarray(labels)
        # Count only the defect pixels: a bincount over 26 Mpx of mostly zeros costs ~1 s here.
        counts = np.bincount(lab[lab > 0].ravel(), minlength=max(d.id for d in defects) + 1)
    out = []
    if defects:
        uv, z = project(np.array([d.centre_mm for d in defects]), K, T)
        for d, (u, v), zz in zip(defects, uv, z):
            rec = {
                "id": d.id, "kind": d.kind, "centre_mm": list(d.centre_mm), "normal": list(d.normal),
                "axis": list(d.axis), "size_mm": list(d.size_mm), "depth_mm": d.depth_mm,
                "centre_px": [float(u), float(v)], "depth_along_axis_mm": float(zz),
            }
            if counts is not None:
                rec["visible_px"] = int(counts[d.id]) if d.id < len(counts) else 0
            out.append(rec)
    truth = {
        "version": TRUTH_VERSION,
        "size": [int(size[0]), int(size[1])],
        "K": K.tolist(),
        "T_camera_part": T.tolist(),
        "defects": out,
    }
    if extra:
        truth.update({k: v for k, v in extra.items() if k not in truth})
    return truth


def write_truth(image_path: Path | str, truth: Mapping[str, Any]) -> Path:
    """Write ``truth`` atomically as ``IMG.truth.json`` beside ``image_path``; returns its path."""
    p = truth_path(image_path)
    rec = dict(truth)
    rec.setdefault("image", Path(image_path).name)
    atomic_write_bytes(p, (json.dumps(rec, indent=1) + "\n").encode("utf-8"))
    return p


def read_truth(path: Path | str) -> dict:
    """Read and check a truth file (``IMG.truth.json``, or the image beside it).

    Returns the record with ``K`` (3, 3) and ``T_camera_part`` (4, 4) as float arrays.

    Raises
    ------
    ValueError : one line naming the file and what is wrong.
    """
    p = Path(path)
    if not p.name.endswith(".truth.json"):
        p = truth_path(p)
    try:
        rec = json.loads(p.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise ValueError(f"{p}: truth file not found; only simulated images have one") from None
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as e:
        raise ValueError(f"{p}: not a readable truth file ({type(e).__name__}); re-render the image") from None
    if not isinstance(rec, dict) or rec.get("version") != TRUTH_VERSION:
        raise ValueError(f"{p}: expected a truth record with version {TRUTH_VERSION}")
    try:
        K = np.asarray(rec["K"], float)
        T = np.asarray(rec["T_camera_part"], float)
        w, h = rec["size"]
    except (KeyError, TypeError, ValueError):
        raise ValueError(f"{p}: key 'K', 'T_camera_part' or 'size' missing or malformed") from None
    if K.shape != (3, 3) or T.shape != (4, 4) or not (np.isfinite(K).all() and np.isfinite(T).all()):
        raise ValueError(f"{p}: key 'K' / 'T_camera_part': expected a finite 3x3 / 4x4")
    if not (isinstance(w, int) and isinstance(h, int) and w > 0 and h > 0):
        raise ValueError(f"{p}: key 'size': expected [w, h] px > 0")
    if not math.isclose(float(np.linalg.det(T[:3, :3])), 1.0, abs_tol=1e-6):
        raise ValueError(f"{p}: key 'T_camera_part': the rotation part is not a rotation")
    rec["K"], rec["T_camera_part"] = K, T
    return rec


def truth_defects(truth: Mapping[str, Any]) -> tuple[Defect, ...]:
    """The :class:`Defect` records of a truth (as :func:`read_truth` returns it), to re-render the
    image's defect label mask: ``render_geometry(surface, truth["K"], truth["T_camera_part"],
    truth["size"], defects=truth_defects(truth)).labels``."""
    return tuple(
        Defect(id=int(d["id"]), kind=str(d["kind"]), centre_mm=tuple(map(float, d["centre_mm"])),
               normal=tuple(map(float, d["normal"])), axis=tuple(map(float, d["axis"])),
               size_mm=tuple(map(float, d["size_mm"])), depth_mm=float(d["depth_mm"]))
        for d in truth.get("defects", [])
    )


def truth_form(truth: Mapping[str, Any]) -> Optional[Form]:
    """The imaged part's own form (``visit.form``), or None: the design's (no visit, or no form).

    Raises
    ------
    ValueError : ``visit.form`` is there but not ``{"seed": int, "tolerance_mm": 0..1}``.
    """
    visit = truth.get("visit")
    form = visit.get("form") if isinstance(visit, Mapping) else None
    if form is None:
        return None
    try:
        seed, tol = form["seed"], float(form["tolerance_mm"])
        if not isinstance(seed, int) or isinstance(seed, bool):
            raise TypeError
        return Form(seed=seed, tolerance_mm=tol)
    except (KeyError, TypeError, ValueError):
        raise ValueError("truth key 'visit.form': expected {\"seed\": int, \"tolerance_mm\": 0..1 mm}; "
                         "re-render the image") from None
