"""Load, validate and repair a part's CAD mesh (STL, PLY, OBJ), in mm.

Every problem is a :class:`MeshError` with one line naming the file, what
is wrong and what to do. Safe repairs (dropping zero-area and duplicate
faces, merging vertices, fixing winding, filling small planar holes) are
applied and reported in the returned notes; a hole that cannot be filled
safely is refused (a part is a closed solid).
"""

from __future__ import annotations

import os
import stat
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import scipy.sparse as sp
import trimesh
from scipy.sparse.csgraph import connected_components

from imgpipe.errors import ImgpipeError
from imgpipe.geometry.units import UNITS

__all__ = ["MeshError", "LoadedMesh", "load_mesh", "check_mesh", "UNITS", "plausible_size"]

#: Largest extent a part may have, mm: smaller suggests metres, larger micrometres.
SIZE_RANGE_MM = (5.0, 5000.0)

#: Largest coordinate a vertex may have, mm (10 km): beyond it a vertex is a broken export, not a part.
MAX_COORDINATE_MM = 1e7

#: Loading a mesh costs roughly this many bytes of RAM per byte of binary STL.
_RAM_PER_FILE_BYTE = 12


class MeshError(ImgpipeError, ValueError):
    """A mesh cannot be used; the message is one line."""

    code = "bad_mesh"


@dataclass
class LoadedMesh:
    mesh: trimesh.Trimesh
    source: str
    notes: list[str] = field(default_factory=list)


def _available_ram() -> int | None:
    try:
        with open("/proc/meminfo") as f:
            for line in f:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except OSError:
        pass
    return None


def _signed_volume(mesh: trimesh.Trimesh) -> float:
    """Signed volume, mm^3 (negative: normals point inward); cheaper than mass properties."""
    t = mesh.triangles
    return float(np.einsum("ij,ij->i", t[:, 0], np.cross(t[:, 1], t[:, 2])).sum() / 6.0)


def plausible_size(extent_mm: float) -> str | None:
    """None when a part this large (largest extent, mm) is plausible, else advice."""
    lo, hi = SIZE_RANGE_MM
    if extent_mm < lo:
        guess = "m" if extent_mm * 1000 >= lo else "um?"
        return (
            f"the part is only {extent_mm:.3g} mm across (expected {lo:g}..{hi:g} mm): wrong units? "
            f"pass --units {guess.rstrip('?')} if the file is in {'metres' if guess == 'm' else 'other units'}"
        )
    if extent_mm > hi:
        return f"the part is {extent_mm:.4g} mm across (expected {lo:g}..{hi:g} mm): wrong units? pass --units um if the file is in micrometres"
    return None


def check_mesh(mesh: trimesh.Trimesh, source: str = "<mesh>", *, repair: bool = True, check_units: bool = True) -> LoadedMesh:
    """Validate and safely repair a mesh in place; see :func:`load_mesh`."""
    notes: list[str] = []
    if len(mesh.faces) == 0 or len(mesh.vertices) == 0:
        raise MeshError(f"{source}: the mesh has no faces; export the part's surface, not points or curves")
    v = np.asarray(mesh.vertices)
    bad_v = ~np.isfinite(v).all(axis=1) | (np.abs(v) > MAX_COORDINATE_MM).any(axis=1)
    if bad_v.any():
        i = int(np.flatnonzero(bad_v)[0])
        raise MeshError(
            f"{source}: non-finite or out-of-range vertex coordinates (a vertex at {', '.join(f'{x:.3g}' for x in v[i])} mm; "
            f"each coordinate must be finite and within +-{MAX_COORDINATE_MM:g} mm); the export is broken or in other "
            "units: re-export the part"
        )
    if repair:
        n0 = len(mesh.faces)
        area = mesh.area_faces
        bad = ~(area > 1e-12 * max(1.0, float(mesh.scale) ** 2))
        if bad.any():
            mesh.update_faces(~bad)
            notes.append(f"removed {int(bad.sum())} zero-area face(s)")
        uniq = mesh.unique_faces()
        if len(uniq) < len(mesh.faces):
            dup = len(mesh.faces) - len(uniq)
            keep = np.zeros(len(mesh.faces), bool)
            keep[uniq] = True
            mesh.update_faces(keep)
            notes.append(f"removed {dup} duplicate face(s)")
        # STL repeats vertices per face: merging them is routine, not worth a note.
        mesh.merge_vertices()
        mesh.remove_unreferenced_vertices()
        if len(mesh.faces) == 0:
            raise MeshError(f"{source}: every face has zero area ({n0} faces); the export is degenerate")
        if _closed_and_consistent(mesh):  # the usual case, without trimesh's dearer edge grouping
            if _signed_volume(mesh) < 0:
                trimesh.repair.fix_normals(mesh)
                notes.append("fixed inconsistent face winding / inward normals")
        else:
            _repair_topology(mesh, notes, source)
    if check_units:
        msg = plausible_size(float(mesh.extents.max()))
        if msg:
            raise MeshError(f"{source}: {msg}")
    return LoadedMesh(mesh=mesh, source=source, notes=notes)


