"""Part files as the workbench edits them: create a part, read its state, save masks.

Every write is atomic (temporary file, fsync, rename) and keeps part.toml's
comments (tomlkit, :func:`imgpipe.config.edit_toml`). Every write that edits
part.toml is conditional on the version the editor last read (its ``etag``,
the SHA-256 of the file's bytes): a second tab saving over a file that changed
since it loaded it gets :class:`Stale` ("changed on disk, reload"), never a
silent overwrite. Bad input raises :class:`UIError` before anything is written.

No web framework here: the server (:mod:`imgpipe.ui.server`) maps these
exceptions to HTTP status codes, and ``imgpipe part new`` calls
:func:`new_part` directly. Meshes and surface selections: :mod:`imgpipe.ui.meshes`.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import math
import threading
from pathlib import Path
from typing import Any, Iterator, Optional

import cv2
import numpy as np
import tomlkit

from imgpipe.capture.forecast import read_forecast
from imgpipe.config import CameraSettings, ConfigError, MaskSpec, Part, edit_toml, load_cell, load_part, part_toml_header
from imgpipe.geometry.camera import CameraModel
from imgpipe.robot import kinematics
from imgpipe.imageio import ImageError, atomic_write_bytes, image_size, read_image
from imgpipe.workspace import MAX_PART_ID, Workspace, mask_name

__all__ = [
    "UIError",
    "NotFound",
    "Stale",
    "MAX_UPLOAD",
    "list_parts",
    "new_part",
    "part_state",
    "existing_part",
    "raw_doc",
    "file_etag",
    "conditional_edit",
    "load_draft",
    "save_mask",
    "save_mask_image",
    "region_image_jpeg",
    "setup_views",
]

#: Largest upload accepted (mesh or mask image), bytes.
MAX_UPLOAD = 256 << 20

# One writer at a time inside this process: the etag check and the rename are then one step.
_WRITE_LOCK = threading.Lock()


class UIError(ValueError):
    """Bad input from the page: ``status`` is the HTTP status, the message is one line."""

    status = 400

    def __init__(self, message: str, status: Optional[int] = None):
        super().__init__(" ".join(str(message).split()))
        if status is not None:
            self.status = status


class NotFound(UIError):
    status = 404


class Stale(UIError):
    """The file changed since the editor read it."""

    status = 409


def file_etag(path: Path) -> str:
    """SHA-256 (hex) of a file's bytes; ``""`` when it does not exist."""
    try:
        return hashlib.sha256(Path(path).read_bytes()).hexdigest()
    except FileNotFoundError:
        return ""


def _check_part_id(part_id: Any) -> int:
    if isinstance(part_id, bool) or not isinstance(part_id, int) or not 1 <= part_id <= MAX_PART_ID:
        raise UIError(f"part id {part_id!r}: expected an integer 1..{MAX_PART_ID} (the N of calibration/part_<N>/)")
    return part_id


def existing_part(ws: Workspace, part_id: int) -> Path:
    """The part.toml of an existing part; :class:`NotFound` naming the known parts otherwise."""
    path = ws.part_toml(_check_part_id(part_id))
    if not path.is_file():
        known = ", ".join(str(p) for p in ws.parts()) or "none"
        raise NotFound(f"part {part_id}: no {path.relative_to(ws.root)}; known parts: {known}")
    return path


def list_parts(ws: Workspace) -> list[dict[str, Any]]:
    """The workspace's parts as ``[{"id": N, "name": "..."}]``, by id.

    The name is read leniently (a part whose part.toml does not validate is
    still listed, so the page can show its error).
    """
    out = []
    for pid in ws.parts():
        name = ""
        try:
            doc = tomlkit.parse(ws.part_toml(pid).read_text(encoding="utf-8"))
            n = doc.get("part", {}).get("name", "")
            name = str(n) if isinstance(n, str) else ""
        except (OSError, UnicodeDecodeError, tomlkit.exceptions.ParseError):
            pass
        out.append({"id": pid, "name": name})
    return out


