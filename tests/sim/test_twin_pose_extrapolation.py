"""The pose warp's observability gate: known geometry, no rendering (milliseconds)."""

import numpy as np

from imgpipe.core import residual as rs

K = np.array([[12133.3, 0.0, 3119.5], [0.0, 12133.3, 2079.5], [0.0, 0.0, 1.0]])  # the demo camera, px
T = np.eye(4)  # part frame = camera frame, mm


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


def test_a_flat_measured_face_leaves_a_near_surface_unpinned():
    # Region 7 of the CAD demo: the root block's flat face at 300 mm measured, the blade's tip
    # 110 mm nearer (far out of focus) not. A sideways shift of the camera paired with the tilt
    # that keeps the face in place moves the blade: the measurements cannot see it.
    face = _patch(300, -40, 40, -25, 25)
    blade = _patch(190, -10, 10, -5, 5)
    region = np.vstack([face, blade[np.arange(len(blade)) % 2 == 0]])  # ~1/3 of the region on the blade
    assert (_shift_px(face, 0.08, 0.08 / 300).max() < 0.05) and (_shift_px(blade, 0.08, 0.08 / 300).min() > 1.5)
    ext = rs.pose_extrapolation_px(K, T, face, region, 0.1)
    assert ext > 2.0, ext
    assert rs.residual_problem(rs.ResidualField(np.zeros((4, 4, 2), np.float32), (1, 0, 1, 0), 5.0, 0.3, 0.8,
                                                extrapolation_px=ext)) is not None


def test_measured_depth_pins_the_pose_down():
    # The same region with the blade measured too: a pose change within the noise moves no
    # region point by much more than the noise.
    face = _patch(300, -40, 40, -25, 25)
    blade = _patch(190, -10, 10, -5, 5)
    region = np.vstack([face, blade])
    ext = rs.pose_extrapolation_px(K, T, region, region, 0.1)
    assert ext < 0.3, ext
    assert rs.residual_problem(rs.ResidualField(np.zeros((4, 4, 2), np.float32), (1, 0, 1, 0), 5.0, 0.3, 0.8,
                                                extrapolation_px=ext)) is None
    # It scales with the noise, and too few measurements give no answer (the gate then refuses).
    assert abs(rs.pose_extrapolation_px(K, T, region, region, 0.2) - 2 * ext) < 1e-6 * ext
    assert np.isnan(rs.pose_extrapolation_px(K, T, region[:5], region, 0.1))
    assert "pinned down" in rs.residual_problem(rs.ResidualField(np.zeros((4, 4, 2), np.float32), (1, 0, 1, 0), 5.0,
                                                                 0.3, 0.8, extrapolation_px=float("nan")))
