"""Helpers of the workbench tests (tests/ui/): the test workspace, a client that speaks as the page, the
browser's settings. Fixtures built on them are in tests/ui/conftest.py."""

from __future__ import annotations

import concurrent.futures as cf
import json
import shutil
import threading
import warnings
from pathlib import Path
from typing import Optional

import cv2
import numpy as np
import trimesh

from imgpipe.capture.events import Moving, ShotSaved
from imgpipe.ui import meshes
from imgpipe.ui import parts
from imgpipe.workspace import Workspace

CELL = """camera = "sim"
robot = "sim"

[motion]
tcp_offset = [0.0, 0.0, 0.15, 0.0, 0.0, 0.0]

[part_pose]
position_mm = [500.0, 0.0, 100.0]
rotvec_rad = [0.0, 0.0, 0.0]
"""

MANUAL_REGIONS = """
# the first region: shot from the left
[[region]]
id = 1
calibration = "region_01.jpg"
mask = { rect = [10, 10, 100, 80] }

# not shot yet
[[region]]
id = 2
"""

#: The CAD part: a 120 x 80 x 30 mm box (768 faces), centred on the origin, z up.
BOX = (120.0, 80.0, 30.0)

#: Debian's Chromium, driven by Playwright; the flags keep it quiet and offline.
CHROMIUM = "/usr/bin/chromium"
ARGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-background-networking", "--disable-component-update",
        "--disable-sync", "--no-first-run"]
VIEWPORT = {"width": 1280, "height": 800}


class Gate:
    """An engine subscriber that holds a run at its ``last`` region's first shot until the test has
    looked at the page (``shown``); ``held`` is set when it holds.

    Before the arm moves there, it waits for ``live``'s shots in flight: live processing (subscribed
    before the gate) has the earlier shots' results when the run is held.
    """

    def __init__(self, live, last: int):
        self.live, self.last = live, last
        self.held = threading.Event()
        self.shown = threading.Event()

    def __call__(self, ev) -> None:
        if isinstance(ev, Moving) and (ev.region, ev.attempt) == (self.last, 1):
            cf.wait(list(self.live.pending), timeout=120)
        elif isinstance(ev, ShotSaved) and (ev.region, ev.attempt) == (self.last, 1):
            self.held.set()
            self.shown.wait(120)


def chromium() -> Optional[str]:
    """The Chromium executable, or None when it is not installed."""
    return CHROMIUM if Path(CHROMIUM).exists() else shutil.which("chromium")


def box_mesh() -> trimesh.Trimesh:
    return trimesh.creation.box(extents=BOX).subdivide().subdivide().subdivide()


def make_workspace(root: Path) -> Path:
    """A workspace with a CAD part 1 (box mesh, no regions) and a manual part 2 (2 regions, one without an image)."""
    root.mkdir(parents=True, exist_ok=True)
    (root / "cell.toml").write_text(CELL)
    ws = Workspace(root)
    parts.new_part(ws, 1, "box plate")
    data = box_mesh().export(file_type="stl")
    meshes.save_mesh(ws, 1, "box.stl", data, parts.file_etag(ws.part_toml(1)))
    parts.new_part(ws, 2, "manual vane")
    with open(ws.part_toml(2), "a") as f:
        f.write(MANUAL_REGIONS)
    img = np.full((480, 640, 3), 90, np.uint8)
    cv2.circle(img, (320, 240), 150, (200, 180, 160), -1)
    cv2.imwrite(str(ws.part_dir(2) / "region_01.jpg"), img)
    return root


def page_client(app, base_url="http://127.0.0.1:8765", **kw):
    """A TestClient that sends what the workbench page sends: its page token on every request."""
    with warnings.catch_warnings():
        # Starlette asks for httpx2 over httpx; both work, httpx is the one installed.
        warnings.filterwarnings("ignore", message="Using `httpx` with `starlette.testclient`")
        from fastapi.testclient import TestClient  # the ui extra and httpx: the modules using this skip without them

    # (getattr: the same tests run against a server from before the page token, and fail on what they test)
    return TestClient(app, base_url=base_url, headers={"X-Imgpipe-Page": getattr(app.state, "page_token", "")}, **kw)


