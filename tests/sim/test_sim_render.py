"""The twin's renderer against ground truth: the ray caster, known poses, optics, the glare criterion, defects."""

import dataclasses

import cv2
import numpy as np
import pytest
import trimesh

from imgpipe import sim
from imgpipe.core import qa
from imgpipe.geometry.camera import CameraModel

pytest.importorskip("moderngl")
try:  # like the browser test without Chromium: skip, saying what to install (scripts/setup.sh does, as root)
    sim.renderer_info()
except sim.RendererUnavailable as _e:
    pytest.skip(str(_e), allow_module_level=True)

FOCUS = 300.0


@pytest.fixture(scope="module")
def vane():
    mesh = sim.make_vane(sim.VaneParams(n_chord=48, n_span=24))
    return mesh, sim.surface_mesh(mesh)


@pytest.fixture(scope="module")
def sphere():
    mesh = trimesh.creation.icosphere(subdivisions=4, radius=40.0)
    return mesh, sim.surface_mesh(mesh)


def _view_of_vane(offset=(0.0, 0.0, 0.0)):
    """Looking at the vane's pressure (-y) side from 300 mm off the surface, a little oblique."""
    eye = np.array([-40.0, -FOCUS - 4.0, 85.0]) + offset
    return sim.look_at(eye, [0.0, 0.0, 80.0])


def _vane_view_geometry(surf, size=(312, 208)):
    """Intrinsics, pose (:func:`_view_of_vane`) and rasterized geometry of the vane at ``size`` px."""
    K = sim.intrinsics(size=size)
    T = _view_of_vane()
    return K, T, sim.render_geometry(surf, K, T, size)


def _ray_cast(mesh, K, T, size):
    """Depth along the optical axis (mm) per pixel centre by ray casting (embree); 0 = miss."""
    w, h = size
    u, v = np.meshgrid(np.arange(w, dtype=float), np.arange(h, dtype=float))
    d_cam = np.stack([(u - K[0, 2]) / K[0, 0], (v - K[1, 2]) / K[1, 1], np.ones_like(u)], -1).reshape(-1, 3)
    R, t = T[:3, :3], T[:3, 3]
    origin = -R.T @ t
    dirs = d_cam @ R  # camera -> part: R^T d
    dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
    inter = trimesh.ray.ray_pyembree.RayMeshIntersector(mesh)
    loc, ray_idx, _ = inter.intersects_location(np.repeat(origin[None], len(dirs), 0), dirs, multiple_hits=False)
    depth = np.zeros(w * h)
    depth[ray_idx] = (loc @ R.T + t)[:, 2]
    return depth.reshape(h, w)


def test_rasterizer_matches_the_ray_caster(vane):
    mesh, surf = vane
    size = (312, 208)
    K, T, g = _vane_view_geometry(surf, size)
    ref = _ray_cast(mesh, K, T, size)
    hit = ref > 0
    iou = (g.mask & hit).sum() / (g.mask | hit).sum()
    assert hit.mean() > 0.2 and iou >= 0.99, iou
    both = g.mask & hit
    # Away from silhouette edges a pixel centre hits the same triangle in both.
    inner = both & cv2.erode(both.astype(np.uint8), np.ones((3, 3), np.uint8)).astype(bool)
    err = np.abs(g.depth - ref)[inner]
    assert err.max() <= 0.1, err.max()
    # The colour render's own depth (read back from the depth buffer) agrees too.
    r = sim.render(surf, K, T, size, depth=True)
    assert np.abs(r.depth - ref)[inner].max() <= 0.1
    assert np.array_equal(r.depth > 0, g.mask)


