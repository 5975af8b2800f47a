"""The residual correction beyond the homography, checked against the twin's truth on a rendered curved pair."""

import cv2
import numpy as np
import pytest

from imgpipe import sim
from imgpipe.config import Limits
from imgpipe.core import register as reg
from imgpipe.core import residual as rs
from imgpipe.core import true_error as te
from imgpipe.core.output import output_geometry, render_output

pytest.importorskip("moderngl")
try:  # like the browser test without Chromium: skip, saying what to install (scripts/setup.sh does, as root)
    sim.renderer_info()
except sim.RendererUnavailable as _e:
    pytest.skip(str(_e), allow_module_level=True)

W, H = 1560, 1040  # "full resolution" of this test: a quarter of the Canon's
S = 0.5  # the work scale (as process.py's refinement image)


@pytest.fixture(scope="module")
def pair():
    surf = sim.surface_mesh(sim.make_vane(sim.VaneParams(n_chord=64, n_span=32)))
    K = sim.intrinsics(size=(W, H))
    T0 = sim.look_at([-200.0, -220.0, 100.0], [0, 0, 80.0])  # oblique: depth spans ~50 mm
    d = np.eye(4)
    d[:3, :3] = cv2.Rodrigues(np.radians([0.15, -0.15, 2.0]))[0]
    d[:3, 3] = [6.0, -5.0, 1.0]  # ~4x the default repeatability: parallax of a few px at this size
    T1 = np.linalg.inv(d) @ T0
    r0 = sim.render(surf, K, T0, (W, H), options=sim.RenderOptions(noise_seed=1))
    r1 = sim.render(surf, K, T1, (W, H), options=sim.RenderOptions(noise_seed=2))
    small = lambda im: cv2.resize(im, (round(W * S), round(H * S)), interpolation=cv2.INTER_AREA)  # noqa: E731
    cal, shot = small(r0.image), small(r1.image)
    fit = reg.register(shot, reg.prepare_reference(cal, scale=S, full_size=(W, H)), scale=S, limits=Limits())
    assert fit.ok, fit.reason
    g = sim.render_geometry(surf, rs.scaled_intrinsics(K, (S, S)), T0, cal.shape[1::-1])
    yy, xx = np.mgrid[0 : cal.shape[0], 0 : cal.shape[1]]
    circle = np.hypot((xx + 0.5) / S - 0.5 - (W - 1) / 2, (yy + 0.5) / S - 0.5 - (H - 1) / 2) < 0.47 * H
    step = 4
    (gw, gh), px = te.grid_points((W, H), step)
    gg = sim.render_geometry(surf, te.grid_intrinsics(K, step), T0, (gw, gh))
    inside = gg.mask.ravel() & (np.hypot(px[:, 0] - (W - 1) / 2, px[:, 1] - (H - 1) / 2) < 0.47 * H)
    return dict(K=K, T0=T0, T1=T1, cal=cal, shot=shot, fit=fit, mask=circle & g.mask,
                points=np.where(g.mask[..., None], g.point, np.nan), px=px[inside], depth=gg.depth.ravel()[inside])


def _err(p, field=None):
    f = None if field is None else field.at(p["px"])
    return te.true_error(p["fit"].matrix, p["px"], p["depth"], p["K"], p["T0"], p["K"], p["T1"], residual_px=f)


def test_the_pose_warp_brings_the_true_error_under_a_pixel(pair):
    p = pair
    e_h = _err(p)
    field, T_fit = rs.residual_from_pose(p["shot"], p["cal"], p["fit"].matrix, p["mask"], p["points"], p["K"], p["T0"],
                                         shot_scale=(S, S), calibration_scale=(S, S))
    e_c = _err(p, field)
    assert e_h.p95_px > 1.5, e_h  # the homography alone is not enough on this region
    assert e_c.p95_px < 0.5 * e_h.p95_px and e_c.p95_px < 1.0, (e_h, e_c)
    assert rs.residual_problem(field) is None
    # The fitted pose is the shot's true pose (mm).
    assert np.abs(T_fit[:3, 3] - p["T1"][:3, 3]).max() < 0.5


def test_the_pose_warp_beats_the_free_flow_field(pair):
    # Why the pipeline uses the pose warp: measured, the smoothed free flow does not bring the
    # p95 down (noise, glare, edges), while six pose numbers explain the whole field.
    p = pair
    flow = rs.estimate_residual(p["shot"], p["cal"], p["fit"].matrix, p["mask"], shot_scale=(S, S), calibration_scale=(S, S))
    pose, _ = rs.residual_from_pose(p["shot"], p["cal"], p["fit"].matrix, p["mask"], p["points"], p["K"], p["T0"],
                                    shot_scale=(S, S), calibration_scale=(S, S))
    assert _err(p, pose).p95_px < 0.5 * _err(p, flow).p95_px


def test_gates_refuse_a_field_that_is_too_large_rough_or_unsupported(pair):
    z = np.zeros((4, 4, 2), np.float32)
    g = (1.0, 0.0, 1.0, 0.0)
    o = rs.ResidualOptions()
    assert rs.residual_problem(rs.ResidualField(z, g, 10.0, 0.5, 0.9), o) is None
    assert "too large" in rs.residual_problem(rs.ResidualField(z, g, o.max_px + 1, 0.5, 0.9), o)
    assert "not smooth" in rs.residual_problem(rs.ResidualField(z, g, 10.0, o.max_roughness_px + 1, 0.9), o)
    assert "measurable" in rs.residual_problem(rs.ResidualField(z, g, 10.0, 0.5, o.min_support / 2), o)
    # A shot of something else (the calibration image mirrored) under the fitted matrix: refused.
    p = pair
    wrong = np.ascontiguousarray(p["shot"][:, ::-1])
    field, _ = rs.residual_from_pose(wrong, p["cal"], p["fit"].matrix, p["mask"], p["points"], p["K"], p["T0"],
                                     shot_scale=(S, S), calibration_scale=(S, S))
    assert rs.residual_problem(field) is not None