def half_edges(faces: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Half-edge ``3 f + i`` of face ``f`` runs from vertex ``u`` to ``v``: corner ``i`` to corner ``i + 1``."""
    F = np.asarray(faces, np.int64)
    return F.ravel(), F[:, [1, 2, 0]].ravel()


def edge_twins(faces: np.ndarray, n_vertices: int) -> tuple[np.ndarray, np.ndarray] | None:
    """For a closed surface (every edge in exactly two faces) the two half-edges of each
    edge (indices as :func:`half_edges`), from one sort of the edge keys; else None."""
    u, v = half_edges(faces)
    key = np.minimum(u, v) * max(1, n_vertices) + np.maximum(u, v)
    o = np.argsort(key)
    ks = key[o]
    if len(ks) == 0 or len(ks) % 2 or np.any(ks[0::2] != ks[1::2]) or np.any(ks[1:-1:2] == ks[2::2]):
        return None
    return o[0::2], o[1::2]


def _closed_and_consistent(mesh: trimesh.Trimesh) -> bool:
    """Every edge in exactly two faces, traversed in opposite directions (trimesh's
    ``is_watertight`` and ``is_winding_consistent``), without trimesh's edge grouping."""
    twins = edge_twins(mesh.faces, len(mesh.vertices))
    if twins is None:
        return False
    u, v = half_edges(mesh.faces)
    return bool(np.all(v[twins[0]] == u[twins[1]]))


def _hole_loops(mesh: trimesh.Trimesh) -> list[np.ndarray]:
    """Vertex indices of each connected loop of boundary edges (edges in one face only)."""
    e = np.asarray(mesh.edges_sorted)[trimesh.grouping.group_rows(np.asarray(mesh.edges_sorted), require_count=1)]
    if len(e) == 0:
        return []
    n = len(mesh.vertices)
    g = sp.coo_matrix((np.ones(len(e)), (e[:, 0], e[:, 1])), shape=(n, n))
    _, lab = connected_components(g, directed=False)
    used = np.unique(e)
    return [used[lab[used] == k] for k in np.unique(lab[used])]


def _repair_topology(mesh: trimesh.Trimesh, notes: list[str], source: str = "<mesh>") -> None:
    """Fill holes and fix the winding where trimesh can; note what is left open.

    trimesh fills holes of 3 or 4 edges. A 4-edge hole whose corners are not in one plane
    (two triangles missing from different sides of a box) has two fillings, and trimesh's
    guess can cut a corner off the part (inward faces, the wrong volume): refused.
    """
    if not mesh.is_watertight:
        tol = 1e-6 * max(1.0, float(mesh.scale))
        for loop in _hole_loops(mesh):
            if len(loop) != 4:
                continue  # trimesh leaves these open
            p = np.asarray(mesh.vertices)[loop]
            q = p - p.mean(axis=0)
            dev = float(np.linalg.svd(q, compute_uv=False)[-1])
            if dev > tol:
                raise MeshError(
                    f"{source}: the mesh has a hole whose 4 corners are not in one plane (near "
                    f"{', '.join(f'{x:.1f}' for x in p.mean(axis=0))} mm): filling it would guess the surface "
                    "(and could cut into the part); re-export the part as a closed solid"
                )
        before, area0 = len(mesh.faces), float(mesh.area)
        trimesh.repair.fill_holes(mesh)
        if len(mesh.faces) > before:
            notes.append(f"filled holes with {len(mesh.faces) - before} face(s), {float(mesh.area) - area0:.1f} mm^2 (planar holes only)")
    if not mesh.is_winding_consistent or (mesh.is_watertight and _signed_volume(mesh) < 0):
        trimesh.repair.fix_normals(mesh)
        notes.append("fixed inconsistent face winding / inward normals")
    if not mesh.is_watertight:
        # A hole left open (a missing cap, a single-sided sheet) makes the inside tests (a camera inside the part)
        # and the outward normals (which side a view may see) guesses: refused, as the docs say.
        loops = _hole_loops(mesh)
        open_edges = len(trimesh.grouping.group_rows(mesh.edges_sorted, require_count=1))
        at = max(loops, key=len) if loops else np.zeros(0, np.int64)
        near = (f" (the largest, {len(at)} edges, near {', '.join(f'{x:.1f}' for x in np.asarray(mesh.vertices)[at].mean(axis=0))} mm)"
                if len(at) else "")
        raise MeshError(
            f"{source}: the mesh is not closed: {open_edges} open edge(s) in {max(len(loops), 1)} hole(s){near} that cannot "
            "be filled safely (only planar holes of 3 or 4 edges are); re-export the part as a closed solid "
            "(a sheet with its thickness)"
        )


def _check_stl(p: Path, src: str, size: int) -> None:
    """Refuse a file that is neither binary STL (84-byte header + 50 bytes per triangle, the count
    at byte 80) nor ASCII STL (``solid`` ... ``facet``), before trimesh guesses an encoding."""
    with open(p, "rb") as f:
        head = f.read(4096)
    if size >= 84:
        n = int(np.frombuffer(head[80:84], "<u4")[0]) if len(head) >= 84 else -1
        if size == 84 + 50 * n:
            return
    text = head.lstrip()
    if text[:5].lower() == b"solid":
        try:
            text.decode("ascii")
        except UnicodeDecodeError:
            pass
        else:
            return
    raise MeshError(f"{src}: not a mesh (neither binary nor ASCII STL); check the file, or re-export the part as STL, PLY or OBJ")


def _check_regular_file(p: Path, src: str) -> None:
    """Refuse a path that is missing or not a regular file (a folder, a device, a FIFO: reading one would hang or
    never end), naming what it is."""
    try:
        mode = p.stat().st_mode
    except FileNotFoundError:
        raise MeshError(f"{src}: mesh file not found") from None
    except OSError as e:
        raise MeshError(f"{src}: cannot read the mesh file ({e.strerror or type(e).__name__})") from None
    if stat.S_ISREG(mode):
        return
    if stat.S_ISDIR(mode):
        raise MeshError(f"{src}: is a folder, not a mesh file; name the STL, PLY or OBJ file in it")
    what = ("a FIFO (named pipe)" if stat.S_ISFIFO(mode) else "a character device" if stat.S_ISCHR(mode)
            else "a block device" if stat.S_ISBLK(mode) else "a socket" if stat.S_ISSOCK(mode) else "not a regular file")
    raise MeshError(f"{src}: is {what}, not a mesh file; save the mesh to a file (STL, PLY or OBJ) and name that")


def load_mesh(
    path: str | os.PathLike, *, units: str = "mm", check_units: bool = True, max_faces: int = 5_000_000
) -> LoadedMesh:
    """Read a mesh file and return it in mm, validated and safely repaired.

    Parameters
    ----------
    path : STL, PLY or OBJ file.
    units : the file's length unit (``mm``, ``cm``, ``m``, ``um``, ``in``).
    check_units : refuse implausible sizes (largest extent outside 5..5000 mm after conversion).
    max_faces : refuse larger meshes (memory and time).

    Raises
    ------
    MeshError : the file is missing, not a regular file, empty, unreadable, too big, not closed or implausible.
    """
    p = Path(path)
    src = str(p)
    if units not in UNITS:
        raise MeshError(f"{src}: unknown units {units!r}; expected one of {', '.join(UNITS)}")
    _check_regular_file(p, src)
    size = p.stat().st_size
    if size == 0:
        raise MeshError(f"{src}: the file is empty; re-export the mesh")
    if p.suffix.lower() not in (".stl", ".ply", ".obj"):
        raise MeshError(f"{src}: unsupported format {p.suffix!r}; expected .stl, .ply or .obj")
    ram = _available_ram()
    if ram is not None and size * _RAM_PER_FILE_BYTE > ram:
        raise MeshError(
            f"{src}: the mesh is too big for memory ({size / 1e6:.0f} MB file, ~{size * _RAM_PER_FILE_BYTE / 1e9:.1f} GB "
            f"needed, {ram / 1e9:.1f} GB available); decimate it first"
        )
    if p.suffix.lower() == ".stl":
        _check_stl(p, src, size)
    try:
        loaded = trimesh.load(src, force="mesh", process=False)
    except MemoryError:
        raise MeshError(f"{src}: the mesh is too big for memory; decimate it first") from None
    except Exception as e:  # trimesh raises many types for broken files
        raise MeshError(f"{src}: cannot read the mesh ({type(e).__name__}: {str(e).splitlines()[0] if str(e) else 'no detail'})") from None
    if not isinstance(loaded, trimesh.Trimesh) or len(loaded.faces) == 0:
        raise MeshError(f"{src}: the file holds no triangles; export the part's surface as a triangle mesh")
    if len(loaded.faces) > max_faces:
        raise MeshError(f"{src}: {len(loaded.faces)} faces is more than the limit {max_faces}; decimate the mesh first")
    if units != "mm":
        loaded.apply_scale(UNITS[units])
    out = check_mesh(loaded, src, check_units=check_units)
    if units != "mm":
        out.notes.insert(0, f"converted from {units} to mm (x{UNITS[units]:g})")
    return out
