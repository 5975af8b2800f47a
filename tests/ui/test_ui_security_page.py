"""The workbench's cross-site and resource limits where a person meets them: headless Chromium (Debian's).

The page itself still changes things (it carries this launch's page token), while a page on another
origin that auto-submits a form or fetches with ``no-cors`` starts nothing.
"""

from __future__ import annotations

import contextlib
import http.server
import json
import threading
import urllib.request
from pathlib import Path

import pytest

pytest.importorskip("fastapi")
sync_api = pytest.importorskip("playwright.sync_api")

from workbench import HeldPlanner, chromium  # noqa: E402

from imgpipe.config import load_part  # noqa: E402
from imgpipe.ui.server import background_server  # noqa: E402

pytestmark = [pytest.mark.browser, pytest.mark.skipif(chromium() is None, reason="chromium not installed")]


@contextlib.contextmanager
def other_site(root: Path, html: str):
    """Serve ``html`` as /attack.html from another origin (another port on 127.0.0.1); yields its URL."""
    root.mkdir(parents=True, exist_ok=True)
    (root / "attack.html").write_text(html)

    class Quiet(http.server.SimpleHTTPRequestHandler):
        def __init__(self, *a, **kw):
            super().__init__(*a, directory=str(root), **kw)

        def log_message(self, *a):
            pass

    srv = http.server.ThreadingHTTPServer(("127.0.0.1", 0), Quiet)
    t = threading.Thread(target=srv.serve_forever, daemon=True)
    t.start()
    try:
        yield f"http://127.0.0.1:{srv.server_address[1]}/attack.html"
    finally:
        srv.shutdown()
        t.join(10)


def _jobs(url: str) -> list:
    with urllib.request.urlopen(f"{url}/api/jobs", timeout=10) as r:
        return json.loads(r.read())


def test_page_works_with_its_token_and_another_site_starts_nothing(ws, browser, tmp_path):
    errors: list = []
    with background_server(ws) as url:
        # The workbench page creates a part (a POST) through its own form: same origin, its page token.
        pg = browser.new_page()
        pg.on("pageerror", lambda e: errors.append(str(e)))
        pg.goto(url)
        pg.wait_for_function("window.wb && window.wb.ready", timeout=30000)
        pg.click("#new-part-box summary")
        pg.fill("#new-part input[name=id]", "5")
        pg.fill("#new-part input[name=name]", "made in the page")
        pg.click("#new-part button[type=submit]")
        pg.wait_for_function("wb.part === 5", timeout=10000)
        assert load_part(ws.part_toml(5), draft=True).name == "made in the page"
        # Another site: an auto-submitted empty form, and a no-cors fetch, both at the plan route.
        target = f"{url}/api/parts/1/plan"
        attack = f"""<!doctype html><html><body>
<form id=f method=post action="{target}"></form>
<script>
fetch("{target}", {{method: "POST", mode: "no-cors", body: ""}}).finally(() => {{
  document.title = "fetched"; document.getElementById("f").submit(); }});
</script></body></html>"""
        with other_site(tmp_path / "evil", attack) as evil:
            ev = browser.new_page()
            with ev.expect_navigation(url=target, timeout=30000):
                ev.goto(evil)
            # The form's navigation landed on the refusal: a one-line JSON reason, status 403.
            body = json.loads(ev.inner_text("body"))
            assert "not this workbench" in body["error"] or "Sec-Fetch-Site" in body["error"], body
        assert _jobs(url) == []
        assert not (ws.part_dir(1) / "selection.json").exists()
        # The page still plans after all that (its token is unchanged).
        pg.goto(f"{url}/?part=1")
        pg.wait_for_function("window.wb && window.wb.ready && wb.faces > 0", timeout=30000)
        pg.click("#plan")
        pg.wait_for_function("wb.plan !== null", timeout=60000)
        assert [j["state"] for j in _jobs(url)] == ["done"]
    assert errors == []


def test_page_meets_a_cancelled_plan_and_json_errors(ws, browser, monkeypatch):
    from imgpipe.ui import planjob

    held = HeldPlanner(planjob.plan_selection)
    monkeypatch.setattr(planjob, "plan_selection", held)
    errors: list = []
    try:
        with background_server(ws) as url:
            pg = browser.new_page()
            pg.on("pageerror", lambda e: errors.append(str(e)))
            pg.goto(f"{url}/?part=1")
            pg.wait_for_function("window.wb && window.wb.ready && wb.faces > 0", timeout=30000)
            pg.click("#plan")
            assert held.entered.acquire(timeout=60)  # the plan is running, held at its first stage
            pg.wait_for_function("wb.job !== null", timeout=10000)
            send = """async ([method, path, body]) => {
                const r = await fetch(path, {method, body, headers: {'Content-Type': 'application/json',
                    'X-Imgpipe-Page': document.querySelector('meta[name="imgpipe-page"]').content}});
                return [r.status, r.headers.get('content-type'), await r.text()];
            }"""
            status, ctype, text = pg.evaluate(send, ["DELETE", f"/api/jobs/{pg.evaluate('wb.job')}", None])
            assert status == 200 and json.loads(text)["state"] == "cancelled"
            held.release.set()
            # The page stops polling and says so, instead of waiting for a plan that will never come.
            pg.wait_for_function("document.querySelector('#msg').textContent === 'plan cancelled'", timeout=30000)
            assert "error" in pg.get_attribute("#msg", "class")
            # What the page gets for a deeply nested body and for an unknown route: one JSON line each.
            deep = "[" * 100000 + "]" * 100000
            status, ctype, text = pg.evaluate(send, ["PUT", "/api/parts/1/selection", deep])
            assert status == 400 and ctype == "application/json" and "nested more than" in json.loads(text)["error"]
            status, ctype, text = pg.evaluate(send, ["POST", "/api/nope", "{}"])
            assert status == 404 and json.loads(text) == {"error": "no such route: POST /api/nope"}
            assert [j["state"] for j in _jobs(url)] == ["cancelled"]
    finally:
        held.release.set()
    assert errors == []