def sse_events(body: str) -> list[tuple[str, dict]]:
    """(event name, data) of each server-sent event in ``body``."""
    out = []
    for block in body.split("\n\n"):
        lines = dict(line.split(": ", 1) for line in block.splitlines() if ": " in line and not line.startswith(":"))
        if "event" in lines:
            out.append((lines["event"], json.loads(lines["data"])))
    return out


def snapshot(ws: Workspace) -> dict[str, bytes]:
    """Every file of the workspace by its relative path: compare before and after to show nothing was written."""
    return {str(p.relative_to(ws.root)): p.read_bytes() for p in sorted(ws.root.rglob("*")) if p.is_file()}


def etag(client, pid: int) -> str:
    """Part ``pid``'s part.toml etag as the API gives it (for ``If-Match``)."""
    return client.get(f"/api/parts/{pid}").json()["etag"]


def open_page(ctx, url: str, errors: list):
    """A new page of browser context ``ctx`` at ``url``, once the workbench says it is ready; script errors go to ``errors``."""
    pg = ctx.new_page()
    pg.on("pageerror", lambda e: errors.append(str(e)))
    pg.goto(url)
    pg.wait_for_function("window.wb && window.wb.ready", timeout=30000)
    return pg


class HeldPlanner:
    """Stands in for planjob.plan_selection: enters the first stage, then waits until released."""

    def __init__(self, real):
        self.real = real
        self.release = threading.Event()
        self.entered = threading.Semaphore(0)
        self.cached = None

    def __call__(self, mesh, faces, geo, *, progress, **kw):
        if self.cached is None:
            self.cached = self.real(mesh, faces, geo, **kw)
        progress("sampling", 0.0)
        self.entered.release()
        self.release.wait(60)
        progress("selection", 0.5)  # where a cancelled job stops
        return self.cached


#: Blobs of a scored run on the box of :func:`make_workspace` (part frame mm: the box is centred on the origin,
#: 120 x 80 x 30 mm), each on a face the page's first view looks at (+z top, +x and -y sides); and one whose
#: output's pose is unknown (no centre_mm).
BLOBS = [
    {"region": 1, "file": "region_01.png", "verdict": "defect", "score": 2.5,
     "defects": [{"area_px": 40, "centre_px": [100.0, 120.0], "score": 2.5, "centre_mm": [20.0, -10.0, 15.0]},
                 {"area_px": 12, "centre_px": [300.0, 40.0], "score": 1.25, "centre_mm": [-35.0, 25.0, 15.0]}]},
    {"region": 2, "file": "region_02.png", "verdict": "defect", "score": 3.75,
     "defects": [{"area_px": 90, "centre_px": [250.0, 250.0], "score": 3.75, "centre_mm": [60.0, 5.0, 0.0]},
                 {"area_px": 7, "centre_px": [10.0, 20.0], "score": 1.5, "centre_mm": None}]},
    {"region": 3, "file": "region_03.png", "verdict": "good", "score": 0.4, "defects": []},
    {"region": 4, "file": "region_04.png", "verdict": "unscored", "score": None, "defects": []},
]


def scored_run(ws: Workspace, run: str = "r1", rows=BLOBS, part: int = 1):
    """A capture run folder of ``part`` and its dataset's inspect.csv written from ``rows`` (as ``imgpipe inspect
    score`` writes it, through :func:`imgpipe.dataset.scores.inspect_csv`); returns the inspect.csv path."""
    from imgpipe.dataset.scores import inspect_csv
    from imgpipe.workspace import INSPECT_NAME

    (ws.capture_dir(part) / run).mkdir(parents=True, exist_ok=True)
    out = ws.dataset_dir(part, run)
    out.mkdir(parents=True, exist_ok=True)
    (out / INSPECT_NAME).write_text(inspect_csv(rows))
    return out / INSPECT_NAME
