"""The workbench page as a person meets it: headless Chromium (Debian's) driven by Playwright.

Select a surface by clicking it, save, plan, count the frusta drawn against
the plan's view count, check the 3D canvas is not blank, draw a polygon mask
and save it, and see the second tab's save refused.
"""

from __future__ import annotations

import json

import cv2
import numpy as np
import pytest

pytest.importorskip("fastapi")
sync_api = pytest.importorskip("playwright.sync_api")

from workbench import chromium, open_page as _open, scored_run  # noqa: E402

from imgpipe.dataset.scores import read_inspect_csv  # noqa: E402

from imgpipe.config import load_part  # noqa: E402
from imgpipe.ui import meshes as M  # noqa: E402
from imgpipe.ui import parts as P  # noqa: E402
from imgpipe.ui.planjob import CameraModel, CoverParams, _geometry, _selected_faces, plan_selection  # noqa: E402
from imgpipe.ui.server import background_server  # noqa: E402

pytestmark = [
    pytest.mark.browser,
    pytest.mark.skipif(chromium() is None, reason="chromium not installed (apt-get install chromium)"),
]


def _canvas_pixels(locator) -> np.ndarray:
    return cv2.imdecode(np.frombuffer(locator.screenshot(), np.uint8), cv2.IMREAD_COLOR)


def test_select_plan_frusta_and_canvas(ws, browser):
    errors: list = []
    with background_server(ws) as url:
        pg = _open(browser, f"{url}/?part=1", errors)
        assert pg.evaluate("wb.faces") == len(M.part_mesh(ws, 1).mesh.faces)
        canvas = pg.locator("#canvas-wrap canvas")
        before = _canvas_pixels(canvas)
        box = canvas.bounding_box()
        # The camera looks down on the box from above: the middle of the canvas is its top face.
        face = pg.evaluate(f"wb.pickAt({box['width'] / 2}, {box['height'] / 2})")
        normals = M.part_mesh(ws, 1).mesh.face_normals
        assert face >= 0 and normals[face][2] > 0.99
        pg.mouse.click(box["x"] + box["width"] / 2, box["y"] + box["height"] / 2)
        pg.wait_for_function("wb.sel.some(v => v === 1)", timeout=10000)
        top = np.flatnonzero(normals[:, 2] > 0.99)
        chosen = np.flatnonzero(np.array(pg.evaluate("Array.from(wb.sel)")) == 1)
        assert np.array_equal(chosen, top)  # grow at 15 deg: the whole top, no side
        pg.click("#save-sel")
        pg.wait_for_function("document.querySelector('#msg').textContent.startsWith('selection saved')", timeout=10000)
        assert json.loads((ws.part_dir(1) / "selection.json").read_text())["faces"] == top.tolist()
        pg.click("#plan")
        pg.wait_for_function("wb.plan !== null", timeout=60000)
        drawn = pg.evaluate("(() => { let n = 0; wb.viewGroup.traverse(o => { if (o.name === 'frustum') n++; }); return n; })()")
        rings = pg.evaluate("(() => { let n = 0; wb.viewGroup.traverse(o => { if (o.name === 'footprint') n++; }); return n; })()")
        # The plan's view count, recomputed here from the saved selection with the same planner call.
        mesh = M.part_mesh(ws, 1).mesh
        faces = _selected_faces(len(mesh.faces), M.read_selection(ws, 1))
        geo = _geometry(ws, 1)
        ref = plan_selection(mesh, faces, geo, camera=CameraModel(image_px=geo.image_px), seed=0, area_per_sample_mm2=100.0,
                             params=CoverParams(), check_reach=geo.gripper or geo.part_pose is not None).result
        assert drawn == rings == ref.n_views == pg.evaluate("wb.plan.view_count") >= 1
        # The planner's progress as the page showed it: never back, ending at 1.0, with its stages listed.
        shown = pg.evaluate("wb.progressShown")
        assert shown[-1] == 1.0 and all(b >= a for a, b in zip(shown, shown[1:])), shown
        assert pg.evaluate("document.querySelector('#plan-progress').value") == 1.0
        job = pg.evaluate("(async () => (await fetch('/api/jobs/' + wb.job)).json())()")
        listed = pg.evaluate("Array.from(document.querySelectorAll('#plan-stages li')).map(li => [li.dataset.stage, Number(li.dataset.progress)])")
        assert listed == [[h["stage"], h["progress"]] for h in job["history"]]
        assert [s for s, _ in listed] == ["sampling", "candidate visibility", "selection", "exact selection", "verification",
                                          "reachability", "ordering", "coverage map and footprints", "done"]
        pg.wait_for_timeout(300)
        after = _canvas_pixels(canvas)
        # Not blank: the mesh and frusta give real contrast, and the picture changed with the plan.
        assert after.std() > 15, after.std()
        h, w = min(after.shape[0], before.shape[0]), min(after.shape[1], before.shape[1])
        assert np.abs(after[:h, :w].astype(int) - before[:h, :w].astype(int)).mean() > 1.0
        # Write the regions from the page and find them in part.toml.
        pg.once("dialog", lambda d: d.accept())
        pg.click("#write-regions")
        pg.wait_for_function("document.querySelector('#msg').textContent.startsWith('wrote')", timeout=10000)
        p = load_part(ws.part_toml(1), draft=True)
        assert len(p.regions) == sum(r.reachable for r in ref.reach)
    assert errors == []


