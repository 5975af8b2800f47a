"""Independent check of a plan: coverage on fresh uniform samples, denser than the planning samples.

The planner chooses views against its own samples; gaps narrower than their
spacing stay invisible to it. The check draws new samples uniformly by area
(:func:`~imgpipe.plan.sample.surface_draws`, its own seed), ``density`` times as
many, and evaluates the same coverage model on them. Their covered fraction
estimates the covered area fraction without bias.
"""

from __future__ import annotations

import math
from typing import NamedTuple, Optional

import numpy as np
import scipy.sparse as sp
import trimesh

from imgpipe.plan.coverage import Scene, coverage_matrix
from imgpipe.geometry.camera import CameraModel
from imgpipe.plan.sample import Samples, surface_draws

__all__ = ["uniform_samples", "fresh_coverage", "fresh_count", "verified_se", "Fresh", "VERIFY_DENSITY", "VERIFY_MIN_SAMPLES"]

#: The independent check uses this many times as many samples as the planning samples.
VERIFY_DENSITY = 4
#: ... and never fewer than this many: the standard error of the covered fraction is then at most
#: 0.05 % at 99.5 %. (A 30 mm disc at 100 mm^2 per sample has 20 planning samples: 80 fresh
#: ones put a plan whose true coverage is 98.97 % at 100 %.)
VERIFY_MIN_SAMPLES = 20_000

#: Offset of the check's seed from the plan's: the two sample sets never share a stream.
SEED_OFFSET = 7919


def verified_se(fraction: float, n: int) -> float:
    """Standard error of a covered fraction measured on ``n`` independent uniform samples (0 when n = 0)."""
    return math.sqrt(max(fraction * (1 - fraction), 0.0) / n) if n > 0 else 0.0


def fresh_count(n_plan: int) -> int:
    """Fresh samples for verifying a plan made on ``n_plan`` planning samples (of the inspected surface)."""
    return max(VERIFY_DENSITY * int(n_plan), VERIFY_MIN_SAMPLES)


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
        pts, f = surface_draws(mesh, count, rng)
        total = float(mesh.area)
    n = np.asarray(mesh.face_normals)[f]
    return Samples(np.ascontiguousarray(pts, np.float64), np.ascontiguousarray(n, np.float64), np.asarray(f, np.int64),
                   spacing_mm=float(np.sqrt(total / max(1, count))), area_per_sample_mm2=total / max(1, count))


class Fresh(NamedTuple):
    """A plan's coverage on fresh samples."""

    #: Covered fraction of the counted samples.
    fraction: float
    covered: int
    #: Inspectable samples counted (those some pool view sees, when a pool is given).
    counted: int
    #: Inspectable samples no view of the pool sees (0 without a pool): not inspectable from this pose.
    unseen: int
    #: Surface area each fresh sample stands for, mm^2.
    area_per_sample_mm2: float
    #: The inspectable fresh samples, the views' coverage of them (views x samples) and which of them are
    #: counted (not unseen): what the plan's usable coverage is measured on (:func:`imgpipe.plan.cell.write_cell_plan`).
    samples: Optional[Samples] = None
    cov: Optional[sp.csr_matrix] = None
    counted_mask: Optional[np.ndarray] = None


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
    pool: tuple[np.ndarray, np.ndarray] | None = None,
) -> Fresh:
    """Coverage of ``count`` fresh uniform samples by the views (inspectable samples only; on ``faces`` if given).

    ``pool``: (camera centres, optical axes), mm, mesh frame: the candidates the views were chosen
    from (the views are among them). Samples none of them sees are set apart (``unseen``) instead of
    counted as misses: no plan from this pool could cover them.
    """
    s = uniform_samples(scene.mesh, count, seed=seed + SEED_OFFSET, faces=faces)
    ok = scene.inspectable(s.points)
    s = s.subset(ok)
    if len(s) == 0:
        return Fresh(1.0, 0, 0, 0, s.area_per_sample_mm2)
    cov = coverage_matrix(s, positions, directions, camera, scene, max_incidence_deg=max_incidence_deg)
    hit = _hit(cov, len(s))
    unseen, mask = 0, np.ones(len(s), bool)
    if pool is not None and not hit.all():
        # The views are pool views: only the samples they miss can be unseen by the whole pool
        # (the pool against every sample cost 0.7 s on a small part with 20,000 samples).
        miss = np.flatnonzero(~hit)
        vis = _hit(coverage_matrix(s.subset(miss), pool[0], pool[1], camera, scene, max_incidence_deg=max_incidence_deg), len(miss))
        unseen = int((~vis).sum())
        mask[miss[~vis]] = False
    counted = len(s) - unseen
    covered = int(hit.sum())
    return Fresh(covered / counted if counted else 1.0, covered, counted, unseen, s.area_per_sample_mm2, s, cov, mask)


def _hit(cov, n: int) -> np.ndarray:
    hit = np.zeros(n, bool)
    if cov.nnz:
        hit[np.unique(cov.tocoo().col)] = True
    return hit
