"""The workbench's JSON API, driven directly (FastAPI TestClient): parts, saves, bad input, stale saves."""

from __future__ import annotations

import json
import time
import warnings

import cv2
import numpy as np
import pytest

pytest.importorskip("fastapi")
pytest.importorskip("httpx")

with warnings.catch_warnings():
    # Starlette asks for httpx2 over httpx; both work, httpx is the one installed.
    warnings.filterwarnings("ignore", message="Using `httpx` with `starlette.testclient`")
    from fastapi.testclient import TestClient  # noqa: E402

from workbench import BLOBS, box_mesh, etag, page_client, scored_run, snapshot, sse_events  # noqa: E402

from imgpipe.config import load_part  # noqa: E402
from imgpipe.ui import meshes as M  # noqa: E402
from imgpipe.ui import parts as P  # noqa: E402
from imgpipe.ui.server import create_app  # noqa: E402
from imgpipe.workspace import Workspace  # noqa: E402


def test_parts_list_and_state(client, ws):
    r = client.get("/api/parts")
    assert r.status_code == 200
    assert r.json() == [{"id": 1, "name": "box plate"}, {"id": 2, "name": "manual vane"}]
    st = client.get("/api/parts/2").json()
    assert st["error"] == ""  # a draft part (region 2 has no image yet) validates
    assert [(x["id"], x["has_image"], x["size"]) for x in st["regions"]] == [(1, True, [640, 480]), (2, False, None)]
    st1 = client.get("/api/parts/1").json()
    assert st1["mesh"] == "mesh.stl" and st1["has_mesh"] and st1["regions"] == []


def test_new_part_via_api_and_its_file(client, ws):
    r = client.post("/api/parts", json={"id": 7, "name": "stator 7", "camera": {"aperture": "16", "shutterspeed": "1/200", "iso": "800"}})
    assert r.status_code == 201, r.text
    p = load_part(ws.part_toml(7), draft=True)
    assert (p.id, p.name, p.camera.aperture, p.camera.shutterspeed, p.camera.iso, p.regions) == (7, "stator 7", "16", "1/200", "800", ())
    assert client.post("/api/parts", json={"id": 7, "name": "again"}).status_code == 409


def test_validation_error_shows_keyed_message(client, ws):
    with open(ws.part_toml(2), "a") as f:
        f.write('\n[[region]]\nid = 3\nmask = { rect = [1, 2] }\n')
    st = client.get("/api/parts/2").json()
    assert "part.toml: key 'region[3] (id 3).mask" in st["error"], st["error"]
    assert "\n" not in st["error"]


BAD = [
    ("get", "/api/parts/99", None, 404, "part 99"),
    ("get", "/api/parts/0", None, 400, "part id 0"),
    ("put", "/api/parts/2/regions/1/mask", {"mask": {"polygon": [[0, 0], [10, 10]]}}, 400, "at least 3"),
    ("put", "/api/parts/2/regions/9/mask", {"mask": {"rect": [0, 0, 5, 5]}}, 404, "no [[region]] with id = 9"),
    ("put", "/api/parts/2/regions/1/mask", {"mask": {"rect": [0, 0, -5, 5]}}, 400, "w > 0"),
    ("put", "/api/parts/2/regions/1/mask", {"mask": {"circle": [5000, 5000, 10]}}, 400, "outside the 640x480"),
    ("put", "/api/parts/2/regions/1/mask", {"mask": {"polygon": [[0, 0], [10, 10], [20, 20]]}}, 400, "no area"),
    ("put", "/api/parts/2/regions/1/mask", {"mask": {"star": [1]}}, 400, "expected one of"),
    ("put", "/api/parts/1/selection", {"faces": [0, 100000]}, 400, "face 100000"),
    ("post", "/api/parts/1/grow", {"face": -1, "tolerance_deg": 10}, 400, "face -1"),
    ("post", "/api/parts", {"id": 5, "name": ""}, 400, "part name"),
    ("post", "/api/parts", {"id": 5, "name": "x", "camera": {"fstop": "8"}}, 400, "unknown key 'fstop'"),
]