def _click_image_px(pg, x: float, y: float, size=(640, 480)):
    b = pg.locator("#mask-canvas").bounding_box()
    pg.mouse.click(b["x"] + x / size[0] * b["width"], b["y"] + y / size[1] * b["height"])


def test_draw_polygon_mask_and_save(ws, browser):
    errors: list = []
    comment = "# the first region: shot from the left"
    assert comment in ws.part_toml(2).read_text()
    with background_server(ws) as url:
        pg = _open(browser, f"{url}/?part=2", errors)
        pg.click("#tabs button[data-tab=mask]")
        pg.wait_for_function("wb.mk.img !== null", timeout=10000)
        assert "no image yet" in pg.inner_text("#regions")  # region 2
        pg.check("input[name=shape][value=polygon]")
        pts = [(100, 100), (500, 120), (420, 400), (150, 380)]
        for x, y in pts:
            _click_image_px(pg, x, y)
        # The preview follows the pointer while drawing (dimmed outside, outline of the points so far).
        pix = _canvas_pixels(pg.locator("#mask-canvas"))
        assert (pix[:, :, 2].astype(int) - pix[:, :, 0]).max() > 100  # the yellow polyline is drawn
        pg.click("#poly-close")
        pg.click("#save-mask")
        pg.wait_for_function("document.querySelector('#msg').textContent.includes('mask saved')", timeout=10000)
        p = load_part(ws.part_toml(2), draft=True)
        got = np.array(p.region(1).mask.polygon)
        assert p.region(1).mask.kind == "polygon" and got.shape == (4, 2)
        assert np.abs(got - np.array(pts)).max() <= 1.0  # within a pixel of where it was clicked
        assert comment in ws.part_toml(2).read_text()
        # Edit it: drag the third corner elsewhere, save again.
        b = pg.locator("#mask-canvas").bounding_box()
        sx, sy = b["width"] / 640, b["height"] / 480
        pg.mouse.move(b["x"] + 420 * sx, b["y"] + 400 * sy)
        pg.mouse.down()
        pg.mouse.move(b["x"] + 460 * sx, b["y"] + 300 * sy, steps=4)
        pg.mouse.up()
        pg.evaluate("document.querySelector('#msg').textContent = ''")
        pg.click("#save-mask")
        pg.wait_for_function("document.querySelector('#msg').textContent.includes('mask saved')", timeout=10000)
        got = np.array(load_part(ws.part_toml(2), draft=True).region(1).mask.polygon)
        want = np.array([pts[0], pts[1], (460, 300), pts[3]])
        assert np.abs(got - want).max() <= 1.0, got
    assert errors == []


