"""Part files as the workbench edits them: create a part, read its state, save masks, meshes and selections.

Every write is atomic (temporary file, fsync, rename) and keeps part.toml's
comments (tomlkit, :func:`imgpipe.config.edit_toml`). Every write that edits
part.toml is conditional on the version the editor last read (its ``etag``,
the SHA-256 of the file's bytes): a second tab saving over a file that changed
since it loaded it gets :class:`Stale` ("changed on disk, reload"), never a
silent overwrite. Bad input raises :class:`UIError` before anything is written.

No web framework here: the server (:mod:`imgpipe.ui.server`) maps these
exceptions to HTTP status codes, and ``imgpipe part new`` calls
:func:`new_part` directly.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import math
import threading
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Iterator, Optional

import cv2
import numpy as np
import scipy.sparse as sp
import tomlkit
import trimesh
from scipy.sparse.csgraph import breadth_first_order

from imgpipe.config import CameraSettings, ConfigError, MaskSpec, Part, edit_toml, load_part
from imgpipe.imageio import ImageError, atomic_write_bytes, image_size, read_image
from imgpipe.plan.mesh import MeshError, load_mesh
from imgpipe.workspace import Workspace

__all__ = [
    "UIError",
    "NotFound",
    "Stale",
    "MESH_EXTS",
    "SELECTION_NAME",
    "list_parts",
    "new_part",
    "part_state",
    "file_etag",
    "conditional_edit",
    "load_draft",
    "save_mask",
    "save_mask_image",
    "save_mesh",
    "part_mesh",
    "mesh_glb",
    "read_selection",
    "save_selection",
    "grow_region",
    "warm_meshes",
    "region_image_jpeg",
]

MESH_EXTS = (".stl", ".ply", ".obj")
#: The saved surface selection, beside part.toml (named in ``[part] selection``).
SELECTION_NAME = "selection.json"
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
    if isinstance(part_id, bool) or not isinstance(part_id, int) or not 1 <= part_id <= 9999:
        raise UIError(f"part id {part_id!r}: expected an integer 1..9999 (the N of calibration/part_<N>/)")
    return part_id


def _existing(ws: Workspace, part_id: int) -> Path:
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
    """Create ``calibration/part_<N>/part.toml`` with ``[part]`` and ``[camera]`` and no regions yet.

    Parameters
    ----------
    part_id : N, 1..9999.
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
    doc = tomlkit.document()
    doc.add(tomlkit.comment(f"Part {part_id}, made by imgpipe part new / the workbench. Regions follow as [[region]] tables."))
    t = tomlkit.table()
    t["id"] = part_id
    t["name"] = name.strip()
    doc["part"] = t
    c = tomlkit.table()
    c.comment("applied and read back before every capture run")
    for k in ("aperture", "shutterspeed", "iso"):
        c[k] = getattr(settings, k)
    doc["camera"] = c
    text = tomlkit.dumps(doc)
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


