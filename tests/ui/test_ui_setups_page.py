"""The workbench shows a part's fixture set-ups (issue 29 item 3): the regions written with ``setup = N``
drawn in the 3D view as camera views in the mesh frame, coloured and named by set-up, with a legend."""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("fastapi")

from workbench import chromium, open_page  # noqa: E402

from imgpipe.robot import kinematics  # noqa: E402
from imgpipe.ui import parts as P  # noqa: E402
from imgpipe.ui.server import background_server  # noqa: E402

#: Set-up 1: the box as cell.toml puts it; set-up 2: turned over about x (its bottom face up).
SETUPS = [((500.0, 0.0, 100.0), (0.0, 0.0, 0.0)), ((520.0, 10.0, 100.0), (np.pi, 0.0, 0.0))]
#: Region -> (set-up, camera centre in the part frame mm, optical axis): the top face and a side from
#: set-up 1, the bottom face from set-up 2 (then above the turned part); region 4 has no set-up.
VIEWS = {1: (1, (0.0, 0.0, 315.0), (0.0, 0.0, -1.0)), 2: (2, (10.0, -5.0, -315.0), (0.0, 0.0, 1.0)),
         3: (1, (0.0, -340.0, 0.0), (0.0, 1.0, 0.0)), 4: (None, (30.0, 0.0, 315.0), (0.0, 0.0, -1.0))}


def _pose(position_mm, rotvec_rad) -> np.ndarray:
    T = kinematics.pose_to_matrix([*(np.asarray(position_mm) / 1000.0), *rotvec_rad])
    T[:3, 3] *= 1000.0
    return T


def _camera_in_part(c, d) -> np.ndarray:
    """A camera frame at ``c`` (mm) whose z axis is ``d``, in the part frame."""
    z = np.asarray(d, float)
    x = np.cross([0.0, 1.0, 0.0] if abs(z[1]) < 0.9 else [1.0, 0.0, 0.0], z)
    x /= np.linalg.norm(x)
    T = np.eye(4)
    T[:3, :3] = np.column_stack([x, np.cross(z, x), z])
    T[:3, 3] = c
    return T


def _with_setups(ws) -> None:
    text = ["\n[[part.setup]]\nposition_mm = %s\nrotvec_rad = %s\n" % (list(p), list(r)) for p, r in SETUPS]
    for rid, (setup, c, d) in VIEWS.items():
        # The TCP pose the planner writes: the camera frame in the base frame at its set-up's part pose.
        p, r = SETUPS[(setup or 1) - 1]
        T = _pose(p, r) @ _camera_in_part(c, d)
        T[:3, 3] /= 1000.0
        tcp = kinematics.matrix_to_pose(T)
        text.append(f"\n[[region]]\nid = {rid}\ntcp_pose = {[round(float(v), 9) for v in tcp]}\n" + (f"setup = {setup}\n" if setup else ""))
    with open(ws.part_toml(1), "a") as f:
        f.write("".join(text))


def test_setup_views_are_the_regions_cameras_in_the_mesh_frame(ws):
    _with_setups(ws)
    st = P.setup_views(ws, 1)
    assert st["note"] == "" and [(s["setup"], s["name"]) for s in st["setups"]] == [(1, "set-up 1"), (2, "set-up 2"), (None, "the part's pose")]
    got = {r["id"]: (s["setup"], r) for s in st["setups"] for r in s["regions"]}
    assert sorted(got) == [1, 2, 3, 4]
    for rid, (setup, c, d) in VIEWS.items():
        s, r = got[rid]
        assert s == setup
        np.testing.assert_allclose(r["position"], c, atol=1e-3)
        np.testing.assert_allclose(r["direction"], d, atol=1e-6)
        np.testing.assert_allclose(r["aim"], np.asarray(c) + 300.0 * np.asarray(d), atol=1e-3)


def test_setup_views_leave_out_regions_without_a_tcp_pose(ws):
    st = P.setup_views(ws, 2)  # the manual part: two regions, no TCP pose
    assert st["setups"] == [] and "regions 1, 2 not shown" in st["note"]


@pytest.mark.browser
@pytest.mark.skipif(chromium() is None, reason="chromium not installed (apt-get install chromium)")
def test_the_3d_view_colours_and_names_the_views_by_setup(ws, browser, tmp_path):
    pytest.importorskip("playwright.sync_api")
    _with_setups(ws)
    errors: list = []
    with background_server(ws) as url:
        pg = open_page(browser, f"{url}/?part=1", errors)
        groups = pg.evaluate("wb.setupGroup.children.map(g => ({...g.userData, group: g.name,"
                             " labels: g.children.filter(o => o.name === 'setup-label').map(o => o.userData.text),"
                             " axes: g.children.filter(o => o.name === 'setup-axes').map(o => o.geometry.getAttribute('position').count)}))")
        assert [(g["group"], g["name"], g["regions"], g["labels"], g["axes"]) for g in groups] == [
            ("setup-1", "set-up 1", [1, 3], ["1:1", "1:3"], [4]), ("setup-2", "set-up 2", [2], ["2:2"], [2]),
            ("setup-none", "the part's pose", [4], ["4"], [2])]
        assert len({g["color"] for g in groups}) == 3
        rows = pg.locator("#setup-info .setup")
        assert rows.all_inner_texts() == ["■ set-up 1: 2 region(s) (1, 3)", "■ set-up 2: 1 region(s) (2)",
                                          "■ the part's pose: 1 region(s) (4)"]
        # Each row is drawn in its set-up's colour.
        css = pg.evaluate("[...document.querySelectorAll('#setup-info .setup')].map(e => getComputedStyle(e).color)")
        want = [tuple(int(g["color"][i:i + 2], 16) for i in (1, 3, 5)) for g in groups]
        assert css == [f"rgb({r}, {g_}, {b})" for r, g_, b in want]
        assert pg.locator("#regions li").all_inner_texts()[:3] == [
            "region 1 (set-up 1): no image yet, no mask yet", "region 2 (set-up 2): no image yet, no mask yet",
            "region 3 (set-up 1): no image yet, no mask yet"]
        pg.screenshot(path=str(tmp_path / "setups.png"))
    assert errors == []
