"""The workbench's resource limits (issue 27 item 6): plan jobs capped, cancellable, bounded in time, with
ids that cannot be guessed and results kept until written or expired; request bodies capped; deep JSON and
every other error a JSON {"error"}.

The planner is replaced by one that waits at its first stage for the test to let it go (no timing): the
real plan's result is computed once and returned from there.
"""

from __future__ import annotations

import json
import re

import pytest

pytest.importorskip("fastapi")

from workbench import etag, page_client, snapshot  # noqa: E402

from imgpipe.ui import parts as P  # noqa: E402
from imgpipe.ui import planjob  # noqa: E402
from imgpipe.ui import server  # noqa: E402
from imgpipe.ui.server import create_app  # noqa: E402


def _wait_done(client, job_id):
    job = client.app.state.jobs.get(job_id)
    job.thread.join(60)
    assert not job.thread.is_alive()
    return client.get(f"/api/jobs/{job_id}").json()


def test_concurrent_plans_are_capped_and_a_cancel_frees_the_slot(client, held):
    ids = []
    for _ in range(planjob.Jobs.MAX_WORKING):
        r = client.post("/api/parts/1/plan", json={})
        assert r.status_code == 202, r.text
        ids.append(r.json()["job"])
        held.entered.acquire(timeout=60)
    r = client.post("/api/parts/1/plan", json={})
    assert r.status_code == 429 and "plans are running already" in r.json()["error"] and ids[0] in r.json()["error"], r.text
    assert len(client.get("/api/jobs").json()) == planjob.Jobs.MAX_WORKING  # no third worker
    # Cancel one: it says so at once, and its worker stops at the planner's next stage.
    r = client.delete(f"/api/jobs/{ids[0]}")
    assert r.status_code == 200 and r.json()["state"] == "cancelled"
    # Discarding it again while its worker is still stopping does not hand out its slot.
    assert client.delete(f"/api/jobs/{ids[0]}").status_code == 200
    assert client.post("/api/parts/1/plan", json={}).status_code == 429
    held.release.set()
    st = _wait_done(client, ids[0])
    assert st["state"] == "cancelled" and "plan" not in st
    assert _wait_done(client, ids[1])["state"] == "done"
    r = client.post("/api/parts/1/plan", json={})
    assert r.status_code == 202, r.text
    assert client.delete("/api/jobs/plan-nosuchjob").status_code == 404


def test_job_ids_are_not_sequential(client, held):
    held.release.set()
    ids = []
    for _ in range(3):
        ids.append(client.post("/api/parts/1/plan", json={}).json()["job"])
        _wait_done(client, ids[-1])
    assert len(set(ids)) == 3
    assert all(re.fullmatch(r"plan-[0-9a-f]{16}", i) for i in ids), ids


def test_a_finished_plan_is_kept_until_written_however_many_follow(client, ws, held):
    held.release.set()
    first = client.post("/api/parts/1/plan", json={}).json()["job"]
    _wait_done(client, first)
    for _ in range(10):  # more than the 8 main kept
        _wait_done(client, client.post("/api/parts/1/plan", json={}).json()["job"])
    assert client.get(f"/api/jobs/{first}").json()["state"] == "done"
    r = client.post("/api/parts/1/regions", json={"job": first}, headers={"If-Match": etag(client, 1)})
    assert r.status_code == 200, r.text
    assert client.get(f"/api/jobs/{first}").json()["written"] is True
    # Discarding a finished plan forgets it.
    assert client.delete(f"/api/jobs/{first}").status_code == 200
    assert client.get(f"/api/jobs/{first}").status_code == 404


def test_finished_plans_expire_and_running_ones_are_bounded_in_time(client, held, monkeypatch):
    held.release.set()
    job = client.post("/api/parts/1/plan", json={}).json()["job"]
    _wait_done(client, job)
    monkeypatch.setattr(planjob.Jobs, "KEEP_S", -1.0)  # everything finished is now past its keep time
    r = client.get(f"/api/jobs/{job}")
    assert r.status_code == 404 and "kept" in r.json()["error"]
    monkeypatch.setattr(planjob.Jobs, "KEEP_S", 3600.0)
    monkeypatch.setattr(planjob.Jobs, "TIME_LIMIT_S", -1.0)  # every job is now over its time
    held.release.clear()
    job = client.post("/api/parts/1/plan", json={}).json()["job"]
    st = client.get(f"/api/jobs/{job}").json()
    assert st["state"] == "failed" and "took longer than" in st["error"], st
    held.release.set()
    assert _wait_done(client, job)["state"] == "failed"  # the worker finishing later does not undo it


def test_unwritten_plans_kept_are_capped_not_dropped(client, held, monkeypatch):
    held.release.set()
    monkeypatch.setattr(planjob.Jobs, "MAX_KEPT", 2)
    for _ in range(2):
        _wait_done(client, client.post("/api/parts/1/plan", json={}).json()["job"])
    r = client.post("/api/parts/1/plan", json={})
    assert r.status_code == 429 and "wait to be written" in r.json()["error"]


def test_request_bodies_are_capped(client, ws, monkeypatch):
    before = snapshot(ws)
    # The real cap: a declared body over 16 MB is refused before it is read.
    big = b"[" + b"0," * (server.MAX_JSON_BODY // 2) + b"0]"
    r = client.put("/api/parts/1/selection", content=big, headers={"Content-Type": "application/json", "If-Match": etag(client, 1)})
    assert r.status_code == 413 and "more than" in r.json()["error"], r.text[:200]
    monkeypatch.setattr(server, "MAX_JSON_BODY", 1000)
    body = json.dumps({"faces": list(range(400)), "exclude": []}).encode()
    r = client.put("/api/parts/1/selection", content=body, headers={"Content-Type": "application/json", "If-Match": etag(client, 1)})
    assert r.status_code == 413, r.text
    # Without a Content-Length (chunked) it is counted as it arrives.
    r = client.put("/api/parts/1/selection", content=iter([body[:600], body[600:]]),
                   headers={"Content-Type": "application/json", "If-Match": etag(client, 1)})
    assert r.status_code == 413 and "1000 bytes" in r.json()["error"], r.text
    assert snapshot(ws) == before


@pytest.mark.parametrize("depth", [40, 100_000])
def test_deeply_nested_json_is_a_json_400(ws, depth):
    with page_client(create_app(ws, warm=False), raise_server_exceptions=False) as c:
        body = "[" * depth + "]" * depth
        r = c.put("/api/parts/2/regions/1/mask", content=body.encode(), headers={"Content-Type": "application/json", "If-Match": etag(c, 2)})
        assert r.status_code == 400 and "nested more than 32 deep" in r.json()["error"], r.text[:200]


def test_every_error_is_json(ws, monkeypatch):
    with page_client(create_app(ws, warm=False), raise_server_exceptions=False) as c:
        r = c.get("/api/nope")
        assert r.status_code == 404 and r.json() == {"error": "no such route: GET /api/nope"}
        r = c.delete("/api/parts")
        assert r.status_code == 405 and r.json()["error"] == "Method Not Allowed"
        assert c.get("/static/nope.js").json()["error"]

        def broken(_ws):
            raise ZeroDivisionError("a bug")

        monkeypatch.setattr(P, "list_parts", broken)
        r = c.get("/api/parts")
        assert r.status_code == 500 and r.json() == {"error": "internal error: ZeroDivisionError: a bug"}