def _warp_by_depth(img0, T0, depth1, T1, K):
    """Pixels of view 1 looked up in view 0 through view 1's depth and both poses."""
    h, w = depth1.shape
    u, v = np.meshgrid(np.arange(w, dtype=float), np.arange(h, dtype=float))
    p1 = np.stack([(u - K[0, 2]) / K[0, 0] * depth1, (v - K[1, 2]) / K[1, 1] * depth1, depth1], -1)
    T01 = T0 @ np.linalg.inv(T1)
    p0 = p1 @ T01[:3, :3].T + T01[:3, 3]
    with np.errstate(divide="ignore", invalid="ignore"):
        mx = (K[0, 0] * p0[..., 0] / p0[..., 2] + K[0, 2]).astype(np.float32)
        my = (K[1, 1] * p0[..., 1] / p0[..., 2] + K[1, 2]).astype(np.float32)
    return cv2.remap(img0, mx, my, cv2.INTER_LINEAR, borderValue=0), p0


def _ncc(a, b, m):
    a, b = a[m].astype(float), b[m].astype(float)
    a, b = a - a.mean(), b - b.mean()
    return float((a * b).sum() / np.sqrt((a * a).sum() * (b * b).sum()))


def test_texture_moves_with_the_surface(vane):
    _, surf = vane
    size = (780, 520)
    K = sim.intrinsics(size=size)
    T0 = _view_of_vane()
    # A repeatability miss, exaggerated: 2 mm, 1.5 deg.
    d = np.eye(4)
    d[:3, :3] = cv2.Rodrigues(np.radians([0.6, -1.0, 0.8]))[0]
    d[:3, 3] = [2.0, -1.5, 1.0]
    T1 = d @ T0
    opt = sim.RenderOptions(noise_seed=1)
    r0 = sim.render(surf, K, T0, size, options=opt)
    r1 = sim.render(surf, K, T1, size, options=dataclasses.replace(opt, noise_seed=2), depth=True)
    g0 = cv2.cvtColor(r0.image, cv2.COLOR_BGR2GRAY)
    g1 = cv2.cvtColor(r1.image, cv2.COLOR_BGR2GRAY)
    warped, _ = _warp_by_depth(g0, T0, r1.depth, T1, K)
    m = cv2.erode((r1.depth > 0).astype(np.uint8), np.ones((9, 9), np.uint8)).astype(bool)
    m &= cv2.erode((warped > 0).astype(np.uint8), np.ones((9, 9), np.uint8)).astype(bool)
    m &= (g1 < 250) & (warped < 250)  # glare moves with the camera, not with the surface
    assert m.mean() > 0.2
    assert _ncc(warped, g1, m) >= 0.95
    # Control: the same surface without the warp does not match (the pose really moved it) ...
    assert _ncc(g0, g1, m) < 0.8
    # ... and another part's grain does not either (the match is the texture's, not the shading's).
    other = sim.render(surf, K, T0, size, options=dataclasses.replace(opt, texture_seed=9))
    w_other, _ = _warp_by_depth(cv2.cvtColor(other.image, cv2.COLOR_BGR2GRAY), T0, r1.depth, T1, K)
    assert _ncc(w_other, g1, m) < 0.8


def test_sharpness_falls_off_outside_the_depth_of_field():
    # A plate square to the optical axis at 300 mm, the lens focused at several distances: the
    # same image geometry, only the optics change. Noise off to see the optics alone.
    plate = trimesh.creation.box(extents=(400.0, 400.0, 2.0))
    surf = sim.surface_mesh(plate)
    size = (1872, 1248)
    K = sim.intrinsics(size=size)
    T = sim.look_at([0, 0, 1.0 + FOCUS], [0, 0, 0], up=(0, 1, 0))
    base = sim.RenderOptions(noise_read=0.0, noise_gain=0.0, specular=0.0)
    m = np.zeros(size[::-1], bool)
    m[200:-200, 300:-300] = True
    out, inside = {}, {}
    for s in (300.0, 296.0, 304.0, 330.0, 360.0, 275.0):
        cam = CameraModel(focus_mm=s)
        inside[s] = cam.near_mm <= FOCUS <= cam.far_mm
        img = sim.render(surf, K, T, size, options=dataclasses.replace(base, camera=cam)).image
        out[s] = qa.sharpness(img, m)
    assert CameraModel().dof_mm == pytest.approx(19.9, abs=0.1)  # F/22 at 300 mm: about 20 mm sharp
    assert inside == {300.0: True, 296.0: True, 304.0: True, 330.0: False, 360.0: False, 275.0: False}
    s0 = out[300.0]
    assert min(out[296.0], out[304.0]) >= 0.7 * s0, out  # inside the band: sharp
    assert max(out[330.0], out[275.0]) < 0.5 * s0, out  # outside it: blurred
    assert out[360.0] < 0.7 * out[330.0], out  # and more so further out
    # Control: a pinhole (no depth of field) is sharp whatever the focus.
    pin = sim.render(surf, K, T, size, options=dataclasses.replace(base, camera=CameraModel(focus_mm=360.0), dof=False))
    assert qa.sharpness(pin.image, m) >= 0.95 * s0


