"""Test meshes, generated in code so tests, benchmarks and the README table agree (tests: ``import shapes``;
benchmarks and ``benchmarks/plan_evidence.py``: ``from tests import shapes``).

All sizes in mm. The full-size sphere and cube have the thesis's test area
of about 3,000,000 mm^2; ``scale`` shrinks every length (area by scale^2)
for quick unit tests.
"""

from __future__ import annotations

import math

import numpy as np
import trimesh

__all__ = ["sphere", "cube", "disc", "twisted_plate", "l_bracket", "rooted_vane", "thin_shell", "slab", "by_name", "NAMES", "LARGE_NAMES"]

THESIS_AREA_MM2 = 3.0e6


def sphere(area_mm2: float = THESIS_AREA_MM2, subdivisions: int = 5) -> trimesh.Trimesh:
    """Icosphere of the given surface area (r = 488.6 mm for 3e6 mm^2)."""
    r = math.sqrt(area_mm2 / (4 * math.pi))
    return trimesh.creation.icosphere(subdivisions=subdivisions, radius=r)


def cube(area_mm2: float = THESIS_AREA_MM2) -> trimesh.Trimesh:
    """Cube of the given surface area (side 707.1 mm for 3e6 mm^2), centred at the origin."""
    a = math.sqrt(area_mm2 / 6)
    return trimesh.creation.box(extents=(a, a, a))


def disc(thickness_mm: float = 2.0, radius_mm: float = 150.0, sections: int = 128) -> trimesh.Trimesh:
    """Flat disc (cylinder) with its axis along z."""
    return trimesh.creation.cylinder(radius=radius_mm, height=thickness_mm, sections=sections)


def twisted_plate(
    length_mm: float = 400.0, width_mm: float = 120.0, thickness_mm: float = 4.0, twist_deg: float = 90.0, segments: int = 40
) -> trimesh.Trimesh:
    """A vane-like plate: a box along x, twisted about x by ``twist_deg`` over its length."""
    plate = trimesh.creation.box(extents=(length_mm, width_mm, thickness_mm))
    # Subdivide along the length only, so the twist bends the broad faces smoothly.
    v, f = plate.vertices, plate.faces
    for _ in range(20):
        edges = v[f[:, [1, 2, 0]]] - v[f]
        if np.abs(edges[..., 0]).max() <= length_mm / segments + 1e-9:
            break
        v, f = trimesh.remesh.subdivide_to_size(v, f, max_edge=length_mm / segments)
        break
    v = v.copy()
    ang = np.radians(twist_deg) * (v[:, 0] / length_mm)
    c, s = np.cos(ang), np.sin(ang)
    y, z = v[:, 1].copy(), v[:, 2].copy()
    v[:, 1], v[:, 2] = c * y - s * z, s * y + c * z
    m = trimesh.Trimesh(v, f, process=True)
    m.fix_normals()
    return m


def l_bracket(
    length_mm: float = 300.0, base_mm: float = 200.0, height_mm: float = 200.0, thickness_mm: float = 10.0
) -> trimesh.Trimesh:
    """A concave L-bracket: a base plate (in xy) and a wall (in xz) meeting along x, as one watertight mesh."""
    # Extrude the L profile (y, z) along x: one watertight solid, no boolean engine needed.
    t, b, h = thickness_mm, base_mm, height_mm
    prof = np.array([(0, 0), (b, 0), (b, t), (t, t), (t, h), (0, h)], float)
    x0, x1 = -length_mm / 2, length_mm / 2
    n = len(prof)
    verts = np.vstack([np.c_[np.full(n, x0), prof], np.c_[np.full(n, x1), prof]])
    # End caps: the L split into two convex quads (0,1,2,3) and (0,3,4,5).
    cap = np.array([[0, 1, 2], [0, 2, 3], [0, 3, 4], [0, 4, 5]])
    sides = []
    for i in range(n):
        j = (i + 1) % n
        sides += [[i, j, n + j], [i, n + j, n + i]]
    faces = np.vstack([cap[:, ::-1], cap + n, sides])
    m = trimesh.Trimesh(verts, faces, process=True)
    m.fix_normals()
    return m