def new_part(ws: Workspace, part_id: int, name: str, camera: Optional[dict[str, Any]] = None) -> Path:
    """Create ``calibration/part_<N>/part.toml`` with ``[part]``, ``[camera]`` and the default
    ``[processing]`` and no regions yet, in the template's format (:func:`imgpipe.config.part_toml_header`).

    Parameters
    ----------
    part_id : N, 1.. :data:`imgpipe.workspace.MAX_PART_ID`.
    name : the part's name, 1..200 characters on one line.
    camera : exposure (aperture, shutterspeed, iso as the camera's own choice
        strings); defaults to the cell's fixed F/22, 1/100 s, ISO 5000.

    Returns the path written. Raises :class:`UIError` (409 when the part exists).
    """
    _check_part_id(part_id)
    if not isinstance(name, str) or not name.strip() or len(name) > 200 or "\n" in name:
        raise UIError(f"part name {name!r}: expected 1..200 characters on one line")
    cam = dict(camera or {})
    unknown = sorted(set(cam) - {"aperture", "shutterspeed", "iso"})
    if unknown:
        raise UIError(f"camera: unknown key {unknown[0]!r}; expected aperture, shutterspeed, iso")
    try:
        settings = CameraSettings(**cam)
    except ValueError as e:
        first = getattr(e, "errors", lambda: [{"loc": ("?",), "msg": str(e)}])()[0]
        raise UIError(f"camera.{first['loc'][0]}: {first['msg']}; expected a string like \"22\", \"1/100\", \"5000\"") from None
    for k in ("aperture", "shutterspeed", "iso"):
        v = getattr(settings, k)
        if not v.strip() or len(v) > 40 or "\n" in v:
            raise UIError(f"camera.{k} {v!r}: expected the camera's own choice string, e.g. \"22\"")
    path = ws.part_toml(part_id)
    if path.exists():
        raise UIError(f"{path}: part {part_id} already exists; pick another id", status=409)
    text = "\n".join(part_toml_header(part_id, name.strip(), camera=settings, comments=[
        f"Part {part_id}, made by imgpipe part new / the workbench. Regions follow as [[region]] tables."]))
    path.parent.mkdir(parents=True, exist_ok=True)
    with _WRITE_LOCK:
        if path.exists():
            raise UIError(f"{path}: part {part_id} already exists; pick another id", status=409)
        atomic_write_bytes(path, text.encode("utf-8"))
    # What we wrote must load (draft: no regions yet).
    load_draft(ws, part_id)
    return path


def load_draft(ws: Workspace, part_id: int) -> Part:
    """The part as the loader validates it, regions without images allowed. Raises ConfigError."""
    return load_part(ws.part_toml(part_id), masks_dir=ws.masks_dir(part_id), draft=True)


def raw_doc(path: Path) -> tuple[Optional[dict[str, Any]], str]:
    """part.toml as plain data without validation, and the read error ("" when none)."""
    try:
        return tomlkit.parse(path.read_text(encoding="utf-8")).unwrap(), ""
    except (OSError, UnicodeDecodeError, tomlkit.exceptions.ParseError) as e:
        return None, f"{path}: cannot read ({' '.join(str(e).split())})"


def part_state(ws: Workspace, part_id: int) -> dict[str, Any]:
    """What the page shows of a part: name, mesh, regions, the loader's error (if any) and the etag.

    ``error`` is the loader's one-line ConfigError (e.g. ``part.toml: key
    'region[2] (id 3).mask': ...``) or ``""``. Regions come from the raw file
    when it does not validate, so a half-built part can still be edited.
    Each region has ``image`` (its calibration image file name, or None:
    "no image yet"), ``has_image`` (the file exists), ``size`` ([w, h] px or
    None), ``mask`` as written in part.toml, ``setup`` (its fixture set-up N, or None) and ``forecast``:
    the last rehearsal's prediction (:func:`imgpipe.capture.forecast.read_forecast`: status, reason,
    per-run statuses and true p95 px, and ``stale`` when the part changed since), or None.
    ``forecast_problem``: one line when the rehearsal's file is there but unreadable.
    """
    path = existing_part(ws, part_id)
    etag = file_etag(path)
    error = ""
    part: Optional[Part] = None
    try:
        part = load_draft(ws, part_id)
    except ConfigError as e:
        error = str(e)
    raw, raw_err = raw_doc(path)
    error = error or raw_err
    raw = raw or {}
    head = raw.get("part", {}) if isinstance(raw.get("part"), dict) else {}
    forecast, stale, forecast_problem = read_forecast(ws, part_id)
    regions = []
    for r in raw.get("region", []) if isinstance(raw.get("region"), list) else []:
        if not isinstance(r, dict):
            continue
        cal = r.get("calibration") if isinstance(r.get("calibration"), str) else None
        img = ws.part_dir(part_id) / cal if cal else None
        size = None
        if img is not None and img.is_file():
            try:
                size = list(image_size(img))
            except ImageError:
                size = None
        regions.append(
            {
                "id": r.get("id"),
                "image": cal,
                "has_image": bool(img is not None and img.is_file()),
                "size": size,
                "mask": r.get("mask"),
                "waypoint": r.get("waypoint") is not None,
                "setup": r.get("setup") if isinstance(r.get("setup"), int) and not isinstance(r.get("setup"), bool) else None,
                "forecast": ({**forecast[r["id"]], "stale": stale} if isinstance(r.get("id"), int) and r["id"] in forecast
                             else None),
            }
        )
    mesh = head.get("mesh") if isinstance(head.get("mesh"), str) else None
    return {
        "id": part_id,
        "name": part.name if part is not None else str(head.get("name", "")),
        "mesh": mesh,
        "has_mesh": bool(mesh and (ws.part_dir(part_id) / mesh).is_file()),
        "selection": head.get("selection") if isinstance(head.get("selection"), str) else None,
        "has_pose": isinstance(head.get("pose"), dict),
        "regions": regions,
        "forecast_problem": forecast_problem,
        "error": error,
        "etag": etag,
    }