def test_mask_tab_draws_an_image_mask(ws, browser):
    """A region whose mask is an image (as `imgpipe plan --part` writes them) shows it: dimmed where it drops."""
    errors: list = []
    m = np.zeros((480, 640), np.uint8)
    m[:, 320:] = 255  # keeps the right half
    ws.masks_dir(2).mkdir(parents=True, exist_ok=True)
    cv2.imwrite(str(ws.masks_dir(2) / "region_01.png"), m)
    text = ws.part_toml(2).read_text()
    first = text.index("[[region]]")
    head, rest = text[:first], text[first:]
    line = next(ln for ln in rest.splitlines() if ln.startswith("mask ="))
    ws.part_toml(2).write_text(head + rest.replace(line, 'mask = "region_01.png"', 1))
    with background_server(ws) as url:
        pg = _open(browser, f"{url}/?part=2", errors)
        pg.click("#tabs button[data-tab=mask]")
        pg.wait_for_function("wb.mk.img !== null && wb.mk.maskImg !== null", timeout=10000)
        pix = _canvas_pixels(pg.locator("#mask-canvas")).astype(float)
        h, w = pix.shape[:2]
        # The same grey background on both sides (outside the image's disc): the left is dimmed.
        left, right = pix[h // 10: h // 5, w // 20: w // 8].mean(), pix[h // 10: h // 5, -w // 8: -w // 20].mean()
        assert right > 60 and left < 0.6 * right, (left, right)
    assert errors == []


def test_second_tab_is_refused(ws, browser):
    errors: list = []
    with background_server(ws) as url:
        tabs = [_open(browser, f"{url}/?part=2", errors) for _ in range(2)]
        for pg in tabs:
            pg.click("#tabs button[data-tab=mask]")
            pg.wait_for_function("wb.mk.img !== null", timeout=10000)
        tabs[0].evaluate("wb.mk.mask = {rect: [20, 20, 200, 100]}")
        tabs[0].click("#save-mask")
        tabs[0].wait_for_function("document.querySelector('#msg').textContent.includes('mask saved')", timeout=10000)
        saved = ws.part_toml(2).read_bytes()
        tabs[1].evaluate("wb.mk.mask = {circle: [300, 200, 50]}")
        tabs[1].click("#save-mask")
        tabs[1].wait_for_function("document.querySelector('#msg').classList.contains('error')", timeout=10000)
        assert "changed on disk, reload" in tabs[1].inner_text("#msg")
        assert ws.part_toml(2).read_bytes() == saved
        assert load_part(ws.part_toml(2), draft=True).region(1).mask.rect == (20, 20, 200, 100)
    assert errors == []


def test_only_reachable_views_planned_and_hover_says_when_visited(ws, browser):
    """The whole box: views under and beside it are out of the arm's reach, so the planner
    selects only reachable ones (issue 15) and the hover says where each is visited."""
    from imgpipe.capture.journal import Journal

    errors: list = []
    with background_server(ws) as url:
        pg = _open(browser, f"{url}/?part=1", errors)
        pg.click("#plan")
        pg.wait_for_function("wb.plan !== null", timeout=60000)
        plan = pg.evaluate("wb.plan")
        bad = [v for v in plan["views"] if not v["reachable"]]
        assert bad == [] and len(plan["views"]) > 0
        box = pg.locator("#canvas-wrap canvas").bounding_box()
        shown = 0
        for v in plan["views"]:
            x, y, z = pg.evaluate(f"wb.screenOf({v['index']})")
            if 0 < x < box["width"] and 0 < y < box["height"] and z < 1:
                pg.mouse.move(box["x"] + x, box["y"] + y)
                pg.wait_for_function("!document.querySelector('#tooltip').hidden", timeout=5000)
                text = pg.inner_text("#tooltip")
                if text.startswith(f"view {v['index']},"):  # (another label may lie closer)
                    assert "visited" in text and "unreachable" not in text
                    shown += 1
                    if shown >= 3:
                        break
        assert shown >= 1
        # The visiting order is drawn as one path through the reachable views.
        n_path = pg.evaluate("wb.scene.getObjectByName('order').geometry.getAttribute('position').count")
        assert n_path == len(plan["order"]) == len(plan["views"]) - len(bad)

        # A capture in progress on part 2: shots appear as the journal grows.
        j = Journal(ws.capture_dir(2) / "live1")
        j.append({"event": "run_start", "part": 2, "run": "live1"})
        pg.goto(f"{url}/?part=2")
        pg.wait_for_function("window.wb && window.wb.ready", timeout=30000)
        pg.click("#runs button")
        pg.wait_for_function("document.querySelectorAll('#live li').length === 1", timeout=10000)
        j.append({"event": "shot", "part": 2, "run": "live1", "region": 1, "file": "region_01.jpg"})
        pg.wait_for_function("document.querySelectorAll('#live li').length === 2", timeout=10000)
        assert "region 1: region_01.jpg captured" in pg.inner_text("#live")
        j.append({"event": "run_end", "part": 2, "run": "live1"})
        # Not processed (no manifest.csv): the follow ends with the capture.
        pg.wait_for_function("wb.live.done", timeout=10000)
        assert pg.evaluate("wb.live.events") == ["run_start", "shot", "run_end"]
        assert "not processed during the run" in pg.inner_text("#live")
    assert errors == []


def test_brush_paints_faces_within_its_radius(ws, browser):
    errors: list = []
    with background_server(ws) as url:
        pg = _open(browser, f"{url}/?part=1", errors)
        pg.check("input[name=tool][value=brush]")
        pg.check("input[name=mark][value='2']")
        pg.fill("#brush", "20")
        pg.dispatch_event("#brush", "input")
        box = pg.locator("#canvas-wrap canvas").bounding_box()
        cx, cy = box["width"] / 2, box["height"] / 2
        cam_before = pg.evaluate("wb.camera.position.toArray()")
        hit = pg.evaluate(f"(() => {{ const f = wb.pickAt({cx}, {cy}); return f; }})()")
        assert hit >= 0
        pg.mouse.move(box["x"] + cx, box["y"] + cy)
        pg.mouse.down()
        pg.mouse.up()
        sel = np.array(pg.evaluate("Array.from(wb.sel)"))
        painted = np.flatnonzero(sel == 2)
        mesh = M.part_mesh(ws, 1).mesh
        centre = mesh.triangles_center[hit]
        d = np.linalg.norm(mesh.triangles_center - centre, axis=1)
        # Every face whose centroid is within 20 mm of the hit point, give or take the hit's offset in its face.
        tri = mesh.triangles[hit]
        slack = np.linalg.norm(tri - centre, axis=1).max()
        assert set(np.flatnonzero(d <= 20 - slack)) <= set(painted) <= set(np.flatnonzero(d <= 20 + slack))
        assert len(painted) > 1
        assert pg.evaluate("wb.camera.position.toArray()") == cam_before  # a brush stroke does not turn the view
    assert errors == []


def test_validation_error_shows_and_stale_tab_reloads(ws, browser):
    errors: list = []
    with open(ws.part_toml(2), "a") as f:
        f.write("\n[[region]]\nid = 3\ncalibration = \"region_03.jpg\"\nmask = { circle = [10, 10, -4] }\n")
    with background_server(ws) as url:
        pg = _open(browser, f"{url}/?part=2", errors)
        err = pg.locator("#part-error")
        assert err.is_visible()
        assert "part.toml: key 'region[3] (id 3).mask" in err.inner_text() and "r > 0" in err.inner_text()
        # Someone else saves; this tab's save is refused, and "reload part" brings the new version.
        etag = pg.evaluate("wb.etag")
        ws.part_toml(2).write_text(ws.part_toml(2).read_text() + "# touched by an editor\n")
        pg.click("#tabs button[data-tab=mask]")
        pg.evaluate("wb.mk.mask = {rect: [1, 1, 30, 30]}")
        pg.click("#save-mask")
        pg.wait_for_function("document.querySelector('#msg').classList.contains('error')", timeout=10000)
        assert "changed on disk, reload" in pg.inner_text("#msg")
        pg.click("#msg button")
        pg.wait_for_function(f"wb.etag !== '{etag}'", timeout=10000)
        assert pg.evaluate("wb.etag") == P.file_etag(ws.part_toml(2))
    assert errors == []


def test_each_region_shows_the_rehearsals_prediction_and_a_later_edit_marks_it_stale(ws, browser):
    """What `imgpipe rehearse` predicted per region (rehearsal.json beside part.toml), as the region list shows it."""
    from imgpipe.capture.forecast import inputs_sha256, write_forecast

    write_forecast(ws, 2, {"inputs_sha256": inputs_sha256(ws, 2), "regions": [
        {"region": 1, "status": "ok", "reason": "", "statuses": ["ok", "ok"], "true_p95_px": [0.41, 0.5]},
        {"region": 2, "status": "quarantined", "reason": "pose warp not pinned down by the patches",
         "statuses": ["ok", "quarantined"], "true_p95_px": [0.8, None]}]})
    errors: list = []
    with background_server(ws) as url:
        pg = _open(browser, f"{url}/?part=2", errors)
        items = pg.locator("#regions li")
        assert items.count() == 2
        one, two = items.nth(0), items.nth(1)
        assert "predicted ok (true p95 0.41, 0.50 px)" in one.inner_text()
        assert "predicted quarantined: pose warp not pinned down by the patches (true p95 0.80 px)" in two.inner_text()
        colours = [i.locator(".forecast").evaluate("e => getComputedStyle(e).color") for i in (one, two)]
        assert colours[0] != colours[1]  # ok and not ok are told apart at a glance
        assert "2 run(s)" in two.locator(".forecast").get_attribute("title")
        # Another editor changes the part: after a reload the prediction is still shown, marked as older.
        ws.part_toml(2).write_text(ws.part_toml(2).read_text() + "# touched by an editor\n")
        pg.reload()
        pg.wait_for_function("window.wb && window.wb.ready", timeout=30000)
        assert "rehearsed before the part last changed" in pg.locator("#regions li").nth(1).inner_text()
    assert errors == []


def test_page_with_a_token(ws, browser):
    errors: list = []
    with background_server(ws, token="t0k3n") as url:
        pg = _open(browser, f"{url}/?token=t0k3n&part=2", errors)
        assert "2: manual vane" in pg.inner_text("#parts")
        assert pg.evaluate("wb.mk.img !== null")  # the image came through the token too
        pg2 = browser.new_page()
        pg2.goto(f"{url}/?part=2")  # no token: the page loads, the API refuses
        pg2.wait_for_function("document.querySelector('#msg').classList.contains('error')", timeout=10000)
        assert "token" in pg2.inner_text("#msg")
    assert errors == []


def test_footprints_are_drawn_where_they_meet_a_curved_surface(ws, browser):
    """A quarter of a cylinder's side (r = 80 mm): every drawn footprint rim lies on the mesh and on its view's cone."""
    import trimesh

    from imgpipe.ui.planjob import RIM_POINTS

    errors: list = []
    cyl = trimesh.creation.cylinder(radius=80.0, height=120.0, sections=96)
    P.new_part(ws, 3, "cylinder")
    M.save_mesh(ws, 3, "cyl.stl", cyl.export(file_type="stl"), P.file_etag(ws.part_toml(3)))
    mesh = M.part_mesh(ws, 3).mesh
    az = np.arctan2(mesh.triangles_center[:, 1], mesh.triangles_center[:, 0])
    arc = np.flatnonzero((np.abs(mesh.face_normals[:, 2]) < 0.1) & (np.abs(az) < 0.8))
    M.save_selection(ws, 3, {"faces": arc.tolist(), "exclude": []}, P.file_etag(ws.part_toml(3)))
    cam = CameraModel()
    with background_server(ws) as url:
        pg = _open(browser, f"{url}/?part=3", errors)
        pg.click("#plan")
        pg.wait_for_function("wb.plan !== null", timeout=60000)
        drawn = pg.evaluate("""wb.viewGroup.children.map(g => {
            const fp = g.children.find(o => o.name === 'footprint');
            return [g.userData.index, Array.from(fp.geometry.getAttribute('position').array)];
        })""")
        views = pg.evaluate("wb.plan.views")
    assert len(drawn) == len(views) >= 2
    # a rim is cut where it runs off the part; together the views still draw more than one whole rim
    assert sum(len(flat) for _, flat in drawn) >= 2 * 3 * RIM_POINTS
    for i, flat in drawn:
        v = views[i]
        Pv, Dv = np.array(v["position"]), np.array(v["direction"])
        pts = np.array(flat, float).reshape(-1, 3)  # segment ends, pairwise
        assert len(pts) >= 16  # a footprint centred on the part keeps at least a quarter of its rim
        # On the surface: the distance to the mesh is the JSON's rounding (0.005 mm) and float32's.
        assert trimesh.proximity.closest_point(mesh, pts)[1].max() < 0.02
        # On the view's circle: every point is on its usable cone (half-angle atan(r / standoff)).
        rel = pts - Pv
        ang = np.arccos(np.clip(rel @ Dv / np.linalg.norm(rel, axis=1), -1, 1))
        assert np.abs(ang - np.arctan(cam.tan_half_angle)).max() < 2e-4
        # What the flat circle at the standoff would have drawn is well off this curved surface.
        u = np.cross(Dv, [0.0, 0.0, 1.0] if abs(Dv[2]) < 0.9 else [1.0, 0.0, 0.0])
        u /= np.linalg.norm(u)
        w = np.cross(Dv, u)
        a = np.linspace(0, 2 * np.pi, 32, endpoint=False)[:, None]
        flat_ring = Pv + cam.focus_mm * Dv + cam.usable_radius_mm * (np.cos(a) * u + np.sin(a) * w)
        assert trimesh.proximity.closest_point(mesh, flat_ring)[1].max() > 3.0
    assert errors == []


def test_plan_info_is_shown_whole_with_units_and_says_truthfully_what_is_left_out(ws, browser):
    """Plan the top of the box only: the info line shows all of itself, gives the area bound in views,
    and says the other faces' samples are not selected (nothing here rests on the table)."""
    import re

    errors: list = []
    with background_server(ws) as url:
        pg = _open(browser, f"{url}/?part=1", errors)
        box = pg.locator("#canvas-wrap canvas").bounding_box()
        pg.mouse.click(box["x"] + box["width"] / 2, box["y"] + box["height"] / 2)
        pg.wait_for_function("wb.sel.some(v => v === 1)", timeout=10000)
        pg.click("#save-sel")
        pg.wait_for_function("document.querySelector('#msg').textContent.startsWith('selection saved')", timeout=10000)
        pg.click("#plan")
        pg.wait_for_function("wb.plan !== null", timeout=60000)
        info = pg.locator("#plan-info")
        text = info.inner_text()
        fits = pg.evaluate("(() => { const e = document.querySelector('#plan-info'); "
                           "return [e.scrollWidth, e.clientWidth, e.scrollHeight, e.clientHeight]; })()")
        shown_bound = pg.evaluate("wb.plan.lower_bound")
    # Not cut off: nothing of it scrolls out of its box.
    sw, cw, sh, ch = fits
    assert sw <= cw and sh <= ch, fits
    # The area bound with its unit: the fewest views the selected area needs.
    assert re.search(rf"area bound {re.escape(str(shown_bound))} views", text), text
    # The same plan again (the page's planner call): the samples off the selection, counted.
    mesh = M.part_mesh(ws, 1).mesh
    faces = _selected_faces(len(mesh.faces), M.read_selection(ws, 1))
    assert 0 < len(faces) < len(mesh.faces)
    geo = _geometry(ws, 1)
    ref = plan_selection(mesh, faces, geo, camera=CameraModel(image_px=geo.image_px), seed=0, area_per_sample_mm2=100.0,
                         params=CoverParams(), check_reach=geo.gripper or geo.part_pose is not None).result
    off = int((~np.isin(ref.samples.faces, faces)).sum())
    assert off > 0
    assert f"{off} of {len(ref.samples.faces)} samples lie on faces not selected for inspection and are not counted" in text, text
    # The box floats 85 mm over the table (cell.toml's part pose): nothing rests on it.
    assert "rest on the table" not in text, text
    assert errors == []


def test_a_scored_runs_defects_are_marked_on_the_part_where_inspect_csv_puts_them(ws, browser):
    """Pick a run with an inspect.csv: each blob with a centre_mm is a mark there on the part (drawn in front of
    the mesh, at the page camera's projection of centre_mm), hovering it names its region, score and area."""
    path = scored_run(ws)
    truth = [b for row in read_inspect_csv(path) for b in row["defects"]]
    placed = [b for b in truth if b["centre_mm"] is not None]
    errors: list = []
    with background_server(ws) as url:
        pg = _open(browser, f"{url}/?part=1", errors)
        pg.wait_for_function("wb.faces > 0", timeout=30000)
        assert pg.locator("#runs li", has_text="r1").locator("button.defects").count() == 1
        before = pg.evaluate("wb.frames")
        pg.locator("#runs li", has_text="r1").locator("button.defects").click()
        pg.wait_for_function("wb.defects && wb.defectGroup.children.length > 0", timeout=10000)
        pg.wait_for_function(f"wb.frames > {before}", timeout=10000)  # drawn since the marks were added
        marks = pg.evaluate("wb.defectGroup.children.map((m) => [m.position.x, m.position.y, m.position.z])")
        assert len(marks) == len(placed) == 3
        assert np.allclose(marks, [b["centre_mm"] for b in placed], atol=1e-4)
        info = pg.inner_text("#defect-info")
        assert "3 defect blobs marked" in info and "1 not marked" in info and "3 of 4 outputs scored" in info
        # The page's projection, redone here from its camera: each mark's centre on screen.
        cam = pg.evaluate("({p: wb.camera.projectionMatrix.elements, v: wb.camera.matrixWorldInverse.elements,"
                          " w: document.querySelector('#canvas-wrap canvas').clientWidth,"
                          " h: document.querySelector('#canvas-wrap canvas').clientHeight})")
        P_ = np.array(cam["p"]).reshape(4, 4).T
        V = np.array(cam["v"]).reshape(4, 4).T
        canvas = pg.locator("#canvas-wrap canvas")
        img = _canvas_pixels(canvas)
        sy, sx = img.shape[0] / cam["h"], img.shape[1] / cam["w"]
        for i, b in enumerate(placed):
            clip = P_ @ V @ np.array([*b["centre_mm"], 1.0])
            ndc = clip[:3] / clip[3]
            x, y = (ndc[0] + 1) / 2 * cam["w"], (1 - ndc[1]) / 2 * cam["h"]
            sx_, sy_, _z = pg.evaluate(f"wb.defectScreen({i})")
            assert abs(sx_ - x) < 0.5 and abs(sy_ - y) < 0.5
            bgr = img[int(round(y * sy)), int(round(x * sx))].astype(int)
            assert bgr[2] > 180 and bgr[1] < 90 and bgr[0] < 90, (i, bgr)  # the red mark, not the grey part behind it
            box = canvas.bounding_box()
            pg.mouse.move(box["x"] + x, box["y"] + y)
            pg.wait_for_function("!document.querySelector('#tooltip').hidden", timeout=5000)
            tip = pg.inner_text("#tooltip")
            region = next(row["region"] for row in read_inspect_csv(path) if b in row["defects"])
            assert f"region {region}, score {b['score']:.2f}, area {b['area_px']:.0f} px" in tip, tip
        pg.locator("#defect-info button").click()
        assert pg.evaluate("wb.defectGroup.children.length") == 0
    assert errors == []
