"""A homography on points (:func:`imgpipe.core.homography.apply_homography`), as a ratio to numpy's
quotient ``(H p)_xy / (H p)_z`` on the same points (same run).

The pose warp maps every pixel of the calibration grid and of the oversampled output through a
homography several times per shot (a 500 x 500 output, oversampled 2x, is 10^6 points), so this is
on the path of every shot of a part with a mesh.

Run::

    pytest benchmarks/bench_homography.py --benchmark-only -p no:cacheprovider

Nothing here asserts a time; the ratio is in ``benchmark.extra_info``.
"""

from __future__ import annotations

import time

import numpy as np
import pytest

from imgpipe.core.homography import apply_homography

H = np.array([[1.004, -0.0035, 6.57], [0.013, 1.009, -9.6], [7.7e-6, 1.4e-5, 1.0]])


@pytest.fixture(scope="module")
def points():
    ys, xs = np.mgrid[0:1000, 0:1000].astype(np.float64)
    return np.stack([xs * 3.1 + 400, ys * 3.1 + 300], -1).reshape(-1, 2)


def _quotient(p):
    return (p @ H[:2, :2].T + H[:2, 2]) / (p @ H[2, :2] + H[2, 2])[:, None]


def test_apply_homography_vs_numpy_quotient(benchmark, points):
    ts = []
    for _ in range(7):  # the reference, measured now, in this run
        t = time.perf_counter()
        _quotient(points)
        ts.append(time.perf_counter() - t)
    ref = float(np.median(ts))
    out = benchmark(apply_homography, H, points)
    assert np.allclose(out, _quotient(points), rtol=1e-12, atol=1e-9)
    benchmark.extra_info.update({"numpy_quotient_s": ref, "ratio_to_numpy": benchmark.stats.stats.median / ref,
                                 "points": len(points)})
