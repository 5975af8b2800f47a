"""Registration's true error against geometry with a known answer (no renderer needed)."""

import cv2
import numpy as np
import pytest

from imgpipe.core import true_error as te

W, H = 640, 480
K = np.array([[1200.0, 0, (W - 1) / 2], [0, 1200.0, (H - 1) / 2], [0, 0, 1]])


def _pose(rvec, t):
    T = np.eye(4)
    T[:3, :3] = cv2.Rodrigues(np.asarray(rvec, float))[0]
    T[:3, 3] = t
    return T


def _plane_depth(K, T, px, n_part, d_part):
    """Depth (mm along the axis) of the plane n.P = d (part frame) behind pixels px of a camera T."""
    R, t = T[:3, :3], T[:3, 3]
    n_cam = R @ n_part
    d_cam = d_part + n_cam @ t  # n_cam . X = d_cam in the camera frame
    ray = np.c_[px, np.ones(len(px))] @ np.linalg.inv(K).T
    return d_cam / (ray @ n_cam)


def test_planar_scene_the_exact_homography_has_no_error():
    n, d = np.array([0.2, -0.1, 1.0]) / np.linalg.norm([0.2, -0.1, 1.0]), 5.0
    T_cal = _pose([0.05, -0.08, 0.02], [3.0, -4.0, 300.0])
    T_shot = _pose([0.01, 0.02, 0.015], [1.5, 1.0, -0.4]) @ T_cal  # a repeatability miss
    _, px = te.grid_points((W, H), 4)
    z = _plane_depth(K, T_cal, px, n, d)
    # The plane-induced homography shot -> calibration, from four exact correspondences.
    s, valid = te.true_correspondence(px, z, K, T_cal, K, T_shot)
    assert valid.all()
    idx = [0, W // 4 - 1, len(px) - W // 4, len(px) - 1]
    H_true = cv2.getPerspectiveTransform(s[idx].astype(np.float32), px[idx].astype(np.float32))
    e = te.true_error(H_true, px, z, K, T_cal, K, T_shot)
    assert e.n == len(px) and e.max_px < 1e-3  # float32 corners in getPerspectiveTransform
    # ... and identity (ignoring the miss) does not: the miss is several px.
    assert te.true_error(np.eye(3), px, z, K, T_cal, K, T_shot).mean_px > 3.0


def test_a_translated_camera_gives_the_known_shift():
    Z, tx = 300.0, 1.5  # fronto-parallel plane at 300 mm; the shot camera moved 1.5 mm along x
    T_cal = _pose([0, 0, 0], [0, 0, Z])
    T_shot = _pose([0, 0, 0], [-tx, 0, 0]) @ T_cal  # camera +x: the scene moves -x in the camera
    _, px = te.grid_points((W, H), 8)
    z = np.full(len(px), Z)
    e = te.true_error(np.eye(3), px, z, K, T_cal, K, T_shot)
    shift = K[0, 0] * tx / Z  # 6 px
    assert e.mean_px == pytest.approx(shift, rel=1e-9) and e.p95_px == pytest.approx(shift, rel=1e-9)
    # The matching translation is exact; a dense residual of that shift corrects identity as well.
    Ht = np.array([[1, 0, shift], [0, 1, 0], [0, 0, 1.0]])
    assert te.true_error(Ht, px, z, K, T_cal, K, T_shot).max_px < 1e-9
    f = np.tile([-shift, 0.0], (len(px), 1))
    assert te.true_error(np.eye(3), px, z, K, T_cal, K, T_shot, residual_px=f).max_px < 1e-9
    # Two depths: the near half shifts twice as far (parallax), which no homography fixes.
    z2 = np.where(px[:, 0] < W / 2, Z / 2, Z)
    e2 = te.true_error(Ht, px, z2, K, T_cal, K, T_shot)
    assert e2.max_px == pytest.approx(shift, rel=1e-9) and e2.errors.min() < 1e-9


def test_points_without_surface_are_left_out_and_bad_input_is_refused():
    T = _pose([0, 0, 0], [0, 0, 300.0])
    px = np.array([[10.0, 10.0], [20.0, 20.0], [30.0, 30.0]])
    e = te.true_error(np.eye(3), px, np.array([300.0, 0.0, np.nan]), K, T, K, T)
    assert e.n == 1 and e.mean_px < 1e-9
    with pytest.raises(ValueError, match="same length"):
        te.true_error(np.eye(3), px, np.ones(2), K, T, K, T)
    with pytest.raises(ValueError, match="finite 3x3"):
        te.true_error(np.full((3, 3), np.nan), px, np.ones(3), K, T, K, T)
    assert np.isnan(te.true_error(np.eye(3), px, np.zeros(3), K, T, K, T).p95_px)


def test_grid_intrinsics_put_render_pixels_on_full_resolution_pixels():
    (gw, gh), px = te.grid_points((W, H), 8)
    assert (gw, gh) == (80, 60) and px[gw + 1].tolist() == [8.0, 8.0]
    Kg = te.grid_intrinsics(K, 8)
    P = np.array([[12.0, -7.0, 300.0]])
    full = (P @ K.T)[0, :2] / P[0, 2]
    grid = (P @ Kg.T)[0, :2] / P[0, 2]
    np.testing.assert_allclose(grid * 8, full, atol=1e-9)