@pytest.mark.parametrize("method,url,body,status,reason", BAD, ids=[f"{m} {u} {s}" for m, u, _, s, _ in BAD])
def test_bad_input_is_a_4xx_with_one_line_and_writes_nothing(client, ws, method, url, body, status, reason):
    before = snapshot(ws)
    pid = int(url.split("/")[3]) if url.count("/") > 3 and url.split("/")[3].isdigit() else 2
    headers = {"If-Match": etag(client, pid)} if ws.part_toml(pid).is_file() else {}
    r = getattr(client, method)(url, json=body, headers=headers) if body is not None else getattr(client, method)(url, headers=headers)
    assert r.status_code == status, r.text
    err = r.json()["error"]
    assert reason in err and "\n" not in err, err
    assert snapshot(ws) == before


def test_non_mesh_upload_is_refused_and_writes_nothing(client, ws):
    before = snapshot(ws)
    e = etag(client, 1)
    r = client.post("/api/parts/1/mesh", files={"file": ("notes.txt", b"hello", "text/plain")}, headers={"If-Match": e})
    assert r.status_code == 400 and "not a mesh file" in r.json()["error"]
    r = client.post("/api/parts/1/mesh", files={"file": ("broken.stl", b"solid x\nfacet nonsense\n", "model/stl")}, headers={"If-Match": e})
    assert r.status_code == 400 and "broken.stl" in r.json()["error"], r.text
    r = client.post("/api/parts/2/regions/1/mask-image", files={"file": ("m.png", b"\x89PNG garbage", "image/png")}, headers={"If-Match": etag(client, 2)})
    assert r.status_code == 400 and "not a PNG/JPEG/TIFF" in r.json()["error"]
    assert snapshot(ws) == before


def test_polygon_mask_saved_keeps_comments_and_validates(client, ws):
    e = etag(client, 2)
    poly = [[100, 100], [500, 120], [300, 400]]
    r = client.put("/api/parts/2/regions/1/mask", json={"mask": {"polygon": poly}}, headers={"If-Match": e})
    assert r.status_code == 200, r.text
    text = ws.part_toml(2).read_text()
    assert "# the first region: shot from the left" in text and "# not shot yet" in text
    p = load_part(ws.part_toml(2), draft=True)
    assert p.region(1).mask.kind == "polygon" and [list(x) for x in p.region(1).mask.polygon] == poly
    assert r.json()["etag"] == P.file_etag(ws.part_toml(2)) != e


def test_second_tab_save_is_refused_changed_on_disk(client, ws):
    e = etag(client, 2)  # both tabs loaded this version
    ok = client.put("/api/parts/2/regions/1/mask", json={"mask": {"circle": [320, 240, 100]}}, headers={"If-Match": e})
    assert ok.status_code == 200
    after_first = ws.part_toml(2).read_bytes()
    stale = client.put("/api/parts/2/regions/1/mask", json={"mask": {"rect": [0, 0, 50, 50]}}, headers={"If-Match": e})
    assert stale.status_code == 409 and "changed on disk, reload" in stale.json()["error"]
    assert ws.part_toml(2).read_bytes() == after_first
    # An edit outside the workbench counts too.
    e2 = etag(client, 2)
    ws.part_toml(2).write_text(ws.part_toml(2).read_text() + "\n# edited by hand\n")
    assert client.put("/api/parts/2/regions/1/mask", json={"mask": {"rect": [0, 0, 50, 50]}}, headers={"If-Match": e2}).status_code == 409
    # No precondition at all is refused as well.
    r = client.put("/api/parts/2/regions/1/mask", json={"mask": {"rect": [0, 0, 50, 50]}})
    assert r.status_code == 428 and "If-Match" in r.json()["error"]