@contextlib.contextmanager
def conditional_edit(path: Path, etag: Optional[str]) -> Iterator[tomlkit.TOMLDocument]:
    """edit_toml, refused with :class:`Stale` unless the file is still the version ``etag`` names.

    An exception inside the block (bad input) leaves the file untouched.
    """
    if not etag:
        raise UIError(f"{path.name}: save needs the version you edited (If-Match: <etag>); reload the part", status=428)
    with _WRITE_LOCK, edit_toml(path) as doc:
        # tomlkit round-trips byte for byte: the text it parsed is what is on disk now.
        if hashlib.sha256(doc.as_string().encode("utf-8")).hexdigest() != etag.strip('"'):
            raise Stale(f"{path.name}: changed on disk, reload (another tab or editor saved it since you loaded it)")
        yield doc


def _region_table(doc: tomlkit.TOMLDocument, path: Path, region_id: Any) -> Any:
    if isinstance(region_id, bool) or not isinstance(region_id, int):
        raise UIError(f"region id {region_id!r}: expected an integer")
    for t in doc.get("region", []):
        if t.get("id") == region_id:
            return t
    ids = ", ".join(str(t.get("id")) for t in doc.get("region", [])) or "none"
    raise NotFound(f"{path.name}: no [[region]] with id = {region_id}; regions: {ids}")


def finite(v: Any, what: str) -> float:
    """``v`` as a float when it is a finite number (not a bool); UIError naming ``what`` otherwise."""
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
        raise UIError(f"{what}: expected a finite number; got {v!r}")
    return float(v)


def _check_mask(mask: Any, size: Optional[tuple[int, int]]) -> dict[str, Any]:
    """A drawn mask as part.toml stores it, validated; coordinates in calibration px, rounded to 0.1."""
    if not isinstance(mask, dict) or len(mask) != 1 or next(iter(mask)) not in ("rect", "circle", "polygon"):
        raise UIError(f"mask {json.dumps(mask)[:80]}: expected one of {{rect: [x, y, w, h]}}, {{circle: [cx, cy, r]}}, {{polygon: [[x, y], ...]}}")
    kind, v = next(iter(mask.items()))
    n = {"rect": 4, "circle": 3}.get(kind)
    if n is not None:
        if not isinstance(v, list) or len(v) != n:
            raise UIError(f"mask.{kind}: expected {n} numbers; got {json.dumps(v)[:80]}")
        vals = [round(finite(x, f"mask.{kind}"), 1) for x in v]
    else:
        if not isinstance(v, list) or len(v) < 3:
            got = len(v) if isinstance(v, list) else type(v).__name__
            raise UIError(f"mask.polygon: expected at least 3 [x, y] points; got {got}")
        if len(v) > 10000:
            raise UIError(f"mask.polygon: {len(v)} points is more than 10000; simplify it")
        vals = []
        for p in v:
            if not isinstance(p, list) or len(p) != 2:
                raise UIError(f"mask.polygon: each point is [x, y]; got {json.dumps(p)[:40]}")
            vals.append([round(finite(x, "mask.polygon"), 1) for x in p])
        area = 0.5 * abs(sum(a[0] * b[1] - b[0] * a[1] for a, b in zip(vals, vals[1:] + vals[:1])))
        if area < 1.0:
            raise UIError("mask.polygon: the polygon encloses no area (points on one line?); draw at least 3 corners")
    try:
        MaskSpec(kind=kind, **{kind: vals})
    except ValueError as e:
        msg = e.errors()[0]["msg"] if hasattr(e, "errors") else str(e)
        raise UIError(f"mask.{kind}: {msg.removeprefix('Value error, ')}") from None
    if size is not None:
        w, h = size
        if kind == "rect":
            x, y, rw, rh = vals
            inside = x < w and y < h and x + rw > 0 and y + rh > 0
        elif kind == "circle":
            cx, cy, r = vals
            inside = cx + r > 0 and cy + r > 0 and cx - r < w and cy - r < h
        else:
            xs, ys = [p[0] for p in vals], [p[1] for p in vals]
            inside = max(xs) > 0 and max(ys) > 0 and min(xs) < w and min(ys) < h
        if not inside:
            raise UIError(f"mask.{kind}: lies outside the {w}x{h} px calibration image")
    return {kind: vals}


