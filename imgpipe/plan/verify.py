"""Independent check of a plan: coverage on fresh uniform samples, denser than the planning samples.

The planner chooses views against its own samples; gaps narrower than their
spacing stay invisible to it. The check draws new samples uniformly by area
(:func:`trimesh.sample.sample_surface`, its own seed), ``density`` times as
many, and evaluates the same coverage model on them. Their covered fraction
estimates the covered area fraction without bias.
"""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import trimesh

from imgpipe.plan.coverage import Scene, coverage_matrix
from imgpipe.plan.optics import CameraModel
from imgpipe.plan.sample import Samples

__all__ = ["uniform_samples", "fresh_coverage"]

#: Offset of the check's seed from the plan's: the two sample sets never share a stream.
SEED_OFFSET = 7919


def uniform_samples(mesh: trimesh.Trimesh, count: int, *, seed: int, faces: np.ndarray | None = None) -> Samples:
    """``count`` samples uniform by area (mesh frame, mm), optionally only on ``faces`` (indices)."""
    rng = np.random.default_rng(seed)
    if faces is not None:
        faces = np.asarray(faces, np.int64)
        area = np.asarray(mesh.area_faces)[faces]
        w = area / area.sum()
        f = faces[np.sort(rng.choice(len(faces), size=count, p=w))]
        tri = np.asarray(mesh.triangles)[f]
        r = rng.random((count, 2))
        flip = r.sum(axis=1) > 1
        r[flip] = 1 - r[flip]
        pts = tri[:, 0] + r[:, :1] * (tri[:, 1] - tri[:, 0]) + r[:, 1:] * (tri[:, 2] - tri[:, 0])
        total = float(area.sum())
    else:
        # trimesh's sampler on plain arrays: the same draws, without TrackedArray's overhead on every step.
        plain = SimpleNamespace(vertices=np.asarray(mesh.vertices).view(np.ndarray), faces=np.asarray(mesh.faces).view(np.ndarray))
        pts, f = trimesh.sample.sample_surface(plain, count, face_weight=np.asarray(mesh.area_faces).view(np.ndarray), seed=rng)
        total = float(mesh.area)
    n = np.asarray(mesh.face_normals)[f]
    return Samples(np.ascontiguousarray(pts, np.float64), np.ascontiguousarray(n, np.float64), np.asarray(f, np.int64),
                   spacing_mm=float(np.sqrt(total / max(1, count))), area_per_sample_mm2=total / max(1, count))


def fresh_coverage(
    scene: Scene,
    positions: np.ndarray,
    directions: np.ndarray,
    camera: CameraModel,
    count: int,
    *,
    seed: int,
    max_incidence_deg: float = 45.0,
    faces: np.ndarray | None = None,
) -> tuple[float, int, int]:
    """Covered fraction of ``count`` fresh uniform samples (inspectable ones only; on ``faces`` if given).

    Returns (fraction, covered, inspectable samples).
    """
    s = uniform_samples(scene.mesh, count, seed=seed + SEED_OFFSET, faces=faces)
    ok = scene.inspectable(s.points)
    s = s.subset(ok)
    if len(s) == 0:
        return 1.0, 0, 0
    cov = coverage_matrix(s, positions, directions, camera, scene, max_incidence_deg=max_incidence_deg)
    hit = np.zeros(len(s), bool)
    if cov.nnz:
        hit[np.unique(cov.tocoo().col)] = True
    return float(hit.mean()), int(hit.sum()), len(s)