def test_glare_appears_where_the_specular_condition_holds(sphere):
    _, surf = sphere
    size = (624, 416)
    K = sim.intrinsics(size=size)
    T = sim.look_at([0, -FOCUS - 40.0, 0], [0, 0, 0])
    opt = sim.RenderOptions()
    img = sim.render(surf, K, T, size, options=opt).image
    geo = sim.render_geometry(surf, K, T, size)
    cond = sim.glare_condition(geo, T, opt)
    glare = qa.glare_mask(img, geo.mask)
    assert cond.sum() > 200
    k = np.ones((7, 7), np.uint8)
    near_cond = cv2.dilate(cond.astype(np.uint8), k).astype(bool)
    core = cv2.erode(cond.astype(np.uint8), k).astype(bool)
    assert (glare & near_cond).sum() >= 0.98 * glare.sum()  # no glare where the criterion fails
    assert (glare & core).sum() >= 0.98 * core.sum()  # glare wherever it holds
    # Move the bright panel below the camera: the glare follows the criterion, off the old spot.
    below = dataclasses.replace(opt, light_dir=(0.0, 0.45, -0.893))
    cond2 = sim.glare_condition(geo, T, below)
    glare2 = qa.glare_mask(sim.render(surf, K, T, size, options=below).image, geo.mask)
    assert cond2.sum() > 200 and not (cond2 & cond).any()
    assert (glare2 & cv2.dilate(cond2.astype(np.uint8), k).astype(bool)).sum() >= 0.98 * glare2.sum()
    assert (glare2 & core).sum() == 0


def test_defect_masks_land_on_the_defects(vane, tmp_path):
    mesh, surf = vane
    size = (1560, 1040)
    K = sim.intrinsics(size=size)
    T = _view_of_vane()
    defects = sim.sample_defects(mesh, count=200, seed=4)
    r = sim.render(surf, K, T, size, defects=defects, labels=True)
    shown = sim.visible_defects(defects, K, T, size)
    truth = sim.read_truth(sim.write_truth(tmp_path / "shot.jpg", sim.make_truth(K, T, size, shown, labels=r.labels)))
    R, t = truth["T_camera_part"][:3, :3], truth["T_camera_part"][:3, 3]
    seen = [d for d in truth["defects"] if d["visible_px"] > 0]
    assert len(seen) >= 5
    centres = np.array([d["centre_mm"] for d in seen])
    px, _ = cv2.projectPoints(centres, cv2.Rodrigues(R)[0], t, truth["K"], None)
    hits = 0
    for d, (u, v) in zip(seen, px[:, 0]):
        ui, vi = int(round(u)), int(round(v))
        win = r.labels[max(vi - 1, 0) : vi + 2, max(ui - 1, 0) : ui + 2]
        hits += int((win == d["id"]).any())
        np.testing.assert_allclose([u, v], d["centre_px"], atol=1e-6)
    assert hits >= len(seen) - 1  # at most one centre hidden behind the edge of another defect
    # The mask's extent matches the defect's size: pits about their diameter across.
    px_per_mm = K[0, 0] / FOCUS
    for d in seen:
        if d["kind"] == "pit" and d["visible_px"] > 20:
            area_px = np.pi / 4 * (d["size_mm"][0] * px_per_mm * FOCUS / d["depth_along_axis_mm"]) ** 2
            assert 0.3 * area_px < d["visible_px"] < 2.0 * area_px
    # The truth alone re-renders the same mask (what a dataset export needs).
    again = sim.render_geometry(surf, truth["K"], truth["T_camera_part"], truth["size"], defects=sim.truth_defects(truth))
    assert ((again.labels > 0) == (r.labels > 0)).mean() > 0.9999 and (again.labels[r.labels > 0] == r.labels[r.labels > 0]).all()
    # A pit is darker than the surface around it.
    img = cv2.cvtColor(r.image, cv2.COLOR_BGR2GRAY).astype(float)
    pits = [d for d in seen if d["kind"] == "pit" and d["visible_px"] > 10]
    for d in pits:
        m = r.labels == d["id"]
        ring = cv2.dilate(m.astype(np.uint8), np.ones((15, 15), np.uint8)).astype(bool) & ~cv2.dilate(
            m.astype(np.uint8), np.ones((5, 5), np.uint8)).astype(bool) & (r.labels == 0)
        assert img[m].mean() < img[ring].mean() - 10


