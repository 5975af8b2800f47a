"""Fixtures of the workbench tests; the helpers they use are in tests/ui/workbench.py."""

from __future__ import annotations

import queue
import re
import subprocess
import threading

import pytest

from workbench import ARGS, VIEWPORT, HeldPlanner, chromium, make_workspace, page_client

from imgpipe.workspace import Workspace


@pytest.fixture
def ws(tmp_path) -> Workspace:
    """The box-and-manual-part workspace of :func:`workbench.make_workspace`, fresh for each test."""
    return Workspace(make_workspace(tmp_path / "ws"))


@pytest.fixture
def client(ws):
    """A TestClient on a new app of ``ws``, speaking as the page (its page token on every request)."""
    from imgpipe.ui.server import create_app

    with page_client(create_app(ws)) as c:
        yield c


@pytest.fixture(scope="session")
def chromium_endpoint(tmp_path_factory):
    """One headless Chromium for this test process, started at its first page test and driven over CDP: each
    test then connects its own Playwright (a Playwright kept across tests leaves its event loop marked running,
    and a later ``asyncio.run`` or ``sync_playwright`` in the same process fails). Skips where either is missing."""
    pytest.importorskip("playwright.sync_api")
    exe = chromium()
    if exe is None:
        pytest.skip("chromium not installed (apt-get install chromium)")
    profile = tmp_path_factory.mktemp("chromium-profile")
    proc = subprocess.Popen([exe, *ARGS, "--remote-debugging-address=127.0.0.1", "--remote-debugging-port=0",
                             f"--user-data-dir={profile}", "about:blank"],
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True, start_new_session=True)
    found: queue.Queue = queue.Queue()

    def read() -> None:  # Chromium prints its endpoint on stderr once it listens; the pipe stays drained
        for line in proc.stderr:
            m = re.search(r"DevTools listening on ws://([^/\s]+)/", line)
            if m:
                found.put(f"http://{m.group(1)}")
        found.put(None)

    threading.Thread(target=read, daemon=True).start()
    try:
        url = found.get(timeout=60)
        assert url, f"chromium exited ({proc.poll()}) without a DevTools endpoint"
        yield url
    finally:
        proc.terminate()
        try:
            proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            proc.kill()


@pytest.fixture
def browser(chromium_endpoint):
    """A new, empty browser context (its own cookies and storage) in the test process's Chromium."""
    from playwright import sync_api

    with sync_api.sync_playwright() as p:
        b = p.chromium.connect_over_cdp(chromium_endpoint)
        ctx = b.new_context(viewport=VIEWPORT)
        try:
            yield ctx
        finally:
            ctx.close()
            b.close()  # over CDP: disconnects, the browser stays for the next test


@pytest.fixture
def held(monkeypatch):
    """The planner held at its first stage (:class:`workbench.HeldPlanner`) for the test; let go at the end."""
    from imgpipe.ui import planjob

    h = HeldPlanner(planjob.plan_selection)
    monkeypatch.setattr(planjob, "plan_selection", h)
    yield h
    h.release.set()
