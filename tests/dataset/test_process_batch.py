"""Issue 12: the report from the workers' thumbnails, SVG plots, many runs on one pool, the feature cache cap."""

import base64
import json
import os
import re
import shutil
import subprocess
import sys
import xml.etree.ElementTree as ET
from pathlib import Path

import cv2
import numpy as np
import pytest
from typer.testing import CliRunner

from imgpipe.cli import app
from imgpipe.dataset.process import find_runs, process_run, process_runs, prune_feature_cache
from imgpipe.dataset.records import Registration, ShotRecord, Status, read_dataset_manifest
from imgpipe.dataset.report import write_report
from imgpipe.dataset.report.svg import drift_svg, qa_svg
from imgpipe.dataset.report.thumbs import THUMBS_DIR, mask_outline_in_shot
from imgpipe.config import QAThresholds, load_workspace_part
from imgpipe.workspace import Workspace, set_latest

SVG = "{http://www.w3.org/2000/svg}"


@pytest.fixture()
def ws(tmp_path, warm_fixture_workspace):
    root = tmp_path / "ws"
    shutil.copytree(warm_fixture_workspace, root)
    return Workspace(root)


def _imgs(html: str) -> dict[str, str]:
    return dict((alt, src) for src, alt in re.findall(r'<img[^>]*src="([^"]+)"[^>]*alt="([^"]+)"', html))


def _decode(uri: str) -> np.ndarray:
    return cv2.imdecode(np.frombuffer(base64.b64decode(uri.split(",", 1)[1]), np.uint8), cv2.IMREAD_COLOR)


def test_report_comes_from_the_workers_thumbnails_without_the_shots(ws):
    """After processing, the report is rebuilt with the capture folder gone: every shot still has its input
    thumbnail, and the outline drawn by the worker lies on the mask mapped by the recorded matrix."""
    res = process_run(ws.capture_dir(1) / "fixture", workspace=ws, workers=1)
    assert res.report is not None and (res.out_dir / THUMBS_DIR).is_dir()
    decoded = [r for r in res.records if r.registration is not None]
    assert len(list((res.out_dir / THUMBS_DIR).glob("*.in.jpg"))) == len(decoded)
    # a re-run with --strict changes the verdict of the flagged shots: their thumbnails are replaced, not added
    flagged = [r.file for r in res.records if r.status == Status.FLAGGED]
    assert flagged
    res = process_run(ws.capture_dir(1) / "fixture", workspace=ws, workers=1, force=True, strict=True)
    names = sorted(p.name for p in (res.out_dir / THUMBS_DIR).iterdir())
    assert len([n for n in names if n.endswith(".in.jpg")]) == len(decoded)
    assert all(any(n.startswith(f + ".") and ".quarantined.in" in n for n in names) for f in flagged)
    # ...and the outputs the first run wrote for them are gone: the folder holds only what manifest.csv calls written
    rows = read_dataset_manifest(res.out_dir)
    pngs = sorted(p.name for p in res.out_dir.glob("*.png"))
    assert pngs == sorted(r.output for r in rows if r.status.written)
    assert len(pngs) < len(decoded)
    decoded = [r for r in res.records if r.registration is not None]
    shutil.move(ws.capture, ws.root / "capture-moved")  # the report must not need the shots
    html = write_report(res.out_dir).read_text()
    imgs = _imgs(html)
    for r in decoded:
        assert f"region {r.region} input" in imgs, r.region
    assert sum(a.endswith(" output") for a in imgs) == sum(r.status.written for r in res.records)
    assert 'alt="region 2 input"' in html and "mask outline not drawn" not in html.split('id="shot-2"')[1].split("</tr>")[0]
    # region 1: a rect mask [0.1w, 0.12h, 0.8w, 0.75h]; its outline (status colour ok = green) where the matrix maps it
    rec = next(r for r in res.records if r.region == 1)
    assert rec.status == Status.OK
    part = load_workspace_part(ws, 1)
    from imgpipe.imageio import image_size

    w, h = image_size(part.region(1).calibration)
    img = _decode(imgs["region 1 input"])
    x, y, rw, rh = round(w * 0.1), round(h * 0.12), round(w * 0.8), round(h * 0.75)
    rect = np.array([[x - 0.5, y - 0.5], [x + rw - 0.5, y - 0.5], [x + rw - 0.5, y + rh - 0.5], [x - 0.5, y + rh - 0.5]])
    (shot_rect,) = mask_outline_in_shot([rect], rec.matrix)
    s = img.shape[1] / w
    expected = (shot_rect + 0.5) * s - 0.5
    b, g, rr = (img[..., i].astype(int) for i in range(3))
    ys, xs = np.nonzero((g > 150) & (g - rr > 60) & (g - b > 60))
    assert len(xs) > 200
    edges = np.zeros(img.shape[:2], np.uint8)
    cv2.polylines(edges, [np.round(expected).astype(np.int32).reshape(-1, 1, 2)], True, 255, 1)
    dist = cv2.distanceTransform(255 - edges, cv2.DIST_L2, 3)
    assert np.percentile(dist[ys, xs], 95) <= 2.5
    for cx, cy in expected:
        assert np.min(np.hypot(xs - cx, ys - cy)) < 4