def test_the_corrected_output_warp_with_no_field_is_the_plain_one(pair):
    p = pair
    geom = output_geometry(cv2.resize(p["mask"].astype(np.uint8), (W, H), interpolation=cv2.INTER_NEAREST) > 0,
                           size=(200, 200))
    zero = rs.ResidualField(np.zeros(p["cal"].shape[:2] + (2,), np.float32), (S, 0.5 * S - 0.5, S, 0.5 * S - 0.5), 0, 0, 1)
    a = render_output(p["shot"], p["fit"].matrix, geom, reduction=2)
    b = rs.render_output_residual(p["shot"], p["fit"].matrix, zero, geom, reduction=2)
    assert np.abs(a.astype(int) - b.astype(int)).mean() < 1.0
    # A uniform field of (+3, 0) px takes each output pixel from 3 calibration px further right.
    shift = rs.ResidualField(np.tile(np.float32([3.0, 0.0]), p["cal"].shape[:2] + (1,)), zero.grid, 3, 0, 1)
    c = rs.render_output_residual(p["shot"], np.array([[1, 0, 3.0], [0, 1, 0], [0, 0, 1]]) @ p["fit"].matrix, shift, geom,
                                  reduction=2)
    assert np.abs(a.astype(int) - c.astype(int)).mean() < 1.0


@pytest.fixture(scope="module")
def two_parts():
    """The oblique pair again, but the shot sees another physical part of the design: its own share
    of the grain (0.1, the twin's default), another than the calibration part's."""
    surf = sim.surface_mesh(sim.make_vane(sim.VaneParams(n_chord=64, n_span=32)))
    K = sim.intrinsics(size=(W, H))
    T0 = sim.look_at([-200.0, -220.0, 100.0], [0, 0, 80.0])
    d = np.eye(4)
    d[:3, :3] = cv2.Rodrigues(np.radians([0.15, -0.15, 2.0]))[0]
    d[:3, 3] = [6.0, -5.0, 1.0]
    T1 = np.linalg.inv(d) @ T0
    part = lambda own, noise: sim.RenderOptions(noise_seed=noise, individual_seed=own, individual_share=0.1)  # noqa: E731
    r0 = sim.render(surf, K, T0, (W, H), options=part(11, 1))
    r1 = sim.render(surf, K, T1, (W, H), options=part(12, 2))
    small = lambda im: cv2.resize(im, (round(W * S), round(H * S)), interpolation=cv2.INTER_AREA)  # noqa: E731
    cal, shot = small(r0.image), small(r1.image)
    fit = reg.register(shot, reg.prepare_reference(cal, scale=S, full_size=(W, H)), scale=S, limits=Limits())
    assert fit.ok, fit.reason
    g = sim.render_geometry(surf, rs.scaled_intrinsics(K, (S, S)), T0, cal.shape[1::-1])
    yy, xx = np.mgrid[0 : cal.shape[0], 0 : cal.shape[1]]
    circle = np.hypot((xx + 0.5) / S - 0.5 - (W - 1) / 2, (yy + 0.5) / S - 0.5 - (H - 1) / 2) < 0.47 * H
    (gw, gh), px = te.grid_points((W, H), 4)
    gg = sim.render_geometry(surf, te.grid_intrinsics(K, 4), T0, (gw, gh))
    inside = gg.mask.ravel() & (np.hypot(px[:, 0] - (W - 1) / 2, px[:, 1] - (H - 1) / 2) < 0.47 * H)
    return dict(K=K, T0=T0, T1=T1, cal=cal, shot=shot, fit=fit, mask=circle & g.mask,
                points=np.where(g.mask[..., None], g.point, np.nan), px=px[inside], depth=gg.depth.ravel()[inside])


def test_the_pose_warp_holds_across_two_parts_of_one_design(two_parts):
    # Issue 30: the calibration part and the production part share the design's grain, not their own.
    # A dense flow between them followed the part's own grain (refused, or off by px); the patches
    # the pose is fitted to are carried by what the parts share.
    p = two_parts
    e_h = _err(p)
    field, T_fit = rs.residual_from_pose(p["shot"], p["cal"], p["fit"].matrix, p["mask"], p["points"], p["K"], p["T0"],
                                         shot_scale=(S, S), calibration_scale=(S, S))
    e_c = _err(p, field)
    assert e_h.p95_px > 1.5, e_h
    assert e_c.p95_px < 0.5, (e_h, e_c)
    assert rs.residual_problem(field) is None, rs.residual_problem(field)
    assert np.abs(T_fit[:3, 3] - p["T1"][:3, 3]).max() < 0.5


def test_a_shot_whose_patches_are_not_found_is_refused_as_unmeasurable_not_as_nan(pair):
    # Region 4 of the full-size demo once read "p95 deviation nan px > 3 px": no patch found, and the
    # support was the mask's measurable share. A shot with nothing in it: no patch is found.
    p = pair
    blank = np.zeros_like(p["shot"])
    field, _ = rs.residual_from_pose(blank, p["cal"], p["fit"].matrix, p["mask"], p["points"], p["K"], p["T0"],
                                     shot_scale=(S, S), calibration_scale=(S, S))
    assert "measurable" in rs.residual_problem(field), rs.residual_problem(field)
