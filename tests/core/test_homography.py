"""The one homography-on-points function against its definition and known transforms."""

import numpy as np

from imgpipe.core.homography import apply_homography


def _quotient(H, p):
    with np.errstate(divide="ignore", invalid="ignore"):
        return (p @ H[:2, :2].T + H[:2, 2]) / (p @ H[2, :2] + H[2, 2])[:, None]


def test_a_known_similarity_moves_points_where_it_should():
    a = np.deg2rad(30.0)
    H = np.array([[2 * np.cos(a), -2 * np.sin(a), 10.0], [2 * np.sin(a), 2 * np.cos(a), -5.0], [0, 0, 1]])
    p = np.array([[0.0, 0.0], [1.0, 0.0], [0.0, 3.0]])
    want = np.array([[10.0, -5.0], [10 + 2 * np.cos(a), -5 + 2 * np.sin(a)], [10 - 6 * np.sin(a), -5 + 6 * np.cos(a)]])
    np.testing.assert_allclose(apply_homography(H, p), want, atol=1e-12)


def test_projective_points_equal_the_quotient_to_double_precision():
    rng = np.random.default_rng(3)
    H = np.array([[1.01, 0.02, 3.0], [-0.01, 0.99, 4.0], [2e-5, -1e-5, 1.0]])
    p = rng.uniform(-100, 6300, (200_000, 2))
    got = apply_homography(H, p)
    np.testing.assert_allclose(got, _quotient(H, p), rtol=1e-12, atol=1e-9)
    # and the inverse brings them back
    np.testing.assert_allclose(apply_homography(np.linalg.inv(H), got), p, atol=1e-7)


def test_points_opencv_cannot_map_are_the_quotient_too_not_zero():
    H = np.array([[1.0, 0.0, 3.0], [0.0, 1.0, 4.0], [1e-3, 2e-3, 1.0]])
    p = np.array([[np.nan, 3.0], [-1000.0, 0.0], [-1000.0, 1e-5], [0.0, 0.0], [-3.0, -4.0]])
    got = apply_homography(H, p)
    want = _quotient(H, p)
    assert np.isnan(got[0]).all()
    assert np.isinf(got[1]).all()  # on the line at infinity
    assert abs(got[2, 0]) > 1e6 and np.isfinite(got[2]).all()  # w below float epsilon: OpenCV's 0, numpy's large
    np.testing.assert_allclose(got[2:], want[2:], rtol=1e-12)
    np.testing.assert_array_equal(got[4], [0.0, 0.0])  # a true zero stays zero
    assert apply_homography(H, np.zeros((0, 2))).shape == (0, 2)
