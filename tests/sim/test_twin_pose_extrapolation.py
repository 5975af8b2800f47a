"""The pose warp's observability gate (:func:`imgpipe.core.residual.pose_uncertainty_px`): known
geometry, no rendering (milliseconds)."""

import cv2
import numpy as np

from imgpipe.core import residual as rs

K = np.array([[12133.3, 0.0, 3119.5], [0.0, 12133.3, 2079.5], [0.0, 0.0, 1.0]])  # the demo camera, px
T = np.eye(4)  # part frame = camera frame, mm
NOISE_PX = 0.3  # the patches' typical deviation from the fitted pose, px


def _patch(z_mm, x0, x1, y0, y1, n=30):
    x, y = np.meshgrid(np.linspace(x0, x1, n), np.linspace(y0, y1, n))
    return np.c_[x.ravel(), y.ravel(), np.full(x.size, float(z_mm))]


def _shift_px(points, dt_mm, dtheta_rad):
    """Image motion (px) of points when the camera moves by dt_mm in y and tilts by dtheta_rad about x."""
    def proj(P):
        uv = P @ K.T
        return uv[:, :2] / uv[:, 2:3]
    c, s = np.cos(dtheta_rad), np.sin(dtheta_rad)
    R = np.array([[1, 0, 0], [0, c, -s], [0, s, c]])
    return np.linalg.norm(proj(points @ R.T + [0, dt_mm, 0]) - proj(points), axis=1)


def _covariance(measured, every=7):
    """The pose's covariance (rvec rad, tvec mm) from point measurements with NOISE_PX each (one per
    ``every`` points: ~130 to ~170, like the patches of a mask): sigma^2 (J^T J)^-1."""
    P = np.ascontiguousarray(measured[::every], np.float64)
    J = cv2.projectPoints(P, np.zeros(3), np.zeros(3), K, None)[1][:, :6]
    return NOISE_PX**2 * np.linalg.inv(J.T @ J)


def _field(ext):
    return rs.ResidualField(np.zeros((4, 4, 2), np.float32), (1, 0, 1, 0), 5.0, 0.3, 0.8, extrapolation_px=ext)


def test_a_flat_measured_face_leaves_a_near_surface_unpinned():
    # Region 7 of the CAD demo: the root block's flat face at 300 mm measured, the blade's tip
    # 110 mm nearer (far out of focus) not. A sideways shift of the camera paired with the tilt
    # that keeps the face in place moves the blade: the measurements cannot see it.
    face = _patch(300, -40, 40, -25, 25)
    blade = _patch(190, -10, 10, -5, 5)
    region = np.vstack([face, blade[np.arange(len(blade)) % 2 == 0]])  # ~1/3 of the region on the blade
    assert (_shift_px(face, 0.08, 0.08 / 300).max() < 0.05) and (_shift_px(blade, 0.08, 0.08 / 300).min() > 1.5)
    cov = _covariance(face)
    ext = rs.pose_uncertainty_px(K, np.eye(3), T, region, cov)
    limit = rs.ResidualOptions().max_extrapolation_px
    assert ext > 2 * limit, ext
    assert rs.pose_uncertainty_px(K, np.eye(3), T, face, cov) < 0.5 * limit  # the face itself is pinned
    assert "pinned down" in rs.residual_problem(_field(ext))


def test_measured_depth_pins_the_pose_down():
    # The same region with the blade measured too: the pose's uncertainty moves no region point
    # by much, and the gate passes.
    face = _patch(300, -40, 40, -25, 25)
    blade = _patch(190, -10, 10, -5, 5)
    region = np.vstack([face, blade])
    cov = _covariance(region)
    ext = rs.pose_uncertainty_px(K, np.eye(3), T, region, cov)
    assert ext < 0.25 * rs.ResidualOptions().max_extrapolation_px, ext
    assert rs.residual_problem(_field(ext)) is None
    # It scales with the noise; no region points give no answer, an unbounded covariance an infinite one,
    # and the gate refuses both.
    assert abs(rs.pose_uncertainty_px(K, np.eye(3), T, region, 4 * cov) - 2 * ext) < 1e-6 * ext
    assert np.isnan(rs.pose_uncertainty_px(K, np.eye(3), T, region[:0], cov))
    assert rs.pose_uncertainty_px(K, np.eye(3), T, region, np.full((6, 6), np.inf)) == float("inf")
    assert "pinned down" in rs.residual_problem(_field(float("nan")))
    assert "pinned down" in rs.residual_problem(_field(float("inf")))