def rooted_vane(
    length_mm: float = 250.0, width_mm: float = 120.0, thickness_mm: float = 4.0, root_mm: float = 80.0, root_height_mm: float = 60.0
) -> trimesh.Trimesh:
    """A vane with a root block (issue 29's set-ups): a plate along +x from a block at its root, as one watertight
    extrusion along y. The block's bottom (z = -root_height/2) is the face on the fixture; the plate's underside
    faces the table too close above it for a view, so one set-up cannot inspect it."""
    L, h, t, r = length_mm, root_height_mm / 2, thickness_mm / 2, root_mm
    prof = np.array([(-r, -h), (0, -h), (0, -t), (L, -t), (L, t), (0, t), (0, h), (-r, h)], float)  # (x, z)
    y0, y1 = -width_mm / 2, width_mm / 2
    n = len(prof)
    verts = np.vstack([np.c_[prof[:, 0], np.full(n, y0), prof[:, 1]], np.c_[prof[:, 0], np.full(n, y1), prof[:, 1]]])
    # The profile split into convex pieces: the block (0, 1, 2, 5, 6, 7) and the plate (2, 3, 4, 5).
    cap = np.array([[0, 1, 2], [0, 2, 5], [0, 5, 6], [0, 6, 7], [2, 3, 4], [2, 4, 5]])
    sides = []
    for i in range(n):
        j = (i + 1) % n
        sides += [[i, j, n + j], [i, n + j, n + i]]
    m = trimesh.Trimesh(verts, np.vstack([cap, cap[:, ::-1] + n, sides]), process=True)
    m.fix_normals()
    return m


def thin_shell() -> trimesh.Trimesh:
    """A thin curved shell: a 100 x 60 mm strip of a 120 mm radius cylinder, 2 mm thick, on z >= 0."""
    ang = np.linspace(-0.4, 0.4, 40)
    y = np.linspace(-30.0, 30.0, 12)
    A, Y = np.meshgrid(ang, y, indexing="ij")
    outer = np.stack([120 * np.sin(A), Y, 120 * np.cos(A) - 120 * math.cos(0.4) + 2], -1).reshape(-1, 3)
    inner = np.stack([118 * np.sin(A), Y, 118 * np.cos(A) - 120 * math.cos(0.4) + 2], -1).reshape(-1, 3)
    return slab(outer, inner, len(ang), len(y))


def slab(outer: np.ndarray, inner: np.ndarray, na: int, ny: int) -> trimesh.Trimesh:
    """A closed shell from two (na x ny) grids of points: the top, the bottom and the four rims."""
    n = na * ny
    idx = np.arange(n).reshape(na, ny)
    faces = []
    for i in range(na - 1):
        for j in range(ny - 1):
            a, b, c, d = idx[i, j], idx[i + 1, j], idx[i + 1, j + 1], idx[i, j + 1]
            faces += [[a, b, c], [a, c, d], [n + a, n + c, n + b], [n + a, n + d, n + c]]
    rim = list(idx[:, 0]) + list(idx[-1, 1:]) + list(idx[::-1, -1][1:]) + list(idx[0, ::-1][1:-1])
    for k in range(len(rim)):
        a, b = rim[k], rim[(k + 1) % len(rim)]
        faces += [[a, n + b, b], [a, n + a, n + b]]
    m = trimesh.Trimesh(np.vstack([outer, inner]), np.array(faces), process=True)
    m.fix_normals()
    return m


def by_name(name: str, scale: float = 1.0) -> trimesh.Trimesh:
    """One of :data:`NAMES` or :data:`LARGE_NAMES`, all lengths multiplied by ``scale``."""
    makers = {
        "sphere": lambda: sphere(),
        "cube": lambda: cube(),
        "disc6": lambda: disc(6.0),
        "disc2": lambda: disc(2.0),
        "vane": lambda: twisted_plate(),
        "lbracket": lambda: l_bracket(),
        "rooted_vane": lambda: rooted_vane(),
        # A large flat part (issue 29): a 2 mm disc of 6.0e5 mm^2 (r 308 mm), past the whole-plan solve.
        "disc2_large": lambda: disc(2.0, radius_mm=308.0, sections=256),
        # ... and past the exact solve's limits: 2 mm discs of 1.28e6 and 2.0e6 mm^2, a 500 x 500 x 2 mm plate (5.0e5 mm^2).
        "disc2_1m": lambda: disc(2.0, radius_mm=450.0, sections=256),
        "disc2_2m": lambda: disc(2.0, radius_mm=564.0, sections=384),
        "plate2_500": lambda: trimesh.creation.box(extents=(500.0, 500.0, 2.0)),
    }
    if name not in makers:
        raise KeyError(f"unknown test mesh {name!r}; expected one of {', '.join(NAMES)}")
    m = makers[name]()
    if scale != 1.0:
        m.apply_scale(scale)
    return m


NAMES = ("sphere", "cube", "disc6", "disc2", "vane", "lbracket")
#: Larger test meshes (not in the default evidence run: ``plan_evidence --only disc2_large``).
LARGE_NAMES = ("disc2_large", "disc2_1m", "disc2_2m", "plate2_500")
