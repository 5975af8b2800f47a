"""The planner refuses thin-edge views: a footprint that holds too little textured surface in the mask's depth band,
or only a narrow strip of it (:func:`imgpipe.plan.coverage.footprint_support`, ``CoverParams.min_support_share`` and
``min_support_minor_mm``), does not register."""

from __future__ import annotations

import math

import numpy as np
import pytest
import shapes
import trimesh

from imgpipe.geometry.camera import CameraModel
from imgpipe.plan import plan_mesh
from imgpipe.plan.cover import THIN_EDGE_BARS, CoverParams
from imgpipe.plan.coverage import footprint_support, mask_depth_band
from imgpipe.plan.sample import poisson_disk

CAM = CameraModel()
BAR, BAR_MM = THIN_EDGE_BARS  # what a cell's plan refuses below (plan_for_cell)


def _thin(res):
    """Per planned view: refused by the thin-edge check."""
    share, minor = footprint_support(res.samples, res.views.positions, res.views.directions, res.camera)
    return (share < BAR) | (minor < BAR_MM)


def _plate_samples(thickness_mm: float = 10.0):
    """A 400 x 400 mm plate, ``thickness_mm`` thick, finely sampled (4 mm^2 per sample), centred at the origin."""
    return poisson_disk(trimesh.creation.box(extents=(400.0, 400.0, thickness_mm)), 4.0, seed=0)


def test_footprint_support_is_the_share_and_the_spread_of_the_surface_in_the_footprint():
    s = _plate_samples()
    R, f = CAM.usable_radius_mm, CAM.focus_mm
    # Square-on to the broad face: the plate fills the footprint, a disc of radius R (1-sigma across it R / 2).
    share, minor = footprint_support(s, np.array([[0.0, 0.0, 5.0 + f]]), np.array([[0.0, 0.0, -1.0]]), CAM)
    assert share[0] == pytest.approx(1.0, abs=0.05)
    assert minor[0] == pytest.approx(R / 2, rel=0.08)
    # Square-on to the 10 mm edge face: a strip 10 mm wide across the circle (1-sigma 10 / sqrt(12) mm across it);
    # the broad faces are edge-on.
    share, minor = footprint_support(s, np.array([[200.0 + f, 0.0, 0.0]]), np.array([[-1.0, 0.0, 0.0]]), CAM)
    assert share[0] == pytest.approx(2 * R * 10.0 / CAM.usable_area_mm2, rel=0.15)
    assert minor[0] == pytest.approx(10.0 / math.sqrt(12), rel=0.25)
    assert share[0] < BAR or minor[0] < BAR_MM
    # Tilted 45 deg from the edge's normal toward the top face: the broad face fills about half the circle.
    d = np.array([[-1.0, 0.0, -1.0]]) / math.sqrt(2)
    share, minor = footprint_support(s, np.array([[200.0, 0.0, 0.0]]) - f * d, d, CAM)
    assert share[0] > 0.3 and minor[0] > BAR_MM
    # Out of the mask's depth band: nothing.
    near, far = mask_depth_band(CAM)
    share, minor = footprint_support(s, np.array([[0.0, 0.0, 5.0 + far + 40.0]]), np.array([[0.0, 0.0, -1.0]]), CAM)
    assert share[0] == 0.0 and minor[0] == 0.0


@pytest.mark.parametrize("mesh", [shapes.disc(thickness_mm=2.0, radius_mm=60.0, sections=64),
                                  shapes.l_bracket(length_mm=120.0, base_mm=80.0, height_mm=80.0, thickness_mm=3.0)],
                         ids=["thin-disc", "thin-l-bracket"])
def test_no_planned_view_looks_at_a_thin_edge_alone(mesh):
    def plan(bar, bar_mm):
        return plan_mesh(mesh, seed=0, area_per_sample_mm2=25.0,
                         params=CoverParams(min_support_share=bar, min_support_minor_mm=bar_mm))

    off, on = plan(0.0, 0.0), plan(BAR, BAR_MM)
    # Without the check the plan takes views of the rim alone (the test can fail) ...
    assert _thin(off).any()
    # ... with it, none, and the rim is still covered by views that see a broad face too.
    assert not _thin(on).any()
    assert on.views.n_thin > 0 and on.info["thin_edge_candidates"] == on.views.n_thin
    assert on.coverage >= off.coverage - 0.01


def test_footprint_support_leaves_out_what_mirrors_the_light():
    s = _plate_samples()
    p, d = np.array([[0.0, 0.0, 5.0 + CAM.focus_mm]]), np.array([[0.0, 0.0, -1.0]])
    # A panel straight behind the camera, 5 deg in radius: the plate mirrors it where the ray to the camera
    # is within 5 deg of the plate's normal, a disc of radius standoff x tan(5 deg).
    share, _ = footprint_support(s, p, d, CAM, light_dirs=np.array([[0.0, 0.0, 1.0]]), light_cos=np.array([math.cos(math.radians(5))]))
    r_glare = CAM.focus_mm * math.tan(math.radians(5))
    assert share[0] == pytest.approx(1.0 - (r_glare / CAM.usable_radius_mm) ** 2, abs=0.05)
    # The panel at 60 deg off the axis: no sample mirrors it.
    off = np.array([[math.sin(math.radians(60)), 0.0, math.cos(math.radians(60))]])
    share, _ = footprint_support(s, p, d, CAM, light_dirs=off, light_cos=np.array([math.cos(math.radians(10))]))
    assert share[0] == pytest.approx(1.0, abs=0.05)
    # A panel filling the hemisphere: nothing left.
    share, minor = footprint_support(s, p, d, CAM, light_dirs=np.array([[0.0, 0.0, 1.0]]), light_cos=np.array([0.0]))
    assert share[0] == 0.0 and minor[0] == 0.0