def test_defects_are_the_size_of_a_defect_at_the_output():
    # ~11 x 11 px at 500 x 500 over the ~98 mm circular region: about 2.1 mm.
    mesh = trimesh.creation.icosphere(subdivisions=3, radius=50.0)
    ds = sim.sample_defects(mesh, count=60, seed=1)
    ext = np.array([d.extent_mm for d in ds])
    mm_per_out_px = CameraModel().usable_diameter_mm / 500
    assert 5 <= np.median(ext) / mm_per_out_px <= 15
    on_surface = np.abs(np.linalg.norm([d.centre_mm for d in ds], axis=1) - 50.0)
    assert on_surface.max() < 0.5  # on the faceted sphere's triangles
    assert {d.kind for d in ds} == set(sim.DEFECT_KINDS)
    assert ds == sim.sample_defects(mesh, count=60, seed=1) and ds != sim.sample_defects(mesh, count=60, seed=2)


def test_truth_reprojection_matches_the_rendered_silhouette(vane, tmp_path):
    mesh, surf = vane
    size = (624, 416)
    K = sim.intrinsics(size=size)
    T = _view_of_vane()
    img = sim.render(surf, K, T, size).image
    truth = sim.read_truth(sim.write_truth(tmp_path / "region_01.jpg", sim.make_truth(K, T, size)))
    assert truth["size"] == list(size) and truth["image"] == "region_01.jpg"
    R, t = truth["T_camera_part"][:3, :3], truth["T_camera_part"][:3, 3]
    px, _ = cv2.projectPoints(np.asarray(mesh.vertices, float), cv2.Rodrigues(R)[0], t, truth["K"], None)
    sil = np.zeros(size[::-1], np.uint8)
    # fillPoly takes fixed-point coordinates: shift 4 = 1/16 px, pixel centres at integers.
    polys = np.rint(px[:, 0][mesh.faces] * 16).astype(np.int32)
    for tri in polys:  # one by one: fillPoly's even-odd rule would cancel overlapping triangles
        cv2.fillConvexPoly(sil, tri, 1, lineType=cv2.LINE_8, shift=4)
    bright = cv2.cvtColor(img, cv2.COLOR_BGR2GRAY) > 40  # the dark tent vs the lit part
    sil = sil.astype(bool)
    assert (sil & bright).sum() / (sil | bright).sum() >= 0.95


