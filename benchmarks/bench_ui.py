"""Workbench speed (issue 13): page interactive for a 200k-face mesh, and face picking.

Targets: the page is interactive (mesh drawn, BVH built, selection painted)
within 2 s for a 200,000-face mesh; picking a face answers in under 50 ms.
References measured in the same run: the same page with the 768-face box
(what is not mesh-size bound: page, three.js, the API round trips), and
three.js's own brute-force raycast on the same mesh (what the BVH saves).
Headless Chromium here renders with SwiftShader (software GL) on 2 shared
cores. Nothing here asserts a timing.
"""

import shutil
import statistics
import sys
import time
from pathlib import Path

import pytest
import trimesh

pytest.importorskip("fastapi")
sync_api = pytest.importorskip("playwright.sync_api")

sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "tests"))
from test_ui_api import make_workspace  # noqa: E402

from benchmarks.conftest import report  # noqa: E402
from imgpipe.ui import meshes as M  # noqa: E402
from imgpipe.ui import parts as P  # noqa: E402
from imgpipe.ui.server import background_server  # noqa: E402
from imgpipe.workspace import Workspace  # noqa: E402

CHROMIUM = shutil.which("chromium") or "/usr/bin/chromium"
ARGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-background-networking", "--disable-component-update",
        "--disable-sync", "--no-first-run"]

pytestmark = pytest.mark.skipif(not Path(CHROMIUM).exists(), reason="chromium not installed")


@pytest.fixture(scope="module")
def ws(tmp_path_factory):
    root = make_workspace(tmp_path_factory.mktemp("bench_ui") / "ws")
    w = Workspace(root)
    P.new_part(w, 3, "200k-face sphere")
    big = trimesh.creation.uv_sphere(radius=150.0, count=[224, 224])
    M.save_mesh(w, 3, "sphere.stl", big.export(file_type="stl"), P.file_etag(w.part_toml(3)))
    return w


@pytest.fixture(scope="module")
def page(ws, tmp_path_factory):
    with background_server(ws) as url, sync_api.sync_playwright() as p:
        ctx = p.chromium.launch_persistent_context(str(tmp_path_factory.mktemp("profile")), executable_path=CHROMIUM, args=ARGS,
                                                   headless=True, viewport={"width": 1280, "height": 800})
        pg = ctx.new_page()
        yield url, pg
        ctx.close()


def _interactive_s(pg, url, part) -> float:
    t = time.perf_counter()
    pg.goto(f"{url}/?part={part}")
    pg.wait_for_function("window.wb && window.wb.ready && window.wb.faces > 0 && window.wb.frames > 0", timeout=60000, polling=10)
    return time.perf_counter() - t


def test_page_interactive_200k_faces(benchmark, ws, page):
    url, pg = page
    # The first open: fresh browser cache; the server read and indexed the mesh when it started (warm_meshes).
    cold = _interactive_s(pg, url, 3)
    faces = pg.evaluate("wb.faces")
    ref = statistics.median([_interactive_s(pg, url, 1) for _ in range(3)])
    benchmark.pedantic(lambda: _interactive_s(pg, url, 3), rounds=3, warmup_rounds=0)
    warm = benchmark.stats.stats.median
    report(benchmark, "interactive_200k", warm, ref, "interactive_768_faces")
    benchmark.extra_info.update({"faces": faces, "first_open_s": cold, "target_s": 2.0})
    print(f"faces {faces}; first open {cold:.2f} s; target 2 s")


def test_face_picking_200k_faces(benchmark, ws, page):
    url, pg = page
    _interactive_s(pg, url, 3)
    pg.wait_for_function("wb.mesh.geometry.boundsTree != null", timeout=30000)
    # Picks timed as a batch (performance.now() is coarse in the browser): ms per pick.
    js = """([n, bvh]) => {
      const g = wb.mesh.geometry, tree = g.boundsTree;
      if (!bvh) g.boundsTree = undefined;  // three.js's own raycast over every triangle
      const r = document.querySelector('#canvas-wrap canvas').getBoundingClientRect();
      let hits = 0;
      const t0 = performance.now();
      for (let i = 0; i < n; i++) {
        const x = r.width * (0.3 + 0.4 * ((i * 0.618) % 1)), y = r.height * (0.3 + 0.4 * ((i * 0.382) % 1));
        if (wb.pickAt(x, y) >= 0) hits++;
      }
      const ms = (performance.now() - t0) / n;
      g.boundsTree = tree;
      return [ms, hits];
    }"""
    out = {}

    def run():
        out["bvh"] = pg.evaluate(js, [200, True])

    benchmark.pedantic(run, rounds=3, warmup_rounds=1)
    brute = pg.evaluate(js, [10, False])
    ms, hits = out["bvh"]
    report(benchmark, "pick_200k", ms / 1e3, brute[0] / 1e3, "three_brute_force_raycast")
    benchmark.extra_info.update({"pick_ms": ms, "hits_of_200": hits, "target_ms": 50.0})
    grow = """async () => { const t0 = performance.now();
      const r = await fetch('/api/parts/3/grow', {method: 'POST', headers: {'Content-Type': 'application/json'},
                                                  body: JSON.stringify({face: 1000, tolerance_deg: 20})});
      const n = (await r.json()).faces.length; return [performance.now() - t0, n]; }"""
    pg.evaluate(grow)
    grow_ms, grown = statistics.median([pg.evaluate(grow)[0] for _ in range(3)]), pg.evaluate(grow)[1]
    benchmark.extra_info["grow_roundtrip_ms"] = grow_ms
    print(f"pick {ms:.3f} ms ({hits}/200 hits); brute force {brute[0]:.1f} ms; "
          f"grow (server, {grown} faces) round trip {grow_ms:.0f} ms; target 50 ms")