def _region_size(ws: Workspace, part_id: int, table: Any) -> Optional[tuple[int, int]]:
    cal = table.get("calibration")
    if isinstance(cal, str) and (ws.part_dir(part_id) / cal).is_file():
        try:
            return image_size(ws.part_dir(part_id) / cal)
        except ImageError:
            return None
    return None


def save_mask(ws: Workspace, part_id: int, region_id: int, mask: Any, etag: Optional[str]) -> str:
    """Set region ``region_id``'s ``mask = {rect|circle|polygon = ...}`` (calibration px); returns the new etag."""
    path = existing_part(ws, part_id)
    with conditional_edit(path, etag) as doc:
        t = _region_table(doc, path, region_id)
        value = _check_mask(mask, _region_size(ws, part_id, t))
        it = tomlkit.inline_table()
        kind, v = next(iter(value.items()))
        it[kind] = v
        t["mask"] = it
    return file_etag(path)


def save_mask_image(ws: Workspace, part_id: int, region_id: int, data: bytes, etag: Optional[str]) -> str:
    """Store an uploaded mask image as ``masks/part_<N>/region_<kk>.png`` and name it in part.toml.

    Any non-black pixel keeps. The image must decode and, when the region has
    a calibration image, be exactly its size. Returns the new etag.
    """
    path = existing_part(ws, part_id)
    if not data:
        raise UIError("mask image: the upload is empty")
    if len(data) > MAX_UPLOAD:
        raise UIError(f"mask image: {len(data)} bytes is more than {MAX_UPLOAD} bytes", status=413)
    img = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_UNCHANGED)
    if img is None:
        raise UIError("mask image: not a PNG/JPEG/TIFF image; upload a black-and-white mask the calibration image's size")
    keep = np.any(img != 0, axis=2) if img.ndim == 3 else img != 0
    if not keep.any():
        raise UIError("mask image: all black (keeps nothing); white marks the pixels to keep")
    with conditional_edit(path, etag) as doc:
        t = _region_table(doc, path, region_id)
        size = _region_size(ws, part_id, t)
        if size is not None and (img.shape[1], img.shape[0]) != tuple(size):
            raise UIError(f"mask image: {img.shape[1]}x{img.shape[0]} px, but the calibration image is {size[0]}x{size[1]} px")
        name = mask_name(region_id)
        out = ws.masks_dir(part_id) / name
        out.parent.mkdir(parents=True, exist_ok=True)
        ok, png = cv2.imencode(".png", keep.astype(np.uint8) * 255)
        atomic_write_bytes(out, png.tobytes())
        t["mask"] = name
    return file_etag(path)


def _region_file_image(ws: Workspace, part_id: int, region_id: int, key: str, max_width: int) -> np.ndarray:
    """The image a region's ``key`` names (``calibration``: beside part.toml; ``mask``: in
    masks/part_<N>/), decoded at most ``max_width`` px wide (a power-of-two reduction)."""
    path = existing_part(ws, part_id)
    raw, _ = raw_doc(path)
    for r in (raw or {}).get("region", []):
        if isinstance(r, dict) and r.get("id") == region_id:
            name = r.get(key)
            if not isinstance(name, str):
                raise NotFound(f"region {region_id}: " + ("no calibration image yet" if key == "calibration"
                                                          else "its mask is not an image"))
            img = (ws.part_dir(part_id) if key == "calibration" else ws.masks_dir(part_id)) / name
            try:
                w, _h = image_size(img)
                red = 1
                while red < 8 and w / (red * 2) >= max_width:
                    red *= 2
                return read_image(img, reduction=red, allow_gray=True).image
            except ImageError as e:
                raise NotFound(f"region {region_id}: {e}") from None
    raise NotFound(f"{path.name}: no [[region]] with id = {region_id}")


