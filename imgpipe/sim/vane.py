"""A stator-vane-like demo part from its parameters: a twisted, cambered airfoil on a root block.

Part frame, mm: origin at the centre of the root block's bottom face, +z along the span, the
root chord along +x (leading edge toward -x), the suction (convex) side toward +y.

The airfoil is a NACA 4-digit section (camber ``camber`` at ``camber_pos`` of the chord,
thickness ``thickness``, closed trailing edge), stacked at ``stack`` of the chord, twisted
linearly from 0 at the root to ``twist_deg`` at the tip and tapered to ``taper`` x the chord.
The surface is one closed, consistently wound shell (watertight): block bottom, block sides,
the block's top face joined to the airfoil's root section, the airfoil, the tip cap.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import trimesh

__all__ = ["VaneParams", "make_vane"]


@dataclass(frozen=True)
class VaneParams:
    """Parameters of the vane, mm and deg. ``n_chord`` points per side of a section,
    ``n_span`` sections along the span."""

    chord_mm: float = 60.0
    span_mm: float = 110.0
    thickness: float = 0.12
    camber: float = 0.05
    camber_pos: float = 0.4
    stack: float = 0.4
    twist_deg: float = 28.0
    taper: float = 0.85
    block_mm: tuple[float, float, float] = (90.0, 44.0, 24.0)
    n_chord: int = 120
    n_span: int = 60

    def __post_init__(self) -> None:
        vals = (self.chord_mm, self.span_mm, self.thickness, self.camber, self.camber_pos, self.stack,
                self.twist_deg, self.taper, *self.block_mm)
        if not all(math.isfinite(v) for v in vals):
            raise ValueError("vane: every parameter must be finite")
        if not (self.chord_mm > 0 and self.span_mm > 0 and 0.02 <= self.thickness <= 0.3 and 0 <= self.camber <= 0.1
                and 0.1 <= self.camber_pos <= 0.9 and 0 < self.taper <= 1 and self.n_chord >= 8 and self.n_span >= 2):
            raise ValueError("vane: parameters out of range (chord, span > 0; thickness 0.02..0.3; camber 0..0.1; "
                             "camber_pos 0.1..0.9; taper 0..1; n_chord >= 8; n_span >= 2)")
        bx, by, bz = self.block_mm
        if not (bx > self.chord_mm * 1.05 and by > self.thickness * self.chord_mm * 1.5 + 2 * self.camber * self.chord_mm
                and bz > 0):
            raise ValueError("vane: the root block must be larger than the airfoil's root section")


def _section(p: VaneParams) -> np.ndarray:
    """Unit-chord airfoil loop (2 n, 2): leading edge, upper side to the trailing edge, lower side back."""
    n = p.n_chord
    x = 0.5 * (1 - np.cos(np.pi * np.arange(n + 1) / n))  # cosine spacing: fine at both edges
    t = p.thickness
    yt = 5 * t * (0.2969 * np.sqrt(x) - 0.1260 * x - 0.3516 * x**2 + 0.2843 * x**3 - 0.1036 * x**4)
    m, k = p.camber, p.camber_pos
    yc = np.where(x < k, m / k**2 * (2 * k * x - x**2), m / (1 - k) ** 2 * (1 - 2 * k + 2 * k * x - x**2))
    dyc = np.where(x < k, 2 * m / k**2 * (k - x), 2 * m / (1 - k) ** 2 * (k - x))
    th = np.arctan(dyc)
    up = np.stack([x - yt * np.sin(th), yc + yt * np.cos(th)], axis=1)
    lo = np.stack([x + yt * np.sin(th), yc - yt * np.cos(th)], axis=1)
    return np.concatenate([up, lo[n - 1 : 0 : -1]])  # LE .. TE (upper), then lower back toward the LE


def _rectangle_like(loop: np.ndarray, bx: float, by: float) -> np.ndarray:
    """Points on the block's outline at the loop's normalised arc lengths (so the top face
    strip does not fold), starting at the -x mid side, with the four corners exact."""
    seg = np.linalg.norm(np.diff(np.vstack([loop, loop[:1]]), axis=0), axis=1)
    s = np.concatenate([[0.0], np.cumsum(seg)[:-1]]) / seg.sum()
    # The outline: from (-bx/2, 0) up to (-bx/2, by/2), along +x, down the +x side, back, up to the start.
    pts = np.array([[-bx / 2, 0], [-bx / 2, by / 2], [bx / 2, by / 2], [bx / 2, -by / 2], [-bx / 2, -by / 2], [-bx / 2, 0]])
    d = np.linalg.norm(np.diff(pts, axis=0), axis=1)
    cum = np.concatenate([[0.0], np.cumsum(d)]) / d.sum()
    out = np.stack([np.interp(s, cum, pts[:, 0]), np.interp(s, cum, pts[:, 1])], axis=1)
    for c in pts[1:5]:
        out[np.argmin(np.linalg.norm(out - c, axis=1))] = c
    return out


def make_vane(params: VaneParams = VaneParams()) -> trimesh.Trimesh:
    """The vane as a watertight triangle mesh, part frame, mm (deterministic: same params, same mesh)."""
    p = params
    sec = _section(p)
    L = len(sec)
    bx, by, bz = p.block_mm
    rect = _rectangle_like(sec * p.chord_mm - [p.stack * p.chord_mm, 0.0], bx, by)
    rings = [np.column_stack([rect, np.zeros(L)]), np.column_stack([rect, np.full(L, bz)])]
    for j in range(p.n_span + 1):
        f = j / p.n_span
        c = p.chord_mm * (1 + (p.taper - 1) * f)
        a = math.radians(p.twist_deg * f)
        xy = (sec - [p.stack, 0.0]) * c
        rot = np.array([[math.cos(a), -math.sin(a)], [math.sin(a), math.cos(a)]])
        rings.append(np.column_stack([xy @ rot.T, np.full(L, bz + p.span_mm * f)]))
    V = np.vstack(rings + [np.array([[0.0, 0.0, 0.0]])])
    centre = len(V) - 1
    F = []
    idx = np.arange(L)
    nxt = (idx + 1) % L
    for r in range(len(rings) - 1):  # quad strips between consecutive rings (block side, top face, airfoil)
        a, b = r * L + idx, (r + 1) * L + idx
        a2, b2 = r * L + nxt, (r + 1) * L + nxt
        F += [np.stack([a, a2, b2], 1), np.stack([a, b2, b], 1)]
    F.append(np.stack([np.full(L, centre), nxt, idx], 1))  # bottom cap, a fan (the block outline is convex)
    top = (len(rings) - 1) * L
    n = p.n_chord
    up = top + np.arange(0, n + 1)  # LE .. TE
    lo = top + np.concatenate([[0], np.arange(L - 1, n, -1), [n]])  # LE, lower side .. TE
    tri = []
    for i in range(n):  # tip cap: zip the upper and lower sides together
        if i > 0:
            tri.append([up[i], lo[i], up[i + 1]])
        if i < n - 1:
            tri.append([lo[i], lo[i + 1], up[i + 1]])
    F.append(np.array(tri))
    mesh = trimesh.Trimesh(V, np.vstack(F), process=True)
    mesh.merge_vertices()
    mesh.update_faces(mesh.nondegenerate_faces())
    mesh.fix_normals()
    if not mesh.is_watertight or mesh.volume <= 0:
        raise ValueError("vane: the generated surface is not closed; check the parameters")
    return mesh
