"""Render the documentation's pictures from the code, at reduced size, into docs/images/.

    python scripts/docs_images.py [--out docs/images] [--only twin,report,plan]

- ``twin_shot.png``: a shot of the demo vane rendered by the digital twin (region 1 of the demo
  cell, the manual cell) with its defects circled, the 500x500 output processing made of it, and
  the defect map: the shot's defect label mask re-rendered from its ``IMG.truth.json``.
- ``report.png``: the first screen of that run's ``report.html``, in headless Chromium.
- ``plan_3d.png``: the workbench planning the vane: every view's frustum and footprint on the
  mesh, in headless Chromium (software WebGL).

It writes a reduced demo workspace into a temporary folder (1560x1040 px shots, 4 regions),
runs ``imgpipe demo`` on it, and drives Debian's ``chromium`` through Playwright (no browser
download), the way ``tests/ui/test_ui_page.py`` does. Each PNG is palette-quantized to stay under
300 KB. Needs the ``sim``, ``plan`` and ``ui`` extras and ``chromium``; about a minute.
"""

from __future__ import annotations

import argparse
import json
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

import cv2  # noqa: E402
import numpy as np  # noqa: E402
from PIL import Image  # noqa: E402

CHROMIUM_ARGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-background-networking",
                 "--disable-component-update", "--disable-sync", "--no-first-run"]
SIZE = (1560, 1040)  #: the twin's shots, px (a quarter of the real sensor's side)
MAX_BYTES = 300_000


def _chromium() -> str:
    exe = "/usr/bin/chromium" if Path("/usr/bin/chromium").exists() else shutil.which("chromium")
    if not exe:
        raise SystemExit("docs_images: chromium not found (apt-get install chromium)")
    return exe


def save_png(img_bgr_or_rgb: np.ndarray | Image.Image, path: Path, *, bgr: bool = True) -> int:
    """Write a small PNG (palette of 256 colours, shrunk further if still above MAX_BYTES); its size."""
    im = img_bgr_or_rgb if isinstance(img_bgr_or_rgb, Image.Image) else Image.fromarray(
        cv2.cvtColor(img_bgr_or_rgb, cv2.COLOR_BGR2RGB) if bgr else img_bgr_or_rgb)
    im = im.convert("RGB")
    while True:
        q = im.quantize(colors=256, method=Image.Quantize.MEDIANCUT, dither=Image.Dither.NONE)
        q.save(path, optimize=True)
        n = path.stat().st_size
        if n <= MAX_BYTES or im.width < 300:
            return n
        im = im.resize((int(im.width * 0.85), int(im.height * 0.85)), Image.LANCZOS)


def demo_workspace(tmp: Path) -> Path:
    """A reduced demo workspace with one processed capture run; its root."""
    from imgpipe import demo

    ws = demo.write_workspace(tmp / "ws", scene="mesh", size=SIZE, regions=[1, 2, 3, 4])
    r = subprocess.run([sys.executable, "-m", "imgpipe", "demo", "--yes", "-w", str(ws.root)],
                       capture_output=True, text=True, env={**_env(), "COLUMNS": "120"})
    if r.returncode not in (0, 1):
        raise SystemExit(f"docs_images: imgpipe demo failed ({r.returncode}):\n{r.stdout}\n{r.stderr}")
    return ws.root


def _env() -> dict:
    import os

    return {**os.environ, "PYTHONPATH": str(ROOT) + (":" + os.environ["PYTHONPATH"] if os.environ.get("PYTHONPATH") else "")}


def _latest_run(root: Path) -> tuple[Path, Path]:
    cap = sorted(p for p in (root / "capture" / "part_1").iterdir() if p.is_dir() and p.name != "latest")[-1]
    return cap, root / "dataset" / "part_1" / cap.name