def test_mask_image_upload(client, ws):
    m = np.zeros((480, 640), np.uint8)
    m[100:200, 50:150] = 255
    ok, png = cv2.imencode(".png", m)
    r = client.post("/api/parts/2/regions/1/mask-image", files={"file": ("m.png", png.tobytes(), "image/png")}, headers={"If-Match": etag(client, 2)})
    assert r.status_code == 200, r.text
    p = load_part(ws.part_toml(2), draft=True)
    assert p.region(1).mask.kind == "image"
    got = cv2.imread(str(p.region(1).mask.path), cv2.IMREAD_GRAYSCALE)
    assert np.array_equal(got > 0, m > 0)
    wrong = np.full((100, 100), 255, np.uint8)
    r = client.post("/api/parts/2/regions/1/mask-image", files={"file": ("w.png", cv2.imencode(".png", wrong)[1].tobytes(), "image/png")}, headers={"If-Match": etag(client, 2)})
    assert r.status_code == 400 and "100x100 px, but the calibration image is 640x480" in r.json()["error"]


def test_grow_by_normal_angle_on_the_box(client, ws):
    m = M.part_mesh(ws, 1).mesh
    top = int(np.flatnonzero(m.face_normals[:, 2] > 0.99)[0])
    faces = client.post("/api/parts/1/grow", json={"face": top, "tolerance_deg": 10}).json()["faces"]
    # Exactly the top face of the box: every face with normal +z, nothing else.
    assert faces == sorted(np.flatnonzero(m.face_normals[:, 2] > 0.99).tolist())
    # 90 deg + a little reaches the four sides too, never the bottom.
    wide = set(client.post("/api/parts/1/grow", json={"face": top, "tolerance_deg": 91}).json()["faces"])
    assert wide == set(np.flatnonzero(m.face_normals[:, 2] > -0.01).tolist())


def _plan(client, pid=1, body=None):
    job = client.post(f"/api/parts/{pid}/plan", json=body or {}).json()
    for _ in range(600):
        st = client.get(f"/api/jobs/{job['job']}").json()
        if st["state"] in ("done", "failed"):
            return st
        time.sleep(0.05)
    raise AssertionError("plan did not finish in 30 s")


def test_plan_selection_and_write_regions(client, ws):
    m = M.part_mesh(ws, 1).mesh
    top = np.flatnonzero(m.face_normals[:, 2] > 0.99).tolist()
    r = client.put("/api/parts/1/selection", json={"faces": top, "exclude": []}, headers={"If-Match": etag(client, 1)})
    assert r.status_code == 200, r.text
    assert json.loads((ws.part_dir(1) / "selection.json").read_text()) == {"faces": top, "exclude": []}
    st = _plan(client)
    assert st["state"] == "done", st
    plan = st["plan"]
    assert plan["view_count"] == len(plan["views"]) >= 1
    # Only the top (120 x 80 mm) was planned: every view looks down (-z) onto it.
    for v in plan["views"]:
        assert v["direction"][2] < -0.9
    # Faces outside the selection are not planned (-1); the selected ones carry cover counts.
    fc = np.array(plan["face_coverage"])
    assert (fc[top] >= 0).all() and (np.delete(fc, top) == -1).all()
    r = client.post("/api/parts/1/regions", json={"job": st["job"]}, headers={"If-Match": etag(client, 1)})
    assert r.status_code == 200, r.text
    p = load_part(ws.part_toml(1), draft=True)
    reachable = [v for v in plan["views"] if v["reachable"]]
    assert len(p.regions) == r.json()["regions"] == len(reachable)
    assert all(x.waypoint is not None for x in p.regions)
    # Each region got the mask of what its view inspects, as `imgpipe plan --part` writes them.
    masks = r.json()["masks"]
    assert sorted(masks["images"] + masks["circles"]) == [x.id for x in p.regions] and not masks["empty"]
    assert all((x.mask.kind == "image") == (x.id in masks["images"]) for x in p.regions)
    assert all(x.mask.path.is_file() for x in p.regions if x.mask.kind == "image")
    assert p.mesh == ws.part_dir(1) / "mesh.stl" and p.select == "selection.json"
    # The pose came from cell.toml: it is written with the regions, whose TCP poses depend on it.
    assert p.pose is not None and p.pose.position_mm == (500.0, 0.0, 100.0)