def region_mask_png(ws: Workspace, part_id: int, region_id: int, max_width: int = 1600) -> bytes:
    """The region's image mask (``mask = "<file>.png"``, in masks/part_<N>/) as a PNG at most
    ``max_width`` px wide, 255 where it keeps the surface: what the Mask tab draws over the image."""
    m = _region_file_image(ws, part_id, region_id, "mask", max_width)
    ok, buf = cv2.imencode(".png", np.where(m[..., 0] > 127, 255, 0).astype(np.uint8))
    return buf.tobytes()


def region_image_jpeg(ws: Workspace, part_id: int, region_id: int, max_width: int = 1600) -> bytes:
    """The region's calibration image as a JPEG at most ``max_width`` px wide (the page scales masks to full px)."""
    img = _region_file_image(ws, part_id, region_id, "calibration", max_width)
    ok, buf = cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, 88])
    return buf.tobytes()


def _pose_mm(position_mm, rotvec_rad) -> np.ndarray:
    T = kinematics.pose_to_matrix([*(float(v) / 1000.0 for v in position_mm), *(float(v) for v in rotvec_rad)])
    T[:3, 3] *= 1000.0
    return T


def setup_views(ws: Workspace, part_id: int) -> dict[str, Any]:
    """The part's regions as camera views in the mesh frame, grouped by fixture set-up (``setup = N``
    in part.toml; the workbench's 3D view draws each set-up in its colour).

    Returns ``{"setups": [{"setup": N or None, "name", "regions": [{"id", "position", "direction", "aim"}]}],
    "note"}``: ``position`` the camera centre (mm, part frame), ``direction`` its optical axis (unit),
    ``aim`` the point in focus on it (mm, the camera model's focus distance);
    set-ups in [[part.setup]] order, then the regions shot at the part's one pose (``setup`` None).
    Regions without a TCP pose, or whose part pose is unknown, are left out (``note`` says so); a
    part_in_gripper cell or a part.toml that does not validate gives no views and a note.
    """
    existing_part(ws, part_id)
    try:
        part = load_draft(ws, part_id)
        cell = load_cell(ws.cell_toml) if ws.cell_toml.is_file() else None
    except ConfigError as e:
        return {"setups": [], "note": f"set-ups not shown: {e}"}
    if cell is not None and cell.mount == "part_in_gripper":
        return {"setups": [], "note": "set-ups not shown: the part is held in the gripper (one grip, no set-up)"}
    fallback = cell.part_pose if cell is not None else None
    groups: dict[Optional[int], list[dict[str, Any]]] = {}
    left_out = []
    for r in part.regions:
        pose = part.pose_for(r.id) or fallback
        if r.tcp_pose is None or pose is None:
            left_out.append(r.id)
            continue
        tcp = kinematics.pose_to_matrix(r.tcp_pose)
        tcp[:3, 3] *= 1000.0
        # camera_on_arm: the camera's optical frame is the TCP (z forward); the mesh frame is the part frame.
        T = np.linalg.inv(_pose_mm(pose.position_mm, pose.rotvec_rad)) @ tcp
        key = r.setup if r.setup is not None and r.setup <= len(part.setup) else None
        groups.setdefault(key, []).append({"id": r.id, "position": [round(float(v), 3) for v in T[:3, 3]],
                                           "direction": [round(float(v), 6) for v in T[:3, 2]],
                                           "aim": [round(float(v), 3) for v in T[:3, 3] + CameraModel().focus_mm * T[:3, 2]]})
    order = sorted(k for k in groups if k is not None) + ([None] if None in groups else [])
    out = [{"setup": k, "name": f"set-up {k}" if k is not None else "the part's pose", "regions": groups[k]} for k in order]
    note = f"regions {', '.join(map(str, left_out))} not shown: no TCP pose or no part pose" if left_out else ""
    return {"setups": out, "note": note}