def test_same_seed_same_bytes(vane):
    mesh, surf = vane
    size = (624, 416)
    K = sim.intrinsics(size=size)
    T = _view_of_vane()
    defects = sim.sample_defects(mesh, count=30, seed=0)
    a = sim.render(surf, K, T, size, defects=defects, labels=True)
    _ = sim.render(surf, K, _view_of_vane((5.0, 0, 0)), (300, 200))  # other sizes in between
    b = sim.render(surf, K, T, size, defects=defects, labels=True)
    assert a.image.tobytes() == b.image.tobytes() and a.labels.tobytes() == b.labels.tobytes()
    c = sim.render(surf, K, T, size, defects=defects, options=sim.RenderOptions(noise_seed=1))
    assert c.image.tobytes() != a.image.tobytes()
    # The noise is ISO-like: a few grey levels, larger where brighter.
    diff = c.image.astype(float) - a.image.astype(float)
    lit = (a.image > 60) & (a.image < 200)
    assert 1.5 < diff[lit].std() / np.sqrt(2) < 5.0


def test_full_size_is_upsampled_from_half(vane):
    # Above detail_px the render is drawn at a fraction and upsampled; geometry stays put.
    _, surf = vane
    T = _view_of_vane()
    small, big = (520, 347), (1040, 694)
    opt = sim.RenderOptions(detail_px=520, noise_read=0.0, noise_gain=0.0)
    a = sim.render(surf, sim.intrinsics(size=big), T, big, options=opt, labels=True, depth=True)
    b = sim.render(surf, sim.intrinsics(size=big), T, big, options=dataclasses.replace(opt, detail_px=4000), depth=True)
    assert a.image.shape == b.image.shape == (694, 1040, 3)
    m = (a.depth > 0) & (b.depth > 0)
    iou = m.sum() / ((a.depth > 0) | (b.depth > 0)).sum()
    assert iou > 0.98
    ga = cv2.GaussianBlur(a.image, (0, 0), 2).astype(float)
    gb = cv2.GaussianBlur(b.image, (0, 0), 2).astype(float)
    assert np.abs(ga - gb)[m].mean() < 6
    assert small[0] * 2 == big[0]


def test_renderer_missing_is_a_one_line_error(monkeypatch):
    import threading

    import moderngl

    def boom(*a, **k):
        raise Exception("eglGetDisplay failed\nsecond line")

    monkeypatch.setattr(moderngl, "create_standalone_context", boom)
    box = {}

    def run():  # a fresh thread has no GL context yet
        try:
            sim.renderer_info()
        except sim.RendererUnavailable as e:
            box["e"] = str(e)

    th = threading.Thread(target=run)
    th.start()
    th.join()
    msg = box["e"]
    assert "\n" not in msg and "libegl1 libegl-mesa0 libgl1-mesa-dri" in msg and "eglGetDisplay" in msg


def test_bad_arguments():
    surf = sim.surface_mesh(trimesh.creation.box())
    with pytest.raises(ValueError, match="finite"):
        sim.render(surf, np.full((3, 3), np.nan), np.eye(4), (64, 64))
    with pytest.raises(ValueError, match="size"):
        sim.render(surf, np.eye(3), np.eye(4), (4, 64))
    with pytest.raises(ValueError, match="finite"):
        sim.RenderOptions(albedo=float("nan"))
    with pytest.raises(ValueError, match="half_angle"):
        sim.RenderOptions(light_half_angle_deg=0.0)


def test_silhouette_in_a_depth_band_keeps_only_the_surface_in_it(vane):
    """With depth_mm, the silhouette keeps exactly the pixels whose surface depth lies in the band."""
    _, surf = vane
    size = (312, 208)
    K, T, g = _vane_view_geometry(surf, size)
    d = g.depth[g.mask]
    near, far = np.percentile(d, 30), np.percentile(d, 70)
    full = sim.silhouette(surf, K, T, size, step=1)
    band = sim.silhouette(surf, K, T, size, step=1, depth_mm=(near, far))
    assert np.array_equal(full, g.mask)
    assert np.array_equal(band, g.mask & (g.depth >= near) & (g.depth <= far))
    assert 0.2 < band.sum() / full.sum() < 0.6  # the band cut a real part of the view
