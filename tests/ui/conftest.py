"""Fixtures of the workbench tests; the helpers they use are in tests/ui/workbench.py."""

from __future__ import annotations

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


@pytest.fixture
def browser(tmp_path):
    """A headless Chromium context (Playwright) with its own profile; skips where either is missing."""
    sync_api = pytest.importorskip("playwright.sync_api")
    exe = chromium()
    if exe is None:
        pytest.skip("chromium not installed (apt-get install chromium)")
    with sync_api.sync_playwright() as p:
        ctx = p.chromium.launch_persistent_context(str(tmp_path / "profile"), executable_path=exe, args=ARGS, headless=True,
                                                   viewport=VIEWPORT)
        try:
            yield ctx
        finally:
            ctx.close()


@pytest.fixture
def held(monkeypatch):
    """The planner held at its first stage (:class:`workbench.HeldPlanner`) for the test; let go at the end."""
    from imgpipe.ui import planjob

    h = HeldPlanner(planjob.plan_selection)
    monkeypatch.setattr(planjob, "plan_selection", h)
    yield h
    h.release.set()
