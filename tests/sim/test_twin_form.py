"""Issue 30 item 2: each physical part of the design has its own form within a tolerance
(``[sim_camera] form_tolerance_mm``), seeded per part; the calibration part is one of them. The
truth knows each part's form, so registration's true error compares like with like (the same
material point on two parts), and the defect masks land where that part has its defects."""

from __future__ import annotations

import json

import numpy as np
import pytest

from imgpipe.camera import ShotView
from imgpipe.camera.sim import SimCamera, variation
from imgpipe.config import CameraSettings, ConfigError, SimCameraOptions, load_cell, load_workspace_cell
from imgpipe.core import true_error
from simcell import one_view_twin_ws, twin_renderer

W, H = 480, 320
EYE, TARGET = np.array([-40.0, -304.0, 85.0]), np.array([0.0, 0.0, 80.0])  # part frame, mm
TOL = 0.05


@pytest.fixture(scope="module")
def twin():
    sim = twin_renderer()
    surf = sim.surface_mesh(sim.make_vane(sim.VaneParams(n_chord=48, n_span=24)))
    return sim, surf


def _camera_points(T, P):
    return P @ T[:3, :3].T + T[:3, 3]


def test_a_form_stays_within_its_tolerance_and_two_parts_differ():
    from imgpipe import sim

    mesh = sim.make_vane(sim.VaneParams(n_chord=48, n_span=24))
    d = [sim.Form(seed, TOL).displacement(mesh.vertices) for seed in (1, 2, 3)]
    for x in d:
        assert np.abs(x).max() <= TOL + 1e-12
        assert 0.2 * TOL < x.std() < 0.5 * TOL, x.std()  # a third of the tolerance, rms
    assert np.abs(d[0] - d[1]).max() > 0.5 * TOL
    np.testing.assert_array_equal(sim.Form(1, TOL).displacement(mesh.vertices), d[0])  # seeded
    with pytest.raises(ValueError):
        sim.Form(1, -0.01)


def test_the_rendered_depth_is_the_design_moved_by_the_parts_form(twin):
    """Two parts at one pose: each one's depth is its material point moved by its own form (to
    float precision), the two differ by up to twice the tolerance along the view, and the
    design's render is untouched by a zero tolerance."""
    sim, surf = twin
    K, T = sim.intrinsics(size=(W, H)), sim.look_at(EYE, TARGET)
    g0 = sim.render_geometry(surf, K, T, (W, H))
    geo = {}
    for seed in (1, 2):
        form = sim.Form(seed, TOL)
        g = geo[seed] = sim.render_geometry(sim.vary_form(surf, form), K, T, (W, H), faces=True)
        on = g.mask
        P = g.point[on].astype(float)
        predicted = _camera_points(T, P + sim.form_offset(surf, form, P, g.face[on]))[:, 2]
        assert np.abs(predicted - g.depth[on]).max() < 1e-3  # mm
        # The same prediction without the faces (nearest triangle) agrees.
        idx = np.flatnonzero(on.ravel())[::50]
        slow = sim.form_offset(surf, form, g.point.reshape(-1, 3)[idx])
        np.testing.assert_allclose(slow, sim.form_offset(surf, form, g.point.reshape(-1, 3)[idx], g.face.ravel()[idx]),
                                   atol=1e-5)
    both = g0.mask & geo[1].mask & geo[2].mask
    for g in geo.values():
        dz = np.abs(g.depth - g0.depth)[both]
        assert 0.005 < float(np.median(dz)) < TOL and dz.max() > 0.3 * TOL
    assert np.abs(geo[1].depth - geo[2].depth)[both].std() > 0.2 * TOL
    assert sim.vary_form(surf, sim.Form(1, 0.0)) is surf
    np.testing.assert_array_equal(sim.render_geometry(sim.vary_form(surf, None), K, T, (W, H)).depth, g0.depth)