def test_token_required_off_loopback(ws):
    with page_client(create_app(ws, token="s3cret"), base_url="http://192.0.2.1:8765") as c:
        assert c.get("/api/parts").status_code == 401
        assert c.get("/api/parts", headers={"Authorization": "Bearer wrong"}).status_code == 401
        assert c.get("/api/parts", headers={"Authorization": "Bearer s3cret"}).status_code == 200
        assert c.get("/api/parts?token=s3cret").status_code == 200
        assert c.get("/").status_code == 200  # the page itself; it then sends the token


def test_loopback_server_refuses_other_host_names_and_non_json(client, ws):
    before = snapshot(ws)
    r = client.get("/api/parts", headers={"Host": "evil.example:8765"})
    assert r.status_code == 403 and "not a loopback name" in r.json()["error"]
    assert client.get("/api/parts", headers={"Host": "localhost:8765"}).status_code == 200
    assert client.get("/api/parts", headers={"Host": "[::1]:8765"}).status_code == 200
    # A cross-site form post (text/plain) cannot create a part.
    r = client.post("/api/parts", content=b'{"id": 9, "name": "x"}', headers={"Content-Type": "text/plain"})
    assert r.status_code == 415
    assert snapshot(ws) == before


def test_ui_without_the_extra_names_it(monkeypatch):
    import sys

    from imgpipe.extras import MissingExtraError
    from imgpipe.ui.server import require_extra

    monkeypatch.setitem(sys.modules, "fastapi", None)  # import fastapi now raises ImportError
    with pytest.raises(MissingExtraError, match=r"^imgpipe ui needs the 'ui' extra \(fastapi is not installed\): pip install 'imgpipe\[ui\]'$") as e:
        require_extra()
    assert e.value.extra == "ui"


def test_part_new_cli(tmp_path):
    from typer.testing import CliRunner

    from imgpipe.cli import app

    r = CliRunner().invoke(app, ["part", "new", "4", "--name", "blade 4", "--iso", "800", "-w", str(tmp_path)])
    assert r.exit_code == 0, r.output
    p = load_part(Workspace(tmp_path).part_toml(4), draft=True)
    assert (p.id, p.name, p.camera.iso, p.regions) == (4, "blade 4", "800", ())
    before = Workspace(tmp_path).part_toml(4).read_bytes()
    r = CliRunner().invoke(app, ["part", "new", "4", "--name", "again", "-w", str(tmp_path)])
    assert r.exit_code == 2 and "already exists" in r.output
    assert Workspace(tmp_path).part_toml(4).read_bytes() == before


def test_bind_needs_token_off_loopback():
    from imgpipe.config import ConfigError
    from imgpipe.ui.server import check_bind

    check_bind("127.0.0.1", None)
    check_bind("::1", None)
    with pytest.raises(ConfigError, match="needs a token"):
        check_bind("0.0.0.0", None)
    check_bind("0.0.0.0", "tok")
    with pytest.raises(ConfigError, match="without spaces"):
        check_bind("0.0.0.0", "a b")


def test_runs_list_and_live_events(client, ws):
    from imgpipe.capture.journal import Journal

    run = ws.capture_dir(2) / "r1"
    j = Journal(run)
    j.append({"event": "run_start", "part": 2, "run": "r1"})
    j.append({"event": "shot", "part": 2, "run": "r1", "region": 1, "file": "region_01.jpg"})
    runs = client.get("/api/parts/2/runs").json()
    assert runs[0]["run"] == "r1" and runs[0]["captured"] == {"shots": 1, "rejects": 0, "faults": 0} and not runs[0]["ended"]
    assert client.get("/api/parts/2/runs/r1/report").status_code == 404
    assert client.get("/api/parts/2/runs/..%2Fx/events").status_code in (400, 404)
    j.append({"event": "run_end", "part": 2, "run": "r1"})
    with client.stream("GET", "/api/parts/2/runs/r1/events") as r:
        body = "".join(r.iter_text())
    events = sse_events(body)
    assert [(k, d.get("event")) for k, d in events] == [("record", "run_start"), ("record", "shot"), ("record", "run_end"), ("end", None)]
    assert events[-1][1] == {"why": "not processed during the run", "counts": {}, "files": [], "manifest_error": ""}


