"""Planning for glare-free surface (issue 24 item 4): in a camera-on-arm cell the tent's panel stays fixed
relative to the part, in the manual cell it stays fixed to the camera and the grip's roll moves its mirror
image; either way a sample that would mirror it into a view is not covered by that view.

Checked against geometry worked out here (a flat plate's mirror directions, the panel seen from a point),
against the twin's own light model (:func:`imgpipe.geometry.light.view_light` at each written TCP pose),
and on a part of our own (a thin curved shell), whose crown mirrors the panel of the tutorials' arm cell.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

pytest.importorskip("trimesh")

import trimesh  # noqa: E402

from imgpipe.config import cell_geometry, load_cell, load_part  # noqa: E402
from imgpipe.geometry.camera import CameraModel  # noqa: E402
from imgpipe.geometry.light import GLARE_MARGIN_DEG, PANEL_SOFT_DEG, CameraLight, Panel, camera_in_base, glare_cos, mirrors, view_light  # noqa: E402
from imgpipe.plan.cell import part_light, plan_for_cell, write_cell_plan  # noqa: E402
from imgpipe.plan.coverage import Scene, coverage_matrix  # noqa: E402
from imgpipe.plan.reach import camera_frames, part_pose_matrix  # noqa: E402
from imgpipe.plan.sample import poisson_disk  # noqa: E402
from imgpipe.plan.verify import VERIFY_MIN_SAMPLES  # noqa: E402
from imgpipe.robot import kinematics  # noqa: E402

import shapes  # noqa: E402
from simcell import arm_cell_toml, twin_renderer  # noqa: E402

SIZE = (624, 416)


def _light(centre, normal=(0.0, 0.0, -1.0), size=(300.0, 300.0)):
    from imgpipe.config.schema import LightOptions

    return LightOptions(centre_mm=centre, normal=normal, size_mm=size)


def test_the_panel_seen_from_a_point_is_the_one_each_view_sees():
    rng = np.random.default_rng(3)
    light = _light((100.0, -200.0, 1200.0), normal=(0.1, 0.2, -1.0), size=(312.5, 200.0))
    panel = Panel.of(light)
    for _ in range(20):
        T = kinematics.pose_to_matrix([*rng.uniform(-0.4, 0.4, 3), *rng.uniform(-1.0, 1.0, 3)])
        T[:3, 3] *= 1000.0
        focus = 300.0
        seen = view_light(light, T, focus)
        u, half = panel.seen_from(T[:3, 3] + focus * T[:3, 2])
        if seen is None:
            assert np.isnan(half[0])
            continue
        assert np.allclose(T[:3, :3] @ np.asarray(seen[0]), u[0], atol=1e-12)
        assert half[0] == pytest.approx(seen[1], abs=1e-12)
    # By hand: a 1 m x 1 m panel 1 m straight above, facing down: a disc of radius sqrt(1/pi) m.
    u, half = Panel((0.0, 0.0, 1000.0), (0.0, 0.0, -1.0), (1000.0, 1000.0)).seen_from(np.zeros((1, 3)))
    assert np.allclose(u, [[0, 0, 1]]) and half[0] == pytest.approx(math.degrees(math.atan(math.sqrt(1 / math.pi))))
    # Facing away from the point: no glare from there.
    assert np.isnan(Panel((0.0, 0.0, 1000.0), (0.0, 0.0, 1.0), (100.0, 100.0)).seen_from(np.zeros((1, 3)))[1][0])
    # The panel in the part frame: the same panel wherever the part stands.
    T_bp = np.eye(4)
    T_bp[:3, :3] = trimesh.transformations.rotation_matrix(0.7, [0, 0, 1])[:3, :3]
    T_bp[:3, 3] = [450.0, 20.0, 5.0]
    p = Panel.of(light, np.linalg.inv(T_bp))
    assert np.allclose(T_bp[:3, :3] @ p.centre_mm + T_bp[:3, 3], light.centre_mm)
    assert np.allclose(T_bp[:3, :3] @ p.normal, np.asarray(light.normal) / np.linalg.norm(light.normal))


def test_mirrors_is_the_family_of_angles_condition():
    # A flat plate (normal +z) seen from 300 mm above (0, 0): the ray to a point (x, 0, 0) mirrors to
    # (-(0 - x), 0, 300) normalised, i.e. it leaves at atan(x / 300) from the vertical, tilted toward +x.
    x = np.linspace(-100.0, 100.0, 201)
    pts = np.stack([x, np.zeros_like(x), np.zeros_like(x)], 1)
    n = np.tile([0.0, 0.0, 1.0], (len(x), 1))
    eye = np.array([0.0, 0.0, 300.0])
    L = np.array([math.sin(math.radians(10.0)), 0.0, math.cos(math.radians(10.0))])  # 10 deg toward +x
    hit = mirrors(pts, n, eye, L, glare_cos(5.0, 0.0, 0.0))
    angle = np.degrees(np.arctan2(x, 300.0))  # where the mirrored ray leaves
    assert np.array_equal(hit, np.abs(angle - 10.0) <= 5.0)
    # A normal facing away from the eye is flipped (as the renderer does): the same answer.
    assert np.array_equal(mirrors(pts, -n, eye, L, glare_cos(5.0, 0.0, 0.0)), hit)
    assert glare_cos(5.0) == pytest.approx(math.cos(math.radians(5.0 + PANEL_SOFT_DEG + GLARE_MARGIN_DEG)))
    assert glare_cos(88.5) == pytest.approx(math.cos(math.radians(89.0)))  # capped


def test_a_view_does_not_cover_the_samples_that_mirror_a_panel_fixed_to_the_part():
    plate = trimesh.creation.box(extents=[200.0, 200.0, 2.0])
    plate.apply_translation([0, 0, -1.0])
    samples = poisson_disk(plate, 4.0, seed=0)
    cam = CameraModel(image_px=SIZE)
    s = cam.focus_mm
    pos = np.array([[0.0, 0.0, s]])
    d = np.array([[0.0, 0.0, -1.0]])
    # The panel 1 m above the focus point, tilted 8 deg toward +x, so its mirror image falls off the centre.
    t = math.radians(8.0)
    panel = Panel((1000.0 * math.sin(t), 0.0, 1000.0 * math.cos(t)), (-math.sin(t), 0.0, -math.cos(t)), (300.0, 300.0))
    blind = coverage_matrix(samples, pos, d, cam, Scene(plate)).toarray()[0]
    lit = coverage_matrix(samples, pos, d, cam, Scene(plate, light=panel)).toarray()[0]
    # By hand: seen from the focus point (the origin) the panel is at 8 deg from +z with radius
    # atan(sqrt(300*300/pi) / 1000); a top-face sample glares when its mirrored ray is within that + soft edge + margin.
    half = math.degrees(math.atan(math.sqrt(300.0 * 300.0 / math.pi) / 1000.0))
    u = np.array([math.sin(t), 0.0, math.cos(t)])
    top = samples.normals[:, 2] > 0.5
    v = pos[0] - samples.points
    v /= np.linalg.norm(v, axis=1, keepdims=True)
    r = v * np.array([-1.0, -1.0, 1.0])  # mirrored about +z
    want_glare = top & (np.degrees(np.arccos(np.clip(r @ u, -1, 1))) <= half + PANEL_SOFT_DEG + GLARE_MARGIN_DEG)
    assert want_glare.sum() > 20 and (blind & ~want_glare).sum() > 100
    assert np.array_equal(lit, blind & ~want_glare)


def test_a_light_fixed_to_the_camera_is_judged_at_each_views_best_roll():
    """The manual cell: the tent is fixed to the camera, the part turns under it with its grip. A tilted plate
    seen from above mirrors the light at some rolls and not at others; the coverage drops exactly the samples
    that glare at the roll (of those allowed) with the fewest glaring samples, worked out here by hand."""
    plate = trimesh.creation.box(extents=[200.0, 200.0, 2.0])
    plate.apply_translation([0, 0, -1.0])
    samples = poisson_disk(plate, 4.0, seed=0)
    cam = CameraModel(image_px=SIZE)
    s = cam.focus_mm
    # The second view near the plate's edge: its glare spot (about 42 mm off centre) falls off the plate at some rolls.
    pos = np.array([[0.0, 0.0, s], [85.0, 0.0, s]])
    d = np.array([[0.0, 0.0, -1.0], [0.0, 0.0, -1.0]])
    # The light 8 deg off the optical axis toward the camera's -x (camera frame: z forward, toward the part).
    t = math.radians(8.0)
    light_cam = (-math.sin(t), 0.0, -math.cos(t))
    rolls = (0.0, math.pi / 2, math.pi)
    light = CameraLight(light_cam, 4.0, rolls)
    blind = coverage_matrix(samples, pos, d, cam, Scene(plate)).toarray()
    lit = coverage_matrix(samples, pos, d, cam, Scene(plate, light=light)).toarray()
    cos = math.cos(math.radians(4.0 + PANEL_SOFT_DEG + GLARE_MARGIN_DEG))
    for j in range(2):
        # Camera frame at roll r (camera_frames): x = cos r X + sin r Y of the roll-0 frame, z = d.
        F = camera_frames(pos[j : j + 1], d[j : j + 1], np.zeros(1))[0][:3, :3]
        seen = np.flatnonzero(blind[j])
        v = pos[j] - samples.points[seen]
        v /= np.linalg.norm(v, axis=1, keepdims=True)
        n = samples.normals[seen]
        r = 2 * np.sum(n * v, axis=1, keepdims=True) * n - v
        glare = []
        for a in rolls:
            Rz = np.array([[math.cos(a), -math.sin(a), 0], [math.sin(a), math.cos(a), 0], [0, 0, 1.0]])
            glare.append(r @ (F @ Rz @ np.asarray(light_cam)) >= cos)
        counts = [int(g.sum()) for g in glare]
        best = int(np.argmin(counts))
        want = blind[j].copy()
        want[seen[glare[best]]] = False
        assert np.array_equal(lit[j], want), (j, counts)
        assert max(counts) > 10, counts  # some roll glares
        if j == 1:
            assert min(counts) < max(counts) and best != 0, counts  # and the roll chosen matters
    # A light straight down the optical axis glares at the view's centre whatever the roll.
    on_axis = coverage_matrix(samples, pos[:1], d[:1], cam, Scene(plate, light=CameraLight((0.0, 0.0, -1.0), 4.0, rolls)))
    centre = np.linalg.norm(samples.points[:, :2], axis=1) < 5.0
    assert blind[0][centre & (samples.normals[:, 2] > 0.5)].all()
    assert not on_axis.toarray()[0][centre & (samples.normals[:, 2] > 0.5)].any()


def test_the_arm_cell_plans_views_for_glare_free_surface(tmp_path):
    """The thin shell (:func:`shapes.thin_shell`) under the tutorials' default panel: its crown mirrors the panel in the
    light-blind plan's views. The light-aware plan counts only glare-free surface, and its usable coverage
    (masks without the predicted glare, on the verification's fresh samples) reaches what the plan covers."""
    twin_renderer()
    (tmp_path / "cell.toml").write_text(arm_cell_toml(SIZE, cad_light=False))
    shell = tmp_path / "shell.stl"
    shapes.thin_shell().export(shell)
    out = {}
    for name, aware in (("aware", True), ("blind", False)):
        d = tmp_path / name
        d.mkdir()
        geo = cell_geometry(load_cell(tmp_path / "cell.toml"), part_toml=d / "part.toml")
        cp = plan_for_cell(shell, geo, seed=0, light_aware=aware)
        info = write_cell_plan(cp, d / "part.toml", 5, mesh_file=shell, pose=geo.part_pose)
        out[name] = (cp, info, geo, d)
        print(f"\n{name}: {cp.result.n_views} views, verified {cp.result.verified:.4f}, "
              f"usable {info['usable_coverage']:.4f} on {cp.result.fresh.counted} fresh samples")
    cp, info, geo, d = out["aware"]
    assert cp.result.fresh.counted >= VERIFY_MIN_SAMPLES // 2 and cp.result.verified >= 0.99
    assert info["usable_coverage"] >= 0.99
    assert out["blind"][1]["usable_coverage"] < info["usable_coverage"] - 0.01  # what the light costs a blind plan
    assert cp.result.n_views >= out["blind"][0].result.n_views
    # Every fresh sample the light-aware plan counts covered is glare-free in some written region's view, by the
    # twin's own light model at that region's TCP pose (mirrors on the sample's own normal).
    part = load_part(d / "part.toml")
    fresh = cp.result.fresh
    cov = fresh.cov.tocsr()
    T_bp = part_pose_matrix(*geo.part_pose)
    T_bp[:3, 3] *= 1000.0
    free = np.zeros(len(fresh.samples), bool)
    for r, pr in zip(part.regions, cp.regions):
        T_bc = camera_in_base("camera_on_arm", r.tcp_pose)
        seen = view_light(geo.light, T_bc, cp.result.camera.focus_mm)
        idx = cov[pr.view].indices
        T_pc = np.linalg.inv(T_bp) @ T_bc
        L = T_pc[:3, :3] @ np.asarray(seen[0])
        g = mirrors(fresh.samples.points[idx], fresh.samples.normals[idx], T_pc[:3, 3], L, glare_cos(seen[1]))
        free[idx[~g]] = True
    counted = fresh.counted_mask
    covered = np.zeros(len(free), bool)
    covered[np.unique(cov[[p.view for p in cp.regions]].tocoo().col)] = True
    assert (covered & counted & ~free).sum() <= 0.001 * counted.sum()  # the TCP pose rounds the view a little
    assert part_light(geo) is not None
