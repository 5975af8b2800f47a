"""Which surface samples a view covers, and the scene that constrains views.

A sample counts as covered by a view when all of these hold (mesh frame, mm):

* depth of field: its depth along the optical axis lies in the camera's
  [near, far] band around the standoff;
* footprint: it lies inside the circular usable cone (radius grows with depth
  as in a pinhole image, so the circle is the image's circular mask);
* incidence: the angle between its outward normal and the ray to the camera is
  at most ``max_incidence_deg`` (45 deg);
* occlusion: the segment from it to the camera hits neither the mesh nor a
  fixture (ray casting with embree through trimesh);
* glare, when the scene has a light fixed in the mesh frame (the camera-on-arm
  cell's panel): its mirror direction misses the panel, widened by the margin
  the region masks leave (:func:`imgpipe.geometry.light.mirrors`).
"""

from __future__ import annotations

import itertools
import math
import warnings
from dataclasses import dataclass, field

import numpy as np
import scipy.sparse as sp
import trimesh
from scipy.sparse.csgraph import connected_components
from scipy.spatial import cKDTree

from imgpipe.geometry.camera import CameraModel
from imgpipe.geometry.light import CameraLight, Panel, glare_cos, mirror_dirs, mirrors
from imgpipe.geometry.mesh import edge_twins, half_edges
from imgpipe.plan.reach import camera_frames
from imgpipe.plan.sample import Samples

__all__ = ["Plane", "Box", "Scene", "coverage_matrix", "coverage_fraction", "coverage_curve", "footprint_support", "SUPPORT_INCIDENCE_DEG",
           "MASK_DEPTH_MARGIN", "mask_depth_band"]

_RAY_BATCH = 400_000

#: Up to this many views, or with this many samples per view or more, one ball query per view finds
#: the pairs faster than the dual-tree search (whose cost grows with the sample tree's leaves however
#: few the views: 6x at 20 views; 159 views on 50k check samples: 2.2 against 4.3 ms).
_BALL_MAX_VIEWS = 150
_BALL_SAMPLES_PER_VIEW = 20

#: How far beyond the depth of field a region's mask reaches, in depths of field (each side): there the
#: blur is at most about twice the circle of confusion, ~11 px at full resolution, 1.4 px of a 500x500
#: output of a 98 mm footprint, well under an 11 px defect. Beyond it the surface has no texture the pose
#: warp can follow (its parallax is then not measured: the shot would be quarantined).
MASK_DEPTH_MARGIN = 1.0


def mask_depth_band(camera: CameraModel) -> tuple[float, float]:
    """(near, far) mm along the optical axis that a region's mask keeps: the depth of field
    widened by :data:`MASK_DEPTH_MARGIN` depths of field on each side."""
    return (camera.near_mm - MASK_DEPTH_MARGIN * camera.dof_mm, camera.far_mm + MASK_DEPTH_MARGIN * camera.dof_mm)


@dataclass(frozen=True)
class Plane:
    """A table plane: ``point`` on it and the unit ``normal`` pointing to the free side (mm, mesh frame)."""

    point: tuple[float, float, float]
    normal: tuple[float, float, float]

    def signed_distance(self, x: np.ndarray) -> np.ndarray:
        n = np.asarray(self.normal, float)
        n = n / np.linalg.norm(n)
        return (np.asarray(x, float) - np.asarray(self.point, float)) @ n


@dataclass(frozen=True)
class Box:
    """An axis-aligned fixture box in the mesh frame: corners ``lo`` and ``hi``, mm."""

    lo: tuple[float, float, float]
    hi: tuple[float, float, float]

    def contains(self, x: np.ndarray, margin: float = 0.0) -> np.ndarray:
        x = np.asarray(x, float)
        return np.all((x >= np.asarray(self.lo) - margin) & (x <= np.asarray(self.hi) + margin), axis=-1)

    def mesh(self) -> trimesh.Trimesh:
        lo, hi = np.asarray(self.lo, float), np.asarray(self.hi, float)
        b = trimesh.creation.box(extents=hi - lo)
        b.apply_translation((lo + hi) / 2)
        return b