def test_process_and_report_never_import_matplotlib(ws):
    code = (
        "import sys; from imgpipe.dataset.process import process_run; from imgpipe.workspace import Workspace; from pathlib import Path; "
        f"r = process_run({str(ws.capture_dir(1) / 'fixture')!r}, workspace=Workspace(Path({str(ws.root)!r})), workers=1); "
        "assert r.report is not None; print('matplotlib' in sys.modules)"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300,
                         env={**os.environ, "PYTHONPATH": str(Path(__file__).resolve().parents[2])})
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "False"


def _records(n_regions, n_runs, seed=0):
    rng = np.random.default_rng(seed)
    return [(f"run{i}", [ShotRecord(file=f"region_{k:02d}.jpg", region=k, status=Status.OK, registration=Registration(
        model="similarity", matches=100, inliers=90, inlier_ratio=0.9, rmse_px=0.3, shift_x_px=float(rng.normal()),
        shift_y_px=float(rng.normal()), rotation_deg=float(rng.normal()), scale=1.0)) for k in range(1, n_regions + 1)])
        for i in range(n_runs)]


def test_drift_svg_has_every_region_once_in_one_legend_and_points_where_the_values_are():
    runs = _records(23, 4)
    root = ET.fromstring(drift_svg(runs, current="run2"))
    legend = [t.text for g in root.iter(f"{SVG}g") if g.get("class") == "legend-entry" for t in g.iter(f"{SVG}text")]
    assert legend == [f"region {k}" for k in range(1, 24)]
    series = [p for p in root.iter(f"{SVG}polyline") if p.get("class") == "series"]
    assert len(series) == 23 * 3
    for k in (1, 11, 23):  # one colour per region in all three panels, and different regions differ
        assert len({p.get("stroke") for p in series if p.get("data-region") == str(k)}) == 1
    assert len({p.get("stroke") for p in series}) == 23
    # the shift x panel: y px is linear in the value, higher values higher up
    xs = [p for p in series[:23]]
    vals = {k: [r.registration.shift_x_px for _, rows in runs for r in rows if r.region == k] for k in range(1, 24)}
    pts = [(float(v), float(xy.split(",")[1])) for p in xs for v, xy in zip(vals[int(p.get("data-region"))], p.get("points").split())]
    a, b = np.polyfit([v for v, _ in pts], [y for _, y in pts], 1)
    assert a < 0 and np.max(np.abs(np.polyval([a, b], [v for v, _ in pts]) - [y for _, y in pts])) < 0.2


def test_qa_svg_draws_thresholds_and_status_colours():
    rows = [r.replace(qa={"sharpness_ratio": 0.5 + 0.1 * r.region, "luma_p50": 120.0}, status=Status.FLAGGED if r.region == 2 else Status.OK)
            for _, rs in _records(5, 1) for r in rs]
    root = ET.fromstring(qa_svg(rows, QAThresholds()))
    thresholds = [l for l in root.iter(f"{SVG}line") if l.get("class") == "threshold"]
    assert len(thresholds) >= 3
    titles = [c.find(f"{SVG}title").text for c in root.iter(f"{SVG}circle")]
    assert "region 2 (flagged): sharpness / calibration 0.7" in titles


def _two_runs(ws):
    a = ws.capture_dir(1) / "fixture"
    b = ws.capture_dir(1) / "second"
    shutil.copytree(a, b)
    man = b / "manifest.json"
    if man.is_file():  # its shot list names the run: a copy must be renamed there too
        man.write_text(json.dumps({**json.loads(man.read_text()), "run": "second"}))
    set_latest(ws.capture_dir(1), "second")
    return a, b


def test_two_run_folders_writing_one_dataset_folder_are_refused_and_the_rest_goes_on(ws):
    a = ws.capture_dir(1) / "fixture"
    shutil.copytree(a, ws.capture_dir(1) / "copy")  # its manifest.json still says run "fixture"
    batch = process_runs([ws.capture_dir(1)], workspace=ws, workers=1, report=False)
    assert [r.run for r in batch.runs] == ["fixture"]
    (err,) = batch.errors
    assert "copy" in err and "same dataset folder" in err


