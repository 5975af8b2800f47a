"""Part meshes and surface selections for the workbench: upload, GLB, selection files, region growing.

Face indices everywhere in the workbench (selection, picking, heat map) are
indices into the faces of the mesh as :func:`imgpipe.plan.load_mesh` checks
and repairs it; :func:`part_mesh` caches that mesh per file.
"""

from __future__ import annotations

import json
import math
import threading
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Optional

import numpy as np
import scipy.sparse as sp
import trimesh
from scipy.sparse.csgraph import breadth_first_order

from imgpipe.imageio import atomic_write_bytes
from imgpipe.plan import surface
from imgpipe.plan.mesh import MeshError, load_mesh
from imgpipe.plan.surface import SelectionError
from imgpipe.ui.parts import MAX_UPLOAD, NotFound, UIError, conditional_edit, existing_part, file_etag, finite, raw_doc
from imgpipe.workspace import SELECTION_NAME, Workspace, mesh_name

__all__ = [
    "MESH_EXTS",

    "save_mesh",
    "part_mesh",
    "mesh_glb",
    "read_selection",
    "save_selection",
    "grow_region",
    "warm_meshes",
]

MESH_EXTS = (".stl", ".ply", ".obj")
#: The saved surface selection, beside part.toml (named in ``[part] select``).


def save_mesh(ws: Workspace, part_id: int, filename: str, data: bytes, etag: Optional[str]) -> str:
    """Store an uploaded STL/PLY/OBJ (mm) as ``calibration/part_<N>/mesh.<ext>``, set ``[part] mesh``; returns the etag.

    The mesh is loaded and checked (:func:`imgpipe.plan.load_mesh`) from the
    uploaded bytes before anything is written.
    """
    path = existing_part(ws, part_id)
    ext = Path(filename or "").suffix.lower()
    if ext not in MESH_EXTS:
        raise UIError(f"{filename or 'upload'}: not a mesh file; expected {', '.join(MESH_EXTS)} (mm)")
    if not data:
        raise UIError(f"{filename}: the upload is empty")
    if len(data) > MAX_UPLOAD:
        raise UIError(f"{filename}: {len(data)} bytes is more than {MAX_UPLOAD} bytes; decimate the mesh", status=413)
    target = ws.part_dir(part_id) / mesh_name(ext)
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
            if "select" in doc["part"]:
                del doc["part"]["select"]  # face indices of another mesh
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
    path = existing_part(ws, part_id)
    raw, err = raw_doc(path)
    mesh = (raw or {}).get("part", {}).get("mesh")
    if not isinstance(mesh, str) or not mesh:
        raise NotFound(f"{path.name}: part {part_id} has no [part] mesh = \"FILE\"; upload a mesh (STL/PLY/OBJ, mm)")
    mp = (ws.part_dir(part_id) / mesh).resolve()
    if ws.part_dir(part_id).resolve() not in mp.parents:
        raise UIError(f"{path.name}: key 'part.mesh': {mesh!r} is outside {ws.part_dir(part_id)}/; expected a file name there")
    if not mp.is_file():
        raise NotFound(f"{path.name}: key 'part.mesh': {mesh} not found in {ws.part_dir(part_id)}/")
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
    path = existing_part(ws, part_id)
    raw, _ = raw_doc(path)
    name = (raw or {}).get("part", {}).get("select")
    if not isinstance(name, str):
        return {"faces": [], "exclude": []}
    sp = ws.part_dir(part_id) / name
    if not sp.exists():
        raise NotFound(f"{path.name}: key 'part.select': {name} not found in {ws.part_dir(part_id)}/")
    n = len(part_mesh(ws, part_id).mesh.faces)
    try:
        # The planner's reader: a regular file of a size the mesh's selection can have, checked face indices.
        faces, exclude = surface.read_selection(sp, n)
    except SelectionError as e:
        raise UIError(f"{' '.join(str(e).split())}; save the selection again") from None
    return {"faces": [] if faces is None else faces.tolist(), "exclude": [] if exclude is None else exclude.tolist()}


def _face_list(v: Any, n: int, what: str) -> list[int]:
    if not isinstance(v, list):
        raise UIError(f"{what}: expected a list of face indices; got {type(v).__name__}")
    for f in v:
        if isinstance(f, bool) or not isinstance(f, int) or not 0 <= f < n:
            raise UIError(f"{what}: face {f!r} is not a face index 0..{n - 1} of the part's mesh")
    return sorted(set(v))


def save_selection(ws: Workspace, part_id: int, selection: Any, etag: Optional[str]) -> str:
    """Save ``{"faces": [...], "exclude": [...]}`` as calibration/part_<N>/selection.json and name it
    in ``[part] select``; returns part.toml's new etag.

    ``faces``: the surfaces to inspect (empty: the whole mesh); ``exclude``:
    faces never counted (table, fixture, a root in the gripper). Indices into
    the part's mesh faces.
    """
    path = existing_part(ws, part_id)
    if not isinstance(selection, dict) or set(selection) - {"faces", "exclude"}:
        raise UIError('selection: expected {"faces": [...], "exclude": [...]} (face indices)')
    n = len(part_mesh(ws, part_id).mesh.faces)
    sel = {k: _face_list(selection.get(k, []), n, f"selection.{k}") for k in ("faces", "exclude")}
    with conditional_edit(path, etag) as doc:
        atomic_write_bytes(ws.part_dir(part_id) / SELECTION_NAME, (json.dumps(sel, separators=(",", ":")) + "\n").encode())
        doc["part"]["select"] = SELECTION_NAME
    return file_etag(path)


def _adjacency(c: _MeshCache) -> Any:
    if c.adjacency is None:
        n = len(c.mesh.faces)
        a = c.mesh.face_adjacency
        m = sp.coo_matrix((np.ones(len(a), bool), (a[:, 0], a[:, 1])), shape=(n, n)).tocsr()
        c.adjacency = m + m.T
    return c.adjacency


def warm_meshes(ws: Workspace) -> None:
    """Read, check and index every part's mesh now (GLB, face adjacency, the ray engine that puts
    footprints on the surface), so the first page open and the first plan are fast."""
    for pid in ws.parts():
        try:
            c = part_mesh(ws, pid)
            mesh_glb(ws, pid)
            _adjacency(c)
            # One ray as planjob.footprint_rims casts them: builds (and keeps) the BVH and the triangle caches.
            c.mesh.ray.intersects_id(np.zeros((1, 3)), np.array([[0.0, 0.0, 1.0]]), multiple_hits=False, return_locations=True)
        except UIError:
            continue  # no mesh, or a bad one: the page reports it when the part is opened


def grow_region(ws: Workspace, part_id: int, face: Any, tolerance_deg: Any) -> list[int]:
    """Faces reachable from ``face`` across shared edges whose normal is within ``tolerance_deg`` of the seed's."""
    c = part_mesh(ws, part_id)
    n = len(c.mesh.faces)
    if isinstance(face, bool) or not isinstance(face, int) or not 0 <= face < n:
        raise UIError(f"face {face!r}: expected a face index 0..{n - 1}")
    tol = finite(tolerance_deg, "tolerance_deg")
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