@dataclass
class Scene:
    """The part mesh plus what limits the views: a table plane, fixture boxes.

    Parameters
    ----------
    mesh : the part, mm.
    table : views must keep their camera at least ``clearance_mm`` above it;
        samples within ``contact_mm`` of it (or below) rest on the table and
        are not inspectable.
    fixtures : boxes that occlude views; cameras inside are not allowed and
        samples inside are not inspectable.
    light : the cell's bright panel in the mesh frame, where it stays fixed relative to the part
        (a camera-on-arm cell's tent), or a :class:`~imgpipe.geometry.light.CameraLight` fixed in the
        camera's frame (the manual cell's fixed camera and tent), judged at each view's best roll: a
        sample mirroring it into a view is not covered by it.
    """

    mesh: trimesh.Trimesh
    table: Plane | None = None
    fixtures: tuple[Box, ...] = ()
    clearance_mm: float = 50.0
    contact_mm: float = 0.5
    light: Panel | CameraLight | None = None
    _rays: object = field(default=None, init=False, repr=False)
    ray_engine: str = field(default="", init=False)

    def __post_init__(self) -> None:
        occ = self.mesh if not self.fixtures else trimesh.util.concatenate([self.mesh] + [b.mesh() for b in self.fixtures])
        try:
            from trimesh.ray.ray_pyembree import RayMeshIntersector

            self._rays = RayMeshIntersector(occ)
            self.ray_engine = "embree"
        except Exception:  # embreex missing: correct but slow
            warnings.warn("embreex is not available: ray casting falls back to trimesh's slow triangle engine")
            self._rays = trimesh.ray.ray_triangle.RayMeshIntersector(occ)
            self.ray_engine = "triangle"

    def face_on_hull(self) -> np.ndarray:
        """(faces,) bool: the face's plane supports the convex hull (the part lies behind it).

        A sample on such a face, seen from the outer side of that plane, cannot
        be occluded by the part: the segment stays outside the hull. Cached.
        """
        if getattr(self, "_on_hull", None) is None:
            m = self.mesh
            on = np.zeros(len(m.faces), bool)
            if not self.fixtures and _closed_convex(m):
                on[:] = True  # every face of a closed convex mesh supports its hull
            elif not self.fixtures:
                try:
                    hv = np.asarray(m.convex_hull.vertices)
                except Exception:  # qhull failure: no shortcut
                    hv = None
                if hv is not None:
                    n = m.face_normals
                    d = np.einsum("ij,ij->i", n, m.triangles[:, 0])
                    tol = 1e-6 * float(m.scale)
                    step = max(1, int(2e7 // max(1, len(hv))))
                    for a in range(0, len(n), step):
                        sup = (n[a : a + step] @ hv.T).max(axis=1)
                        on[a : a + step] = sup <= d[a : a + step] + tol
            self._on_hull = on
        return self._on_hull

    def face_frame(self) -> tuple[np.ndarray, np.ndarray, float]:
        """(first vertex (3, faces) mm, unit normal (3, faces), mesh scale mm), as plain cached arrays,
        by coordinate (contiguous rows: the per-pair gathers read them one coordinate at a time).

        Reading them from trimesh's cache re-verifies a hash of the mesh on every call.
        """
        if getattr(self, "_frame", None) is None:
            m = self.mesh
            first = np.asarray(m.vertices).view(np.ndarray)[np.asarray(m.faces)[:, 0]]  # m.triangles[:, 0] without all three corners
            self._frame = (np.ascontiguousarray(first.T), np.ascontiguousarray(np.asarray(m.face_normals).T), float(m.scale))
        return self._frame

    def inspectable(self, points: np.ndarray) -> np.ndarray:
        """(n,) bool: samples not resting on the table and not inside a fixture."""
        ok = np.ones(len(points), bool)
        if self.table is not None:
            ok &= self.table.signed_distance(points) > self.contact_mm
        for b in self.fixtures:
            ok &= ~b.contains(points, self.contact_mm)
        return ok

    def view_rejections(self, positions: np.ndarray) -> list[str | None]:
        """Why each camera position is not allowed (None = allowed)."""
        out: list[str | None] = [None] * len(positions)
        if self.table is not None:
            d = self.table.signed_distance(positions)
            for i in np.flatnonzero(d < self.clearance_mm):
                out[i] = f"camera {d[i]:.0f} mm from the table plane (needs >= {self.clearance_mm:.0f} mm above)"
        for k, b in enumerate(self.fixtures):
            for i in np.flatnonzero(b.contains(positions, self.clearance_mm / 2)):
                out[i] = out[i] or f"camera inside fixture {k}"
        return out

    def unoccluded(self, origins: np.ndarray, targets: np.ndarray) -> np.ndarray:
        """(n,) bool: the segment origin -> target hits nothing (origins are nudged off the surface by the caller)."""
        n = len(origins)
        ok = np.ones(n, bool)
        vec = targets - origins
        dist = np.linalg.norm(vec, axis=1)
        dirs = vec / dist[:, None]
        for a in range(0, n, _RAY_BATCH):
            b = min(n, a + _RAY_BATCH)
            tri, ray, loc = self._rays.intersects_id(origins[a:b], dirs[a:b], multiple_hits=False, return_locations=True)
            if len(ray):
                hit = np.linalg.norm(loc - origins[a:b][ray], axis=1) < dist[a:b][ray] - 1e-6 * dist[a:b][ray]
                ok[a + ray[hit]] = False
        return ok


def _closed_convex(mesh: trimesh.Trimesh) -> bool:
    """One closed, edge-connected surface, convex at every edge: then it bounds a convex solid.

    The test of trimesh's ``is_convex`` (the vertex of each face off an edge lies behind
    the plane of the face across it, within ``tol.planar`` x scale), from one sort of
    the edges instead of trimesh's adjacency properties (several times dearer).
    False is always safe: it only disables the no-ray shortcut.
    """
    F = np.asarray(mesh.faces, np.int64)
    if len(F) < 4:
        return False
    twins = edge_twins(F, len(mesh.vertices))  # closed: every edge in exactly two faces
    if twins is None:
        return False
    ea, eb = twins
    u, v = half_edges(F)
    off = F[:, [2, 0, 1]].ravel()  # the corner off each half-edge
    fa, fb = ea // 3, eb // 3
    if np.any(fa == fb):
        return False
    twin = np.empty(len(u), np.int64)
    twin[ea], twin[eb] = eb, ea
    # Face adjacency as CSR straight away: three neighbours per face, in face order.
    adj = sp.csr_matrix((np.ones(len(twin), np.int8), twin // 3, np.arange(0, len(twin) + 1, 3)), shape=(len(F), len(F)))
    if connected_components(adj, directed=False)[0] != 1:
        return False
    low = fa < fb  # as trimesh: the lower face's plane, the higher face's off-edge vertex
    f0, e1 = np.where(low, fa, fb), np.where(low, eb, ea)
    f1 = e1 // 3
    other, origin = off[e1], np.minimum(u[e1], v[e1])
    area = np.asarray(mesh.area_faces)
    live = (area[f0] > trimesh.tol.zero) & (area[f1] > trimesh.tol.zero)
    if not live.any():
        return False
    other, origin, f0 = other[live], origin[live], f0[live]
    Vt = np.ascontiguousarray(np.asarray(mesh.vertices, np.float64).T)
    Nt = np.ascontiguousarray(np.asarray(mesh.face_normals).T)
    proj = sum((Vt[c][other] - Vt[c][origin]) * Nt[c][f0] for c in range(3))
    return bool(proj.max() < trimesh.tol.planar * float(mesh.scale))


def coverage_matrix(
    samples: Samples,
    positions: np.ndarray,
    directions: np.ndarray,
    camera: CameraModel,
    scene: Scene,
    *,
    max_incidence_deg: float = 45.0,
    tree: cKDTree | None = None,
) -> sp.csr_matrix:
    """Boolean coverage: entry (v, s) is True when view v covers sample s.

    Parameters
    ----------
    samples : surface samples (mesh frame, mm).
    positions : (m, 3) camera centres, mm.
    directions : (m, 3) unit optical axes, camera toward the surface.
    camera : gives the [near, far] band and the usable cone.
    scene : occluders (mesh, fixtures).
    tree : a cKDTree over ``samples.points`` to reuse.

    Returns
    -------
    (m, n) scipy.sparse.csr_matrix of bool.
    """
    m, n = len(positions), len(samples)
    if m == 0 or n == 0:
        return sp.csr_matrix((m, n), dtype=bool)
    positions = np.asarray(positions, float)
    directions = np.asarray(directions, float)
    s, near, far, tan_a = camera.focus_mm, camera.near_mm, camera.far_mm, camera.tan_half_angle
    # Bounding sphere of the truncated cone around the point at the standoff.
    rq = max(math.hypot(far - s, far * tan_a), math.hypot(s - near, near * tan_a)) + 1e-6
    # The sliding-midpoint tree builds faster and finds the same pairs.
    tree = tree or cKDTree(samples.points, balanced_tree=False)
    targets = positions + s * directions
    vi, si = _pairs_within(targets, tree, rq)
    if len(vi) == 0:
        return sp.csr_matrix((m, n), dtype=bool)
    # By coordinate, from contiguous rows: 1-D gathers cost far less than gathering (pairs, 3) rows.
    P, N = samples.columns
    Q, D = np.ascontiguousarray(positions.T), np.ascontiguousarray(directions.T)
    vx, vy, vz = (P[c][si] - Q[c][vi] for c in range(3))
    z = vx * D[0][vi] + vy * D[1][vi] + vz * D[2][vi]
    r2 = vx * vx + vy * vy + vz * vz
    keep = (z >= near) & (z <= far)
    keep &= r2 - z * z <= (z * tan_a) ** 2
    cos_inc = -(N[0][si] * vx + N[1][si] * vy + N[2][si] * vz) / np.sqrt(r2)
    keep &= cos_inc >= math.cos(math.radians(max_incidence_deg))
    if scene.light is not None and keep.any():
        k = np.flatnonzero(keep)
        if isinstance(scene.light, CameraLight):
            keep[k[_glare_rolled(scene.light, samples, si[k], positions, directions, vi[k])]] = False
        else:
            keep[k[_glare(scene.light, samples, si[k], positions, vi[k], targets)]] = False
    vi, si = vi[keep], si[keep]
    if len(si):
        p0, fn, scale = scene.face_frame()
        eps = 1e-4 * scale
        # Pairs whose sample lies on a hull-supporting face, seen from its outer side, need no ray.
        f = samples.faces[si]
        on = scene.face_on_hull()[f]
        need = np.ones(len(si), bool)
        if on.any() and max_incidence_deg < 90:
            # A sample's normal is its face's (Samples), so the incidence test already put the camera
            # on the outer side of the face's plane.
            need[on] = False
        elif on.any():
            k = np.flatnonzero(on)
            fk, vk = f[k], vi[k]
            side = sum((Q[c][vk] - p0[c][fk]) * fn[c][fk] for c in range(3))
            need[k[side > 0]] = False
        vis = np.ones(len(si), bool)
        if need.any():
            origins = samples.points[si[need]] + eps * samples.normals[si[need]]
            vis[need] = scene.unoccluded(origins, positions[vi[need]])
        vi, si = vi[vis], si[vis]
    # The pairs come grouped by view: the rows straight away (a COO build sorts them, 10x dearer).
    # Within a row the samples are in the search's order; every use of the matrix is a set operation.
    indptr = np.zeros(m + 1, np.int64)
    np.cumsum(np.bincount(vi, minlength=m), out=indptr[1:])
    return sp.csr_matrix((np.ones(len(si), bool), si, indptr), shape=(m, n))


def _glare(light: Panel, samples: Samples, si: np.ndarray, positions: np.ndarray, vi: np.ndarray,
           targets: np.ndarray) -> np.ndarray:
    """Per (view, sample) pair: the sample mirrors ``light`` into the view. The panel is seen from each
    view's focus point (``targets``), as the region masks see it (:func:`imgpipe.geometry.light.view_light`)."""
    L, half = light.seen_from(targets)
    lit = np.isfinite(half)
    out = np.zeros(len(si), bool)
    on = lit[vi]
    if on.any():
        cos = glare_cos(np.where(lit, half, 0.0))
        v, s = vi[on], si[on]
        out[on] = mirrors(samples.points[s], samples.normals[s], positions[v], L[v], cos[v])
    return out


def _glare_rolled(light: CameraLight, samples: Samples, si: np.ndarray, positions: np.ndarray, directions: np.ndarray,
                  vi: np.ndarray) -> np.ndarray:
    """Per (view, sample) pair: the sample mirrors ``light`` (fixed in the camera frame) into the view at the
    view's best roll: of ``light.rolls_rad``, the first that mirrors it on the fewest of the view's pairs."""
    m = len(positions)
    F = camera_frames(positions, directions, np.zeros(m))[:, :3, :3]  # roll 0; roll r is F @ Rz(r)
    d = np.asarray(light.direction, float)
    rolls = np.asarray(light.rolls_rad, float)
    cos = float(glare_cos(light.half_angle_deg))
    r = mirror_dirs(samples.points[si], samples.normals[si], positions[vi])
    G = np.zeros((len(si), len(rolls)), bool)
    for k, a in enumerate(rolls):
        L = F @ np.array([math.cos(a) * d[0] - math.sin(a) * d[1], math.sin(a) * d[0] + math.cos(a) * d[1], d[2]])
        G[:, k] = np.einsum("ij,ij->i", r, L[vi]) >= cos
    counts = np.stack([np.bincount(vi, G[:, k], minlength=m) for k in range(len(rolls))], 1)
    return G[np.arange(len(si)), np.argmin(counts, axis=1)[vi]]


#: The surface that carries registration texture: seen at most this obliquely (deg). Beyond it the texture is
#: foreshortened more than 2:1 and spans the depth band, and the pose warp's patches do not follow it.
SUPPORT_INCIDENCE_DEG = 60.0


def footprint_support(samples: Samples, positions: np.ndarray, directions: np.ndarray, camera: CameraModel, *,
                      tree: cKDTree | None = None, light_dirs: np.ndarray | None = None,
                      light_cos: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """What each view's footprint holds to register on: the surface inside the footprint cone and the region
    mask's depth band (:func:`mask_depth_band`) seen at most :data:`SUPPORT_INCIDENCE_DEG` obliquely.

    Returns ``(share, minor_mm)`` per view: ``share`` its projected area (sample area x cos incidence x
    (standoff / depth)^2) over the footprint's area at the standoff (0..~1); ``minor_mm`` the spread (1-sigma,
    mm at the standoff) of that area across its narrowest direction in the image. A thin edge or a
    silhouette's rim has little of either: too little texture, or texture along a strip that does not pin the
    pose warp down. Occlusion and glare are left out, so both err high.

    Parameters
    ----------
    samples : surface samples (mesh frame, mm).
    positions, directions : (m, 3) camera centres (mm) and unit optical axes, camera toward the surface.
    camera : the footprint cone, the depth band, the standoff.
    tree : a cKDTree over ``samples.points`` to reuse.
    light_dirs, light_cos : per view, the unit direction toward the light's panel (mesh frame) and the cosine
        of its angular radius: samples whose mirror direction falls inside are left out, as the region mask
        leaves out predicted glare (None: no glare).
    """
    positions = np.asarray(positions, float).reshape(-1, 3)
    directions = np.asarray(directions, float).reshape(-1, 3)
    m = len(positions)
    share, minor = np.zeros(m), np.zeros(m)
    if m == 0 or len(samples) == 0:
        return share, minor
    near, far = mask_depth_band(camera)
    near = max(near, 1e-3)
    s, tan_a = camera.focus_mm, camera.tan_half_angle
    rq = max(math.hypot(far - s, far * tan_a), math.hypot(s - near, near * tan_a)) + 1e-6
    tree = tree or cKDTree(samples.points, balanced_tree=False)
    vi, si = _pairs_within(positions + s * directions, tree, rq)
    if len(vi) == 0:
        return share, minor
    d = directions[vi]
    v = samples.points[si] - positions[vi]
    z = np.einsum("ij,ij->i", v, d)
    r2 = np.einsum("ij,ij->i", v, v)
    cos_inc = -np.einsum("ij,ij->i", samples.normals[si], v) / np.sqrt(np.maximum(r2, 1e-12))
    keep = (z >= near) & (z <= far) & (r2 - z * z <= (z * tan_a) ** 2)
    keep &= cos_inc >= math.cos(math.radians(SUPPORT_INCIDENCE_DEG))
    if light_dirs is not None:
        L = np.asarray(light_dirs, float).reshape(-1, 3)[vi]
        keep &= ~mirrors(samples.points[si], samples.normals[si], positions[vi], L, np.asarray(light_cos, float)[vi])
    vi, v, z, d = vi[keep], v[keep], z[keep], d[keep]
    # The footprint grows with depth like the image's circle: a sample's image area is its area x (s / z)^2.
    w = cos_inc[keep] * (s / z) ** 2
    W = np.bincount(vi, w, minlength=m)
    share[:] = W * samples.area_per_sample_mm2 / camera.usable_area_mm2
    # Image-plane coordinates (mm at the standoff) in a basis perpendicular to each view's axis.
    ref = np.where(np.abs(d[:, 2:3]) < 0.9, np.array([[0.0, 0.0, 1.0]]), np.array([[1.0, 0.0, 0.0]]))
    u = np.cross(d, ref)
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    x = np.einsum("ij,ij->i", v, u) * s / z
    y = np.einsum("ij,ij->i", v, np.cross(d, u)) * s / z
    Wn = np.maximum(W, 1e-12)
    mx, my = np.bincount(vi, w * x, minlength=m) / Wn, np.bincount(vi, w * y, minlength=m) / Wn
    cxx = np.bincount(vi, w * x * x, minlength=m) / Wn - mx * mx
    cyy = np.bincount(vi, w * y * y, minlength=m) / Wn - my * my
    cxy = np.bincount(vi, w * x * y, minlength=m) / Wn - mx * my
    lo = 0.5 * (cxx + cyy) - np.sqrt(0.25 * (cxx - cyy) ** 2 + cxy * cxy)
    minor[:] = np.sqrt(np.maximum(lo, 0.0))
    return share, minor


def _pairs_within(targets: np.ndarray, tree: cKDTree, r: float) -> tuple[np.ndarray, np.ndarray]:
    """(target index, tree point index) of every pair closer than ``r`` (mm), grouped by ascending target."""
    if len(targets) <= _BALL_MAX_VIEWS or tree.n >= _BALL_SAMPLES_PER_VIEW * len(targets):
        near = tree.query_ball_point(targets, r)
        counts = np.fromiter(map(len, near), np.int64, len(near))
        return np.repeat(np.arange(len(targets)), counts), np.fromiter(itertools.chain.from_iterable(near), np.int64, int(counts.sum()))
    # One dual-tree search returns the pairs as arrays (a ball query per view builds Python lists).
    pairs = cKDTree(targets, balanced_tree=False).sparse_distance_matrix(tree, r, output_type="ndarray")
    i = pairs["i"]
    # Stable, so deterministic; 16-bit keys sort by radix.
    order = np.argsort(i.astype(np.int16) if len(targets) < 2**15 else i, kind="stable")
    return i[order].astype(np.int64), pairs["j"][order].astype(np.int64)


def coverage_fraction(cov: sp.csr_matrix, inspectable: np.ndarray | None = None) -> float:
    """Fraction of (inspectable) samples covered by at least one view."""
    hit = np.asarray(cov.sum(axis=0)).ravel() > 0 if cov.shape[0] else np.zeros(cov.shape[1], bool)
    if inspectable is not None:
        hit = hit[inspectable]
    return float(hit.mean()) if len(hit) else 1.0


def coverage_curve(cov: sp.csr_matrix, inspectable: np.ndarray | None = None) -> np.ndarray:
    """Coverage after the best 1, 2, ... views of a plan (greedy re-ranking by new samples).

    Returns (m,) fractions; ``curve[n - 1]`` is the coverage the plan reaches with n views.
    """
    c = cov.tocsr()
    if inspectable is not None:
        c = c[:, np.flatnonzero(inspectable)].tocsr()
    m, n = c.shape
    covered = np.zeros(n, bool)
    left = list(range(m))
    out = np.zeros(m)
    for step in range(m):
        gains = [int((~covered[c.indices[c.indptr[j] : c.indptr[j + 1]]]).sum()) for j in left]
        k = int(np.argmax(gains))
        j = left.pop(k)
        covered[c.indices[c.indptr[j] : c.indptr[j + 1]]] = True
        out[step] = covered.mean() if n else 1.0
    return out