def test_many_runs_each_once_one_pool_same_records_as_alone(ws, tmp_path):
    a, b = _two_runs(ws)
    assert find_runs([ws.capture, ws.capture_dir(1), a, ws.capture_dir(1) / "latest", b]) == [a.resolve(), b.resolve()]
    seen = []
    batch = process_runs([ws.capture_dir(1), a, b], workspace=ws, workers=2, progress=lambda d, t, w: seen.append((d, t, w)))
    assert not batch.errors and [r.run for r in batch.runs] == ["fixture", "second"]
    n = sum(len(r.records) for r in batch.runs)
    assert n == 2 * len(read_dataset_manifest(ws.dataset_dir(1, "fixture")))
    assert {t for _, t, _ in seen} == {n} and seen[-1][0] == n
    assert any(w.startswith("part_1/second: ") for _, _, w in seen)
    for r in batch.runs:
        assert r.report is not None and r.report.is_file()
    alone = process_run(a, workspace=ws, workers=1, out=tmp_path / "alone", force=True, report=False)
    for x, y in zip(alone.records, batch.runs[1].records):
        assert (x.file, x.sha256, x.status, x.matrix is None) == (y.file, y.sha256, y.status, y.matrix is None)
        if x.matrix is not None:
            np.testing.assert_allclose(x.matrix, y.matrix, atol=1e-9)
    again = process_runs([ws.capture], workspace=ws, workers=2)
    assert again.reused == n


def test_cli_many_runs_one_summary_and_json_covering_all(ws):
    a, b = _two_runs(ws)
    r = CliRunner().invoke(app, ["process", str(ws.capture_dir(1)), str(a), "-j", "1", "-w", str(ws.root), "--json"])
    assert r.exit_code == 0, r.output
    obj = json.loads(r.stdout)
    assert [x["run"] for x in obj["runs"]] == ["fixture", "second"]
    assert obj["counts"]["ok"] + obj["counts"]["flagged"] == sum(x["counts"]["ok"] + x["counts"]["flagged"] for x in obj["runs"]) == 12
    assert len([l for l in r.stderr.splitlines() if l.startswith("summary:")]) == 1
    assert "2 runs" in r.stderr
    bad = CliRunner().invoke(app, ["process", str(a), str(ws.root / "nope"), "-w", str(ws.root)])
    assert bad.exit_code == 2 and "nope" in bad.stderr


def _entry(d: Path, key: str, mb: float, age_s: float):
    for suffix, frac in ((".ref", 0.8), (".geom.npz", 0.2)):
        p = d / f"{key}{suffix}"
        p.write_bytes(b"\0" * int(mb * 1e6 * frac))
        t = os.stat(p).st_mtime - age_s
        os.utime(p, (t, t))


def test_prune_removes_least_recently_used_until_under_the_cap(tmp_path):
    d = tmp_path / "features"
    d.mkdir()
    for key, age in (("old", 300), ("mid", 200), ("new", 100)):
        _entry(d, key, 1.0, age)
    res = prune_feature_cache(d, max_mb=2.5)
    assert (res.removed, res.kept, res.freed_bytes) == (1, 2, 1_000_000)
    assert sorted(p.name for p in d.iterdir()) == ["mid.geom.npz", "mid.ref", "new.geom.npz", "new.ref"]
    assert prune_feature_cache(d, max_mb=2.5).removed == 0
    r = CliRunner().invoke(app, ["cache", "prune", "--max-mb", "0", "-w", str(tmp_path / "nows")])
    assert r.exit_code == 0 and "removed 0 region(s)" in r.stderr
    with pytest.raises(ValueError):
        prune_feature_cache(d, max_mb=float("nan"))


def test_processing_marks_its_cache_entries_used_so_prune_keeps_them(ws):
    cache = ws.cache / "features"
    used = sorted(cache.glob("*.ref"))
    assert used
    for p in cache.iterdir():  # everything looks old
        os.utime(p, (1_000_000, 1_000_000))
    _entry(cache, "stale", 0.5, 0)
    for p in cache.glob("stale*"):
        os.utime(p, (2_000_000, 2_000_000))  # newer than the real entries before the run
    process_run(ws.capture_dir(1) / "fixture", workspace=ws, workers=1, report=False, force=True, cache_max_mb=None)
    total = sum(p.stat().st_size for p in cache.iterdir())
    res = prune_feature_cache(cache, max_mb=(total - 1) / 1e6)
    assert res.removed == 1 and not list(cache.glob("stale*")) and sorted(cache.glob("*.ref")) == used
    r = CliRunner().invoke(app, ["cache", "prune", "--max-mb", "0", "-w", str(ws.root)])
    assert r.exit_code == 0 and re.search(rf"removed {len(used)} region\(s\)", r.stderr), r.stderr
    assert not list(cache.iterdir())