def twin_picture(root: Path, out: Path) -> int:
    from imgpipe.sim.truth import read_truth

    cap, data = _latest_run(root)
    shot = cv2.imread(str(cap / "region_01.jpg"))
    output = cv2.imread(str(data / "region_01.png"))
    truth = read_truth(cap / "region_01.jpg")
    h = 420
    s = h / shot.shape[0]
    left = cv2.resize(shot, (int(shot.shape[1] * s), h), interpolation=cv2.INTER_AREA)
    for d in truth.get("defects", []):
        if d.get("visible_px", 0) > 0:
            u, v = d["centre_px"]
            cv2.circle(left, (int(u * s), int(v * s)), 9, (0, 0, 255), 2, cv2.LINE_AA)
    right = cv2.resize(output, (h, h), interpolation=cv2.INTER_AREA)
    defect_map = _defect_map(root, truth, shot, left.shape[1::-1])
    gap = np.full((h, 16, 3), 255, np.uint8)
    pic = np.hstack([left, gap, right, gap, defect_map])
    bar = np.full((34, pic.shape[1], 3), 255, np.uint8)
    font = (cv2.FONT_HERSHEY_SIMPLEX, 0.6, (40, 40, 40), 1, cv2.LINE_AA)
    cv2.putText(bar, "twin shot (region 1), its defects circled", (6, 23), *font)
    cv2.putText(bar, "500x500 output", (left.shape[1] + 22, 23), *font)
    cv2.putText(bar, "defect map, from the truth", (left.shape[1] + h + 38, 23), *font)
    return save_png(np.vstack([bar, pic]), out)


def _defect_map(root: Path, truth: dict, shot: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    """The shot's defect label mask, re-rendered from its truth (as the MVTec export does), in red on the grey shot."""
    import trimesh

    from imgpipe import sim

    surf = sim.surface_mesh(trimesh.load(root / "calibration" / "part_1" / "vane.stl", force="mesh"))
    labels = sim.render_geometry(surf, np.asarray(truth["K"]), np.asarray(truth["T_camera_part"]), tuple(truth["size"]),
                                 defects=sim.truth_defects(truth)).labels
    grey = cv2.cvtColor(cv2.cvtColor(shot, cv2.COLOR_BGR2GRAY), cv2.COLOR_GRAY2BGR) // 2
    hit = cv2.dilate((labels > 0).astype(np.uint8), np.ones((9, 9), np.uint8)) > 0  # a defect is ~2 mm: make it visible
    grey[hit] = (0, 0, 255)
    return cv2.resize(grey, size, interpolation=cv2.INTER_AREA)


def report_picture(root: Path, out: Path, tmp: Path) -> int:
    from playwright.sync_api import sync_playwright

    _, data = _latest_run(root)
    with sync_playwright() as p:
        ctx = p.chromium.launch_persistent_context(str(tmp / "profile-report"), executable_path=_chromium(),
                                                   args=CHROMIUM_ARGS, headless=True, viewport={"width": 1200, "height": 760})
        try:
            pg = ctx.new_page()
            pg.goto((data / "report.html").as_uri())
            pg.wait_for_timeout(500)
            png = pg.screenshot()
        finally:
            ctx.close()
    im = Image.open(__import__("io").BytesIO(png))
    im = im.resize((900, int(im.height * 900 / im.width)), Image.LANCZOS)
    return save_png(im, out)


def plan_picture(root: Path, out: Path, tmp: Path) -> int:
    from playwright.sync_api import sync_playwright

    from imgpipe.ui.server import background_server
    from imgpipe.workspace import Workspace

    ws = Workspace(root)
    with background_server(ws) as url, sync_playwright() as p:
        ctx = p.chromium.launch_persistent_context(str(tmp / "profile-plan"), executable_path=_chromium(),
                                                   args=CHROMIUM_ARGS, headless=True, viewport={"width": 1200, "height": 760})
        try:
            pg = ctx.new_page()
            pg.goto(f"{url}/?part=1")
            pg.wait_for_function("window.wb && window.wb.ready", timeout=60000)
            pg.click("#plan")
            pg.wait_for_function("wb.plan !== null", timeout=300000)
            pg.wait_for_timeout(500)
            png = pg.locator("#canvas-wrap canvas").screenshot()
        finally:
            ctx.close()
    im = Image.open(__import__("io").BytesIO(png))
    im = im.resize((800, int(im.height * 800 / im.width)), Image.LANCZOS)
    return save_png(im, out)


def main(argv: list[str]) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--out", type=Path, default=ROOT / "docs" / "images")
    ap.add_argument("--only", default="twin,report,plan", help="comma-separated: twin, report, plan")
    a = ap.parse_args(argv)
    only = set(a.only.split(","))
    a.out.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(prefix="imgpipe-docs-images-") as t:
        tmp = Path(t)
        root = demo_workspace(tmp)
        made = {}
        if "twin" in only:
            made["twin_shot.png"] = twin_picture(root, a.out / "twin_shot.png")
        if "report" in only:
            made["report.png"] = report_picture(root, a.out / "report.png", tmp)
        if "plan" in only:
            made["plan_3d.png"] = plan_picture(root, a.out / "plan_3d.png", tmp)
    print(json.dumps({k: f"{v / 1000:.0f} KB" for k, v in made.items()}))
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