def test_excluded_faces_are_not_planned(client, ws):
    m = M.part_mesh(ws, 1).mesh
    not_top = np.flatnonzero(m.face_normals[:, 2] <= 0.99).tolist()
    r = client.put("/api/parts/1/selection", json={"faces": [], "exclude": not_top}, headers={"If-Match": etag(client, 1)})
    assert r.status_code == 200
    st = _plan(client)
    assert st["state"] == "done", st
    fc = np.array(st["plan"]["face_coverage"])
    assert (fc[not_top] == -1).all() and (np.delete(fc, not_top) >= 0).all()
    assert all(v["direction"][2] < -0.9 for v in st["plan"]["views"])  # all look down on the top
    r = client.put("/api/parts/1/selection", json={"faces": [], "exclude": list(range(len(m.faces)))}, headers={"If-Match": etag(client, 1)})
    r = client.post("/api/parts/1/plan", json={})
    assert r.status_code == 400 and "no faces left to inspect" in r.json()["error"]


def test_run_counts_from_the_manifest_and_the_report_link(client, ws):
    from imgpipe.capture.journal import Journal

    Journal(ws.capture_dir(2) / "r2").append({"event": "run_start", "part": 2, "run": "r2"})
    out = ws.dataset_dir(2, "r2")
    out.mkdir(parents=True)
    (out / "manifest.csv").write_text("file,region,status\nregion_01.jpg,1,ok\nregion_02.jpg,2,quarantined\nregion_03.jpg,3,ok\n")
    (out / "report.html").write_text("<html><body>report r2</body></html>")
    run = client.get("/api/parts/2/runs").json()[0]
    assert run["run"] == "r2" and run["status"] == {"ok": 2, "quarantined": 1} and run["report"] is True
    r = client.get("/api/parts/2/runs/r2/report")
    assert r.status_code == 200 and "report r2" in r.text
    from imgpipe.workspace import set_latest

    set_latest(ws.capture_dir(2), "r2")
    r = client.get("/api/parts/2/runs/latest/report")
    assert r.status_code == 200 and "report r2" in r.text


def test_plan_options_are_checked(client, ws):
    for body, reason in [({"sample_area_mm2": 0}, "sample_area_mm2"), ({"max_views": 0}, "max_views"), ({"colour": 1}, "plan options")]:
        r = client.post("/api/parts/1/plan", json=body)
        assert r.status_code == 400 and reason in r.json()["error"], r.text
    st = _plan(client, body={"max_views": 2})
    assert st["state"] == "done" and st["plan"]["view_count"] <= 2



CROSS_SITE = [
    ({"Origin": "http://evil.example"}, "not this workbench"),
    ({"Origin": "null"}, "not this workbench"),  # a sandboxed frame or a file:// page
    ({"Origin": "http://127.0.0.1:9999"}, "not this workbench"),  # another server on this machine
    ({"Sec-Fetch-Site": "cross-site"}, "Sec-Fetch-Site: cross-site"),
    ({"Sec-Fetch-Site": "same-site"}, "Sec-Fetch-Site: same-site"),
    ({"X-Imgpipe-Page": ""}, "page token"),
    ({"X-Imgpipe-Page": "from-an-earlier-launch"}, "page token"),
]


@pytest.mark.parametrize("headers,reason", CROSS_SITE, ids=[next(iter(h.items()))[0] + "=" + next(iter(h.values())) for h, _ in CROSS_SITE])
def test_cross_site_state_changes_are_refused_and_start_nothing(client, ws, headers, reason):
    before = snapshot(ws)
    r = client.post("/api/parts/1/plan", json={}, headers=headers)
    assert r.status_code == 403 and reason in r.json()["error"], r.text
    assert client.app.state.jobs._jobs == {}  # no job started
    # Every state-changing route is covered, not only planning.
    r = client.post("/api/parts", json={"id": 9, "name": "x"}, headers=headers)
    assert r.status_code == 403 and reason in r.json()["error"]
    r = client.put("/api/parts/2/regions/1/mask", json={"mask": {"rect": [0, 0, 5, 5]}},
                   headers={"If-Match": etag(client, 2), **headers})
    assert r.status_code == 403
    assert snapshot(ws) == before


