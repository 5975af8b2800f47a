"""Stage 1 of the cover method: patches, smooth regions of the sample graph that stop at sharp edges."""

from __future__ import annotations

import math

import numpy as np
import scipy.sparse as sp
from scipy.sparse.csgraph import connected_components
from scipy.spatial import cKDTree

from imgpipe.plan.sample import Samples


def patches(samples: Samples, *, angle_deg: float = 20.0, tree: cKDTree | None = None) -> np.ndarray:
    """Patch label per sample: smooth regions bounded by sharp edges (deterministic).

    ``tree``: a cKDTree over ``samples.points`` to reuse."""
    pairs = (tree or cKDTree(samples.points)).query_pairs(2.0 * samples.spacing_mm, output_type="ndarray")
    if len(pairs):
        dot = np.einsum("ij,ij->i", samples.normals[pairs[:, 0]], samples.normals[pairs[:, 1]])
        pairs = pairs[dot > math.cos(math.radians(angle_deg))]
    n = len(samples)
    g = sp.coo_matrix((np.ones(len(pairs)), (pairs[:, 0], pairs[:, 1])), shape=(n, n)) if len(pairs) else sp.coo_matrix((n, n))
    _, lab = connected_components(g, directed=False)
    # Renumber by size (largest first), ties by first sample: stable across runs.
    sizes = np.bincount(lab)
    first = np.full(len(sizes), n)
    np.minimum.at(first, lab, np.arange(n))
    order = np.lexsort((first, -sizes))
    remap = np.empty_like(order)
    remap[order] = np.arange(len(order))
    return remap[lab]