def _raw_doc(path: Path) -> tuple[Optional[dict[str, Any]], str]:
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
    None) and ``mask`` as written in part.toml.
    """
    path = _existing(ws, part_id)
    etag = file_etag(path)
    error = ""
    part: Optional[Part] = None
    try:
        part = load_draft(ws, part_id)
    except ConfigError as e:
        error = str(e)
    raw, raw_err = _raw_doc(path)
    error = error or raw_err
    raw = raw or {}
    head = raw.get("part", {}) if isinstance(raw.get("part"), dict) else {}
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


def _finite(v: Any, what: str) -> float:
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
        vals = [round(_finite(x, f"mask.{kind}"), 1) for x in v]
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
            vals.append([round(_finite(x, "mask.polygon"), 1) for x in p])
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
    path = _existing(ws, part_id)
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
    path = _existing(ws, part_id)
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
        name = f"region_{region_id:02d}.png"
        out = ws.masks_dir(part_id) / name
        out.parent.mkdir(parents=True, exist_ok=True)
        ok, png = cv2.imencode(".png", keep.astype(np.uint8) * 255)
        atomic_write_bytes(out, png.tobytes())
        t["mask"] = name
    return file_etag(path)


def save_mesh(ws: Workspace, part_id: int, filename: str, data: bytes, etag: Optional[str]) -> str:
    """Store an uploaded STL/PLY/OBJ (mm) as ``calibration/part_<N>/mesh.<ext>``, set ``[part] mesh``; returns the etag.

    The mesh is loaded and checked (:func:`imgpipe.plan.load_mesh`) from the
    uploaded bytes before anything is written.
    """
    path = _existing(ws, part_id)
    ext = Path(filename or "").suffix.lower()
    if ext not in MESH_EXTS:
        raise UIError(f"{filename or 'upload'}: not a mesh file; expected {', '.join(MESH_EXTS)} (mm)")
    if not data:
        raise UIError(f"{filename}: the upload is empty")
    if len(data) > MAX_UPLOAD:
        raise UIError(f"{filename}: {len(data)} bytes is more than {MAX_UPLOAD} bytes; decimate the mesh", status=413)
    target = ws.part_dir(part_id) / f"mesh{ext}"
    tmp = target.with_name(f".upload-{threading.get_ident()}{ext}")
    try:
        tmp.write_bytes(data)
        try:
            load_mesh(tmp)
        except MeshError as e:
            raise UIError(str(e).replace(str(tmp), filename)) from None
        with conditional_edit(path, etag) as doc:
            atomic_write_bytes(target, data)
            doc["part"]["mesh"] = target.name
            if "selection" in doc["part"]:
                del doc["part"]["selection"]  # face indices of another mesh
    finally:
        tmp.unlink(missing_ok=True)
    _MESHES.pop(target.resolve(), None)
    return file_etag(path)


@dataclass
class _MeshCache:
    key: tuple[int, int]
    mesh: trimesh.Trimesh
    glb: Optional[bytes] = None
    adjacency: Optional[Any] = None


_MESHES: dict[Path, _MeshCache] = {}


def _mesh_path(ws: Workspace, part_id: int) -> Path:
    path = _existing(ws, part_id)
    raw, err = _raw_doc(path)
    mesh = (raw or {}).get("part", {}).get("mesh")
    if not isinstance(mesh, str) or not mesh:
        raise NotFound(f"{path.name}: part {part_id} has no [part] mesh = \"FILE\"; upload a mesh (STL/PLY/OBJ, mm)")
    mp = (ws.part_dir(part_id) / mesh).resolve()
    if ws.part_dir(part_id).resolve() not in mp.parents:
        raise UIError(f"{path.name}: key 'part.mesh': {mesh!r} is outside calibration/part_{part_id}/; expected a file name there")
    if not mp.is_file():
        raise NotFound(f"{path.name}: key 'part.mesh': {mesh} not found in calibration/part_{part_id}/")
    return mp


def part_mesh(ws: Workspace, part_id: int) -> _MeshCache:
    """The part's mesh (mm, as :func:`imgpipe.plan.load_mesh` checks and repairs it), cached by file mtime and size.

    Face indices everywhere in the workbench (selection, picking, heat map)
    are indices into this mesh's faces.
    """
    mp = _mesh_path(ws, part_id)
    st = mp.stat()
    key = (st.st_mtime_ns, st.st_size)
    c = _MESHES.get(mp)
    if c is None or c.key != key:
        try:
            lm = load_mesh(mp)
        except MeshError as e:
            raise UIError(str(e)) from None
        c = _MeshCache(key, lm.mesh)
        _MESHES[mp] = c
    return c


def mesh_glb(ws: Workspace, part_id: int) -> bytes:
    """The part's mesh as binary glTF (trimesh's exporter), faces in mesh order, mm."""
    c = part_mesh(ws, part_id)
    if c.glb is None:
        m = trimesh.Trimesh(c.mesh.vertices, c.mesh.faces, process=False)
        c.glb = m.export(file_type="glb")
    return c.glb


def read_selection(ws: Workspace, part_id: int) -> dict[str, list[int]]:
    """The saved selection ``{"faces": [...], "exclude": [...]}`` (face indices), empty lists when none."""
    path = _existing(ws, part_id)
    raw, _ = _raw_doc(path)
    name = (raw or {}).get("part", {}).get("selection")
    if not isinstance(name, str):
        return {"faces": [], "exclude": []}
    sp = ws.part_dir(part_id) / name
    try:
        d = json.loads(sp.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise NotFound(f"{path.name}: key 'part.selection': {name} not found in calibration/part_{part_id}/") from None
    except (OSError, ValueError) as e:
        raise UIError(f"{sp}: not a selection file ({' '.join(str(e).split())}); save the selection again") from None
    n = len(part_mesh(ws, part_id).mesh.faces)
    return {k: _face_list(d.get(k, []), n, f"{sp.name}: {k}") for k in ("faces", "exclude")}


def _face_list(v: Any, n: int, what: str) -> list[int]:
    if not isinstance(v, list):
        raise UIError(f"{what}: expected a list of face indices; got {type(v).__name__}")
    for f in v:
        if isinstance(f, bool) or not isinstance(f, int) or not 0 <= f < n:
            raise UIError(f"{what}: face {f!r} is not a face index 0..{n - 1} of the part's mesh")
    return sorted(set(v))


def save_selection(ws: Workspace, part_id: int, selection: Any, etag: Optional[str]) -> str:
    """Save ``{"faces": [...], "exclude": [...]}`` as calibration/part_<N>/selection.json and name it
    in ``[part] selection``; returns part.toml's new etag.

    ``faces``: the surfaces to inspect (empty: the whole mesh); ``exclude``:
    faces never counted (table, fixture, a root in the gripper). Indices into
    the part's mesh faces.
    """
    path = _existing(ws, part_id)
    if not isinstance(selection, dict) or set(selection) - {"faces", "exclude"}:
        raise UIError('selection: expected {"faces": [...], "exclude": [...]} (face indices)')
    n = len(part_mesh(ws, part_id).mesh.faces)
    sel = {k: _face_list(selection.get(k, []), n, f"selection.{k}") for k in ("faces", "exclude")}
    with conditional_edit(path, etag) as doc:
        atomic_write_bytes(ws.part_dir(part_id) / SELECTION_NAME, (json.dumps(sel, separators=(",", ":")) + "\n").encode())
        doc["part"]["selection"] = SELECTION_NAME
    return file_etag(path)


def _adjacency(c: _MeshCache) -> Any:
    if c.adjacency is None:
        n = len(c.mesh.faces)
        a = c.mesh.face_adjacency
        m = sp.coo_matrix((np.ones(len(a), bool), (a[:, 0], a[:, 1])), shape=(n, n)).tocsr()
        c.adjacency = m + m.T
    return c.adjacency


def warm_meshes(ws: Workspace) -> None:
    """Read, check and index every part's mesh now (GLB, face adjacency), so the first page open is fast."""
    for pid in ws.parts():
        try:
            c = part_mesh(ws, pid)
            mesh_glb(ws, pid)
            _adjacency(c)
        except UIError:
            continue  # no mesh, or a bad one: the page reports it when the part is opened