def test_same_origin_page_requests_pass_and_reads_need_no_page_token(client, ws):
    own = {"Origin": "http://127.0.0.1:8765", "Sec-Fetch-Site": "same-origin"}
    r = client.post("/api/parts", json={"id": 9, "name": "nine"}, headers=own)
    assert r.status_code == 201, r.text
    with TestClient(client.app, base_url="http://127.0.0.1:8765") as bare:  # no page token
        assert bare.get("/api/parts").status_code == 200
        assert bare.post("/api/parts", json={"id": 10, "name": "ten"}).status_code == 403
    # The page served carries this launch's token, and a new launch has another one.
    html = client.get("/").text
    assert f'<meta name="imgpipe-page" content="{client.app.state.page_token}">' in html
    assert create_app(ws, warm=False).state.page_token != client.app.state.page_token


def test_bearer_token_stands_in_for_the_page_token_but_not_for_origin(ws):
    with TestClient(create_app(ws, token="s3cret", warm=False), base_url="http://192.0.2.1:8765") as c:
        auth = {"Authorization": "Bearer s3cret"}
        assert c.post("/api/parts", json={"id": 9, "name": "nine"}, headers=auth).status_code == 201
        r = c.post("/api/parts", json={"id": 10, "name": "ten"}, headers={**auth, "Origin": "http://evil.example"})
        assert r.status_code == 403


def _point_select(ws: Workspace, name: str, data: bytes) -> None:
    (ws.part_dir(1) / name).write_bytes(data)
    text = ws.part_toml(1).read_text()
    ws.part_toml(1).write_text(text.replace("[part]\n", f'[part]\nselect = "{name}"\n', 1))


def test_a_saved_selection_is_read_within_its_size_limit(client, ws):
    """The workbench reads its selection file as the planner does: bounded by the mesh's size, one-line 400."""
    from imgpipe.plan.surface import max_selection_bytes

    n = len(box_mesh().faces)
    _point_select(ws, "huge.json", b'{"faces": [0], "exclude": []' + b" " * max_selection_bytes(n) + b"}")
    before = snapshot(ws)
    r = client.get("/api/parts/1/selection")
    assert r.status_code == 400, r.text
    msg = r.json()["error"]
    assert "\n" not in msg and "huge.json" in msg and "bytes" in msg and "save the selection again" in msg
    assert snapshot(ws) == before


def test_a_saved_selection_may_be_the_planners_bare_list(client, ws):
    _point_select(ws, "plain.json", b"[5, 3, 3]")
    r = client.get("/api/parts/1/selection")
    assert r.status_code == 200, r.text
    assert r.json() == {"faces": [3, 5], "exclude": []}


def test_part_ids_run_to_the_workspaces_limit(client, ws):
    from imgpipe.workspace import MAX_PART_ID

    r = client.post("/api/parts", json={"id": MAX_PART_ID + 1, "name": "too far"})
    assert r.status_code == 400 and f"1..{MAX_PART_ID}" in r.json()["error"]
    assert client.post("/api/parts", json={"id": MAX_PART_ID, "name": "last"}).status_code == 201


def test_a_scored_runs_defects_come_back_as_json_with_their_part_frame_centres(client, ws):
    from imgpipe.dataset.scores import read_inspect_csv

    path = scored_run(ws)
    (ws.capture_dir(1) / "r0").mkdir()  # a run not scored
    runs = {r["run"]: r for r in client.get("/api/parts/1/runs").json()}
    assert runs["r1"]["inspected"] is True and runs["r0"]["inspected"] is False
    r = client.get("/api/parts/1/runs/r1/defects")
    assert r.status_code == 200, r.text
    d = r.json()
    truth = [(row["region"], b) for row in read_inspect_csv(path) for b in row["defects"]]
    assert d["run"] == "r1" and d["outputs"] == 4 and d["scored"] == 3 and d["unplaced"] == 1
    assert [(b["region"], b["centre_mm"], b["score"], b["area_px"], b["centre_px"]) for b in d["defects"]] == [
        (reg, b["centre_mm"], b["score"], b["area_px"], b["centre_px"]) for reg, b in truth]
    assert [b["centre_mm"] for b in d["defects"]] == [[20.0, -10.0, 15.0], [-35.0, 25.0, 15.0], [60.0, 5.0, 0.0], None]


