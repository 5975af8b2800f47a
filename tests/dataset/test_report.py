"""The HTML run report: content, mask outline geometry, drift over runs, and a real headless browser."""

from __future__ import annotations

import base64
import csv
import json
import re
import shutil
import subprocess
from html.parser import HTMLParser
from pathlib import Path

import cv2
import numpy as np
import pytest
from typer.testing import CliRunner

from imgpipe import synth
from imgpipe.core import output
from imgpipe.core import qa
from imgpipe.cli import app
from imgpipe.imageio import read_image, sha256_file, write_png
from imgpipe.core.masks import rasterize
from imgpipe.dataset.report import REPORT, mask_outline_in_shot, write_report
from imgpipe.dataset.records import Registration, read_dataset_manifest, run_info, sibling_runs, write_dataset_manifest
from imgpipe.workspace import Workspace
from imgpipe.config import load_workspace_part

SIZE = (780, 520)
COLUMNS = [
    "file", "sha256", "region", "status", "reason", "model", "matches", "inliers", "inlier_ratio", "rmse_px", "matrix",
    "output", "shift_x_px", "shift_y_px", "rotation_deg", "scale", *qa.METRICS,
]
QUARANTINED = 5


def _write_manifest(path: Path, rows: list[dict]) -> None:
    with open(path, "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=COLUMNS, extrasaction="ignore")
        w.writeheader()
        w.writerows(rows)


def fake_processed_run(root: Path) -> tuple[Path, dict]:
    """A fixture workspace and a processed run made with the TRUE transforms (no registration needed).

    Region 5 is quarantined (no output). Returns (run output folder, truth).
    """
    truth = synth.make_fixture_set(root, size=SIZE, seed=0)
    ws = Workspace(root)
    part = load_workspace_part(ws, 1)
    out = ws.dataset_dir(1, "fixture")
    out.mkdir(parents=True)
    rows = []
    for name, s in truth["shots"].items():
        k, H = s["region"], np.asarray(s["H"])
        reg = part.region(k)
        mimg = read_image(reg.mask.path, allow_gray=True).image if reg.mask.kind == "image" else None
        g = output.output_geometry(rasterize(reg.mask, SIZE, image=mimg))
        shot_path = root / "capture" / "part_1" / "fixture" / name
        img = output.render_output(read_image(shot_path).image, H, g)
        ref = qa.sharpness(output.render_output(read_image(reg.calibration).image, np.eye(3), g), g.weights > 0.5)
        m = qa.measure(img, g.weights > 0.5, reference_sharpness=ref)
        reasons = qa.judge(m, part.qa)
        status = "quarantined" if k == QUARANTINED else ("flagged" if reasons else "ok")
        row = {
            "file": name, "sha256": sha256_file(shot_path), "region": k, "status": status,
            "reason": f"{shot_path}: registration rejected: too few inliers" if status == "quarantined" else "; ".join(reasons),
            "model": "homography", "matches": 500, "inliers": 420, "inlier_ratio": 0.84, "rmse_px": 0.41,
            "matrix": json.dumps(H.tolist()), "shift_x_px": H[0, 2], "shift_y_px": H[1, 2],
            "rotation_deg": float(np.degrees(np.arctan2(H[1, 0], H[0, 0]))), "scale": 1.0, **m,
        }
        if status != "quarantined":
            write_png(out / f"region_{k:02d}.png", img)
            row["output"] = f"region_{k:02d}.png"
        rows.append(row)
    _write_manifest(out / "manifest.csv", rows)
    return out, truth


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    root = tmp_path_factory.mktemp("ws")
    out, truth = fake_processed_run(root)
    path = write_report(out)
    return out, truth, path


class _Refs(HTMLParser):
    def __init__(self):
        super().__init__()
        self.refs: list[tuple[str, str, str]] = []
        self.imgs: list[dict] = []

    def handle_starttag(self, tag, attrs):
        a = dict(attrs)
        for key in ("src", "href"):
            if key in a:
                self.refs.append((tag, key, a[key]))
        if tag == "img":
            self.imgs.append(a)


def _parse(path: Path) -> _Refs:
    p = _Refs()
    p.feed(path.read_text(encoding="utf-8"))
    return p


def _decode_data_uri(uri: str) -> np.ndarray:
    head, b64 = uri.split(",", 1)
    assert head.startswith("data:image/")
    return cv2.imdecode(np.frombuffer(base64.b64decode(b64), np.uint8), cv2.IMREAD_COLOR)


def test_mask_outline_maps_with_inverse_matrix():
    square = np.array([[100.0, 100], [200, 100], [200, 200], [100, 200]])
    # shot -> calibration: calibration = shot + (10, -5); so the outline moves by (-10, +5) into the shot.
    H = np.array([[1, 0, 10.0], [0, 1, -5.0], [0, 0, 1]])
    (got,) = mask_outline_in_shot([square], H)
    np.testing.assert_allclose(got, square + [-10, 5], atol=1e-9)
    # a general homography: mapping the result forward with H gives the calibration outline back
    H2 = synth.random_transform(np.random.default_rng(3), SIZE, max_rot_deg=3, max_shift_px=150, perspective=1e-6)
    (back,) = mask_outline_in_shot([square], H2)
    fwd = np.c_[back, np.ones(4)] @ H2.T
    np.testing.assert_allclose(fwd[:, :2] / fwd[:, 2:], square, atol=1e-6)


def test_report_is_self_contained_and_lists_every_shot(run):
    out, truth, path = run
    assert path == out / REPORT and path.is_file()
    refs = _parse(path)
    for tag, key, value in refs.refs:
        # no network, no absolute paths: embedded images, or links to files next to the report
        assert value.startswith("data:image/") or (tag == "a" and (out / value).is_file()), (tag, key, value)
    rows = read_dataset_manifest(out)
    alts = [i.get("alt", "") for i in refs.imgs]
    n = len(truth["shots"])
    # an output thumbnail per written output, an input thumbnail per shot, two plots
    assert sum(a.endswith(" output") for a in alts) == n - 1
    assert sum(a.endswith(" input") for a in alts) == n
    assert len(alts) == (n - 1) + n + 2
    text = path.read_text(encoding="utf-8")
    for r in rows:
        card = re.search(rf'<div class="card" id="sheet-{r.region}">(.*?)</div></div>', text, re.S)
        assert card, r.region
        assert f'class="badge {r.status}"' in card.group(1)
        if r.reason and r.status != "quarantined":
            assert r.reason.replace("&", "&amp;") in card.group(1)
    card = re.search(rf'id="sheet-{QUARANTINED}">(.*?)</div></div>', text, re.S).group(1)
    assert "no output" in card
    # the reason is shown without the shot's path the pipeline puts in front of it
    assert card.endswith('<div class="reason">registration rejected: too few inliers')
    assert str(out.parent.parent.parent / "capture") not in text


def test_report_outline_lies_on_the_mapped_mask(run):
    out, truth, path = run
    refs = _parse(path)
    img = _decode_data_uri(next(i["src"] for i in refs.imgs if i.get("alt") == "region 1 input"))
    H = np.asarray(truth["shots"]["region_01.jpg"]["H"])
    # region 1 is the rect [0.1w, 0.12h, 0.8w, 0.75h] (calibration px)
    w, h = SIZE
    x, y, rw, rh = round(w * 0.1), round(h * 0.12), round(w * 0.8), round(h * 0.75)
    rect = np.array([[x - 0.5, y - 0.5], [x + rw - 0.5, y - 0.5], [x + rw - 0.5, y + rh - 0.5], [x - 0.5, y + rh - 0.5]])
    (shot_rect,) = mask_outline_in_shot([rect], H)
    s = img.shape[1] / w
    expected = (shot_rect + 0.5) * s - 0.5
    b, g, r = (img[..., i].astype(int) for i in range(3))
    green = (g > 150) & (g - r > 60) & (g - b > 60)  # the ok outline colour; the metal is grey
    ys, xs = np.nonzero(green)
    assert len(xs) > 200
    edges = np.zeros(img.shape[:2], np.uint8)
    cv2.polylines(edges, [np.round(expected).astype(np.int32).reshape(-1, 1, 2)], True, 255, 1)
    dist = cv2.distanceTransform(255 - edges, cv2.DIST_L2, 3)
    assert np.percentile(dist[ys, xs], 95) <= 2.5
    # and it goes all the way round: every expected corner has outline pixels nearby
    for cx, cy in expected:
        assert np.min(np.hypot(xs - cx, ys - cy)) < 4


def test_drift_gathers_sibling_runs(run, tmp_path):
    out, _, _ = run
    root = tmp_path / "ws"
    shutil.copytree(out.parent.parent.parent, root)
    base = root / "dataset" / "part_1" / "fixture"
    # processed in this order (newest manifest last) but captured in the other order:
    # night_a (oldest) is shifted +10 px in x, night_b +5, the fixture run (newest) +0: a drift of -5 px per run
    for offset, (name, captured) in [(5, ("night_b", "2026-01-02T03:00:00Z")), (10, ("night_a", "2026-01-01T03:00:00Z"))]:
        d = base.parent / name
        d.mkdir()
        rows = [r.replace(registration=Registration(**{**r.registration.__dict__, "shift_x_px": r.registration.shift_x_px + offset}))
                for r in read_dataset_manifest(base)]
        write_dataset_manifest(d / "manifest.csv", rows)
        cap = root / "capture" / "part_1" / name
        cap.mkdir(parents=True)
        (cap / "journal.jsonl").write_text(json.dumps({"event": "run_start", "time": captured, "run": name, "part": 1}) + "\n")
    info = run_info(base.parent / "night_b")
    assert info.part == 1 and info.workspace == root.resolve()
    # by capture time where the journal says it; the fixture run (no journal) by processing time, i.e. now
    assert [p.name for p in sibling_runs(info)] == ["night_a", "night_b", "fixture"]
    path = write_report(base.parent / "night_b")
    runs_line = re.search(r'<p class="meta" id="runs">(.*?)</p>', path.read_text()).group(1)
    assert runs_line.split(": ")[1] == "night_a, night_b, fixture"
    from imgpipe.dataset.report.plots import drift_trends

    trends = drift_trends([(d.name, read_dataset_manifest(d)) for d in sibling_runs(info)])
    assert len(trends) == len(read_dataset_manifest(base))
    for t in trends:
        assert t["runs"] == 3
        assert t["shift_x_px_per_run"] == pytest.approx(-5.0, abs=1e-4)
        assert t["shift_y_px_per_run"] == pytest.approx(0.0, abs=1e-6)
        assert t["shift_x_px_span"] == pytest.approx(10.0, abs=1e-4)
    row1 = re.search(r'<tr id="trend-1">(.*?)</tr>', path.read_text()).group(1)
    assert "-5.00" in row1


def test_report_outside_a_workspace_still_renders(run, tmp_path):
    out, truth, _ = run
    elsewhere = tmp_path / "copied_run"
    shutil.copytree(out, elsewhere)
    (elsewhere / REPORT).unlink()
    path = write_report(elsewhere)
    text = path.read_text()
    assert "part definition not found" in text
    refs = _parse(path)
    assert sum(i.get("alt", "").endswith(" output") for i in refs.imgs) == len(truth["shots"]) - 1
    # inputs unknown: no broken images; only the refused shot's placeholder, which needs no input
    assert [i["alt"] for i in refs.imgs if i.get("alt", "").endswith(" input")] == [f"region {QUARANTINED} input"]


def test_report_cli(run, tmp_path):
    out, _, _ = run
    res = CliRunner().invoke(app, ["report", str(out)])
    assert res.exit_code == 0, res.output
    assert (out / REPORT).is_file()
    assert CliRunner().invoke(app, ["report", str(tmp_path / "missing")]).exit_code == 2
    empty = tmp_path / "empty"
    empty.mkdir()
    assert CliRunner().invoke(app, ["report", str(empty)]).exit_code == 2


def _chromium() -> str | None:
    for name in ("chromium", "chromium-browser", "google-chrome", "google-chrome-stable"):
        p = shutil.which(name)
        if p:
            return p
    return None


_CHECK_JS = """<script>
window.addEventListener('load', function () {
  var out = [];
  for (var i = 0; i < document.images.length; i++) {
    var im = document.images[i];
    out.push({alt: im.alt, w: im.naturalWidth, h: im.naturalHeight, complete: im.complete});
  }
  var pre = document.createElement('pre');
  pre.id = 'imgpipe-check';
  pre.textContent = JSON.stringify(out);
  document.body.appendChild(pre);
});
</script>"""


def _browser_flags(profile: Path) -> list[str]:
    return [
        "--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run", "--disable-background-networking",
        "--disable-component-update", "--disable-sync", "--disable-dev-shm-usage", f"--user-data-dir={profile}",
    ]


@pytest.mark.browser
@pytest.mark.skipif(_chromium() is None, reason="chromium not installed (apt-get install chromium)")
def test_report_in_headless_chromium(run, tmp_path):
    out, truth, path = run
    chromium = _chromium()
    # The report itself carries no script; a copy next to it (same relative links) gets the probe.
    probe = out / ".browser-check.html"
    probe.write_text(path.read_text(encoding="utf-8").replace("</body>", _CHECK_JS + "</body>"), encoding="utf-8")
    try:
        res = subprocess.run(
            [chromium, *_browser_flags(tmp_path / "profile"), "--virtual-time-budget=10000", "--dump-dom", probe.resolve().as_uri()],
            capture_output=True, text=True, timeout=120,
        )
    finally:
        probe.unlink()
    m = re.search(r'<pre id="imgpipe-check">(.*?)</pre>', res.stdout, re.S)
    assert m, f"no probe result; chromium exit {res.returncode}: {res.stderr[-2000:]}"
    images = json.loads(m.group(1).replace("&quot;", '"').replace("&amp;", "&"))
    n = len(truth["shots"])
    assert len(images) == (n - 1) + n + 2
    bad = [i for i in images if not (i["complete"] and i["w"] > 0 and i["h"] > 0)]
    assert not bad, bad
    shot = tmp_path / "report.png"
    res = subprocess.run(
        [chromium, *_browser_flags(tmp_path / "profile2"), "--window-size=1280,2000", "--hide-scrollbars",
         f"--screenshot={shot}", path.resolve().as_uri()],
        capture_output=True, text=True, timeout=120,
    )
    assert shot.is_file(), res.stderr[-2000:]
    img = cv2.imread(str(shot))
    assert img.shape[:2] == (2000, 1280)
    assert img.std() > 10  # rendered content, not a blank page


def test_highlighted_metrics_agree_with_the_verdict(run):
    """The cells the report marks are exactly the metrics qa.judge gives as reasons."""
    from imgpipe.config import QAThresholds

    out, _, path = run
    text = path.read_text()
    reason_metric = {
        "blurred": "sharpness_ratio", "underexposed": "luma_p50", "overexposed": "luma_p50",
        "clipped shadows": "clipped_dark", "clipped highlights": "clipped_bright",
        "glare": "glare_fraction", "glare spot": "glare_blob_px",
    }
    cols = ["sharpness_ratio", "luma_p1", "luma_p50", "luma_p99", "clipped_dark", "clipped_bright", "glare_fraction", "glare_blob_px"]
    seen_bad = 0
    for r in read_dataset_manifest(out):
        row = re.search(rf'<tr id="shot-{r.region}">(.*?)</tr>', text, re.S).group(1)
        cells = re.findall(r'<td class="num( bad)?">', row)[-len(cols):]
        marked = {c for c, bad in zip(cols, cells) if bad}
        expected = {reason_metric[x.split(":")[0]] for x in qa.judge(r.qa, QAThresholds())}
        assert marked == expected, r.region
        seen_bad += len(marked)
    assert seen_bad > 0  # the fixture has a glare region at least


def test_outline_includes_mask_holes(run):
    """Region 4's mask is an ellipse with a bore (a hole of radius 0.08 h): both are outlined."""
    out, truth, path = run
    refs = _parse(path)
    img = _decode_data_uri(next(i["src"] for i in refs.imgs if i.get("alt") == "region 4 input"))
    H = np.asarray(truth["shots"]["region_04.jpg"]["H"])
    w, h = SIZE
    s = img.shape[1] / w
    (centre,) = mask_outline_in_shot([np.array([[w // 2, h // 2]], float)], H)
    cx, cy = (centre[0] + 0.5) * s - 0.5
    r = int(h * 0.08) * s
    b, g, rr = (img[..., i].astype(int) for i in range(3))
    coloured = (np.maximum(np.maximum(b, g), rr) - np.minimum(np.minimum(b, g), rr)) > 80  # outline, not grey metal
    ys, xs = np.nonzero(coloured)
    d = np.hypot(xs - cx, ys - cy)
    ring = np.abs(d - r) < 3
    angles = np.degrees(np.arctan2(ys[ring] - cy, xs[ring] - cx))
    # the hole's outline goes all the way round: outline pixels in each of 8 sectors
    assert len(np.unique(((angles + 180) // 45).astype(int))) == 8


def test_drift_plot_one_legend_beside_all_panels_and_distinct_region_colours():
    """The legend is the figure's (the three panels keep one width: no gap), lists every region
    once, and no two regions share a colour and marker, also past 10 and 20 regions."""
    from imgpipe.dataset.records import ShotRecord, Status
    from imgpipe.dataset.report.plots import drift_figure, region_colours

    for n in (3, 12, 23, 40):
        style = region_colours(list(range(1, n + 1)))
        assert len(set(style.values())) == n
        assert len({c for c, _ in style.values()}) == n  # the colours alone differ too
    rng = np.random.default_rng(0)
    runs = [(f"run{i}", [ShotRecord(file=f"region_{k:02d}.jpg", region=k, status=Status.OK, registration=Registration(
        model="similarity", matches=100, inliers=90, inlier_ratio=0.9, rmse_px=0.3, shift_x_px=float(rng.normal()),
        shift_y_px=float(rng.normal()), rotation_deg=float(rng.normal()), scale=1.0)) for k in range(1, 24)])
        for i in range(4)]
    fig = drift_figure(runs, current="run2")
    from matplotlib.backends.backend_agg import FigureCanvasAgg

    FigureCanvasAgg(fig).draw()
    axes = fig.axes
    assert len(axes) == 3 and all(not ax.get_legend() for ax in axes)
    (legend,) = fig.legends
    assert [t.get_text() for t in legend.get_texts()] == [f"region {k}" for k in range(1, 24)]
    boxes = [ax.get_position() for ax in axes]
    assert max(b.x1 for b in boxes) - min(b.x1 for b in boxes) < 1e-6 and max(b.x0 for b in boxes) - min(b.x0 for b in boxes) < 1e-6
    # every panel draws region k in the same colour
    for k in (1, 11, 23):
        colours = {line.get_color() for ax in axes for line in ax.get_lines() if line.get_label() == f"region {k}"}
        assert len(colours) == 1


def test_report_shows_progress(run, tmp_path):
    """The report's steps are reported as they happen (one per shot, one per plot), and the command shows them."""
    out, truth, _ = run
    seen = []
    write_report(out, progress=lambda done, total, what: seen.append((done, total, what)))
    n = len(truth["shots"]) + 2
    assert [d for d, _, _ in seen] == list(range(n + 1)) and {t for _, t, _ in seen} == {n}
    assert seen[0][2].startswith("shot region_01") and seen[-1][2] == "written"
    res = CliRunner().invoke(app, ["report", str(out)])
    assert res.exit_code == 0, res.output
    assert re.search(rf"report\b.*\b{n}/{n}\b", res.stderr), res.stderr