def grow_region(ws: Workspace, part_id: int, face: Any, tolerance_deg: Any) -> list[int]:
    """Faces reachable from ``face`` across shared edges whose normal is within ``tolerance_deg`` of the seed's."""
    c = part_mesh(ws, part_id)
    n = len(c.mesh.faces)
    if isinstance(face, bool) or not isinstance(face, int) or not 0 <= face < n:
        raise UIError(f"face {face!r}: expected a face index 0..{n - 1}")
    tol = _finite(tolerance_deg, "tolerance_deg")
    if not 0 <= tol <= 180:
        raise UIError(f"tolerance_deg {tol}: expected 0..180 degrees")
    adj = _adjacency(c)
    normals = c.mesh.face_normals
    ok = normals @ normals[face] >= math.cos(math.radians(tol)) - 1e-9
    keep = np.flatnonzero(ok)
    sub = adj[keep][:, keep]
    start = int(np.searchsorted(keep, face))
    order = breadth_first_order(sub, start, directed=False, return_predecessors=False)
    return sorted(int(x) for x in keep[order])


def region_image_jpeg(ws: Workspace, part_id: int, region_id: int, max_width: int = 1600) -> bytes:
    """The region's calibration image as a JPEG at most ``max_width`` px wide (the page scales masks to full px)."""
    path = _existing(ws, part_id)
    raw, _ = _raw_doc(path)
    for r in (raw or {}).get("region", []):
        if isinstance(r, dict) and r.get("id") == region_id:
            cal = r.get("calibration")
            if not isinstance(cal, str):
                raise NotFound(f"region {region_id}: no calibration image yet")
            img = ws.part_dir(part_id) / cal
            try:
                w, _h = image_size(img)
                red = 1
                while red < 8 and w / (red * 2) >= max_width:
                    red *= 2
                d = read_image(img, reduction=red, allow_gray=True)
            except ImageError as e:
                raise NotFound(f"region {region_id}: {e}") from None
            ok, buf = cv2.imencode(".jpg", d.image, [cv2.IMWRITE_JPEG_QUALITY, 88])
            return buf.tobytes()
    raise NotFound(f"{path.name}: no [[region]] with id = {region_id}")