def test_defects_of_a_run_not_scored_or_with_a_bad_inspect_csv_are_one_line_errors(client, ws):
    (ws.capture_dir(1) / "r0").mkdir(parents=True)
    r = client.get("/api/parts/1/runs/r0/defects")
    assert r.status_code == 404 and "not scored yet" in r.json()["error"] and "imgpipe inspect score" in r.json()["error"]
    assert client.get("/api/parts/1/runs/nope/defects").status_code == 404
    assert client.get("/api/parts/1/runs/..%2F..%2Fetc/defects").status_code in (400, 404)
    bad_rows = [
        ([{**BLOBS[0], "defects": [{"area_px": 4, "centre_px": [1.0, 2.0], "score": float("nan"), "centre_mm": None}]}], "score"),
        ([{**BLOBS[0], "defects": [{"area_px": 4, "centre_px": [1.0, 2.0], "score": 2.0, "centre_mm": [1.0, float("inf"), 0.0]}]}], "centre_mm"),
        ([{**BLOBS[0], "defects": [{"area_px": -4, "centre_px": [1.0, 2.0], "score": 2.0, "centre_mm": None}]}], "area_px"),
        ([{**BLOBS[0], "defects": [{"area_px": 4, "centre_px": [1.0, 2.0], "score": 2.0, "centre_mm": [1.0, 2.0]}]}], "centre_mm"),
    ]
    for rows, says in bad_rows:
        scored_run(ws, "bad", rows)
        r = client.get("/api/parts/1/runs/bad/defects")
        assert r.status_code == 400, r.text
        msg = r.json()["error"]
        assert "\n" not in msg and "inspect.csv" in msg and says in msg, msg
    (ws.dataset_dir(1, "bad") / "inspect.csv").write_text("region,file\n1,a.png\n")
    r = client.get("/api/parts/1/runs/bad/defects")
    assert r.status_code == 400 and "inspect.csv" in r.json()["error"]


def test_each_region_carries_the_last_rehearsals_forecast_and_says_when_the_part_changed_since(client, ws):
    from imgpipe.capture.forecast import SIDECAR, inputs_sha256, write_forecast

    assert [x["forecast"] for x in client.get("/api/parts/2").json()["regions"]] == [None, None]
    write_forecast(ws, 2, {"inputs_sha256": inputs_sha256(ws, 2), "regions": [
        {"region": 2, "status": "quarantined", "reason": "only 12% of the mask measurable", "statuses": ["quarantined"],
         "true_p95_px": [None]}]})
    st = client.get("/api/parts/2").json()
    assert st["forecast_problem"] == ""
    assert [x["forecast"] for x in st["regions"]] == [None, {"status": "quarantined", "reason": "only 12% of the mask measurable",
                                                            "statuses": ["quarantined"], "true_p95_px": [None], "stale": False}]
    # A mask saved through the page changes part.toml: the forecast is then marked stale, not dropped.
    etag = st["etag"]
    r = client.put("/api/parts/2/regions/1/mask", json={"mask": {"rect": [12, 10, 100, 80]}}, headers={"If-Match": etag})
    assert r.status_code == 200, r.text
    assert client.get("/api/parts/2").json()["regions"][1]["forecast"]["stale"] is True
    # A file that is not a forecast is one line naming it; the regions are still listed.
    (ws.part_dir(2) / SIDECAR).write_text("{")
    st = client.get("/api/parts/2").json()
    assert str(ws.part_dir(2) / SIDECAR) in st["forecast_problem"] and [x["forecast"] for x in st["regions"]] == [None, None]