def test_the_true_correspondence_between_two_parts_follows_their_forms(twin):
    """The truth of the registration: a calibration pixel's material point on the calibration part
    is where the shot's part (another form, another pose) shows the same material point. Without
    the forms' offset the correspondence is off by about the form's parallax."""
    sim, surf = twin
    K = sim.intrinsics(size=(W, H))
    T_cal = sim.look_at(EYE, TARGET)
    T_shot = sim.look_at(EYE + [6.0, -3.0, 4.0], TARGET + [1.0, 0.0, -1.0])
    f_cal, f_shot = sim.Form(11, 0.3), sim.Form(12, 0.3)  # a large tolerance: the effect stands out of the px grid
    gc = sim.render_geometry(sim.vary_form(surf, f_cal), K, T_cal, (W, H), faces=True)
    gs = sim.render_geometry(sim.vary_form(surf, f_shot), K, T_shot, (W, H), faces=True)
    vs, us = np.nonzero(gc.mask)
    pick = slice(None, None, 37)
    px = np.c_[us, vs][pick].astype(float)
    m = gc.point[vs, us][pick].astype(float)
    faces = gc.face[vs, us][pick]
    offset = sim.form_offset(surf, f_shot, m, faces) - sim.form_offset(surf, f_cal, m, faces)
    errs = {}
    for name, off in (("with", offset), ("without", None)):
        s, valid = true_error.true_correspondence(px, gc.depth[vs, us][pick], K, T_cal, K, T_shot, off)
        ij = np.rint(s).astype(int)
        ok = valid & (ij[:, 0] >= 0) & (ij[:, 0] < W) & (ij[:, 1] >= 0) & (ij[:, 1] < H)
        ok &= gs.mask[np.clip(ij[:, 1], 0, H - 1), np.clip(ij[:, 0], 0, W - 1)]
        # The shot's material point at the predicted px (bilinear) against the calibration's.
        from scipy.ndimage import map_coordinates

        got = np.stack([map_coordinates(gs.point[..., k], [s[ok, 1], s[ok, 0]], order=1) for k in range(3)], axis=1)
        errs[name] = np.linalg.norm(got - m[ok], axis=1)
        # Stay away from silhouettes and creases, where bilinear interpolation mixes surfaces.
        errs[name] = errs[name][errs[name] < 2.0]
    mm_per_px = EYE[1] * -1 / K[0, 0]
    assert np.median(errs["with"]) < 0.25 * mm_per_px, np.median(errs["with"])
    assert np.median(errs["without"]) > 2 * np.median(errs["with"]), (np.median(errs["without"]), np.median(errs["with"]))


def test_each_specimen_draws_its_form_and_the_truth_records_it():
    o = SimCameraOptions(seed=3)
    a = variation(o, ShotView(1, 2, run="good1", attempt=1), 0)
    a2 = variation(o, ShotView(1, 5, run="good1", attempt=2), 7)  # the same part: another region, a re-shoot
    b = variation(o, ShotView(1, 2, run="good2", attempt=1), 0)
    cal = variation(o, ShotView(1, 2, run="20261224T120000Z", attempt=1, specimen="calibration"), 0)
    cal2 = variation(o, ShotView(1, 2, run="20261225T120000Z", attempt=1, specimen="calibration"), 0)
    assert a.form == a2.form and cal.form == cal2.form
    assert len({a.form, b.form, cal.form}) == 3 and a.form.tolerance_mm == TOL
    assert a.record()["form"] == {"seed": a.form_seed, "tolerance_mm": TOL}
    flat = variation(SimCameraOptions(seed=3, form_tolerance_mm=0.0), ShotView(1, 2, run="good1", attempt=1), 0)
    assert flat.form is None and "form" not in flat.record()
    assert variation(o, ShotView(1, 2), 0).form is None  # outside a run: the design, as before


def test_truth_form_reads_the_record_and_refuses_a_bad_one():
    from imgpipe import sim

    assert sim.truth_form({"visit": {"run": "a"}}) is None and sim.truth_form({}) is None
    assert sim.truth_form({"visit": {"form": {"seed": 4, "tolerance_mm": 0.05}}}) == sim.Form(4, 0.05)
    for bad in ({"seed": 4}, {"seed": "4", "tolerance_mm": 0.05}, {"seed": 4, "tolerance_mm": 5.0},
                {"seed": 4, "tolerance_mm": float("nan")}):
        with pytest.raises(ValueError, match="visit.form"):
            sim.truth_form({"visit": {"form": bad}})


@pytest.mark.parametrize("value", [-0.01, 1.5])
def test_the_form_tolerance_is_range_checked_by_name(tmp_path, value):
    (tmp_path / "cell.toml").write_text(f'camera = "sim"\nrobot = "sim"\n[sim_camera]\nform_tolerance_mm = {value}\n')
    with pytest.raises(ConfigError) as e:
        load_cell(tmp_path / "cell.toml")
    assert "sim_camera.form_tolerance_mm" in str(e.value)


def test_the_sim_camera_renders_each_runs_form_and_replays_it(twin, tmp_path):
    """Through the camera: a run's truth names its form; the same run renders the same bytes on a
    fresh camera; another run's part has another form, so its depth (its truth's surface) moves."""
    sim, _ = twin
    root = tmp_path / "ws"
    _, tcp = one_view_twin_ws(root, sim, EYE, TARGET, [500.0, 0.0, 0.0], (W, H))
    from imgpipe.workspace import Workspace

    def camera():
        ws = Workspace(root)
        cell = load_workspace_cell(ws)
        cam = SimCamera(cell.sim_camera, cell=cell, workspace=ws)
        cam.open()
        cam.apply_settings(CameraSettings())
        return cam

    def shoot(cam, out, run):
        out.mkdir(parents=True, exist_ok=True)
        s = cam.capture(out, run, view=ShotView(1, 1, tcp, tcp, run=run, attempt=1))
        return s.primary.path.read_bytes(), json.loads(sim.truth_path(s.primary.path).read_text())

    a, ta = shoot(camera(), tmp_path / "a", "good1")
    b, tb = shoot(camera(), tmp_path / "b", "good1")
    c, tc = shoot(camera(), tmp_path / "c", "good2")
    assert a == b and ta == tb
    fa, fc = sim.truth_form(ta), sim.truth_form(tc)
    assert fa.tolerance_mm == TOL and fa != fc
