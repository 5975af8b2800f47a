"""Batch processing on the committed fixture workspace: ground truth, resume, bad input."""

import errno
import json
import os
import shutil
from pathlib import Path

import cv2
import numpy as np
import pytest

from imgpipe import imageio
from imgpipe.config import ConfigError
from imgpipe.core.masks import rasterize
from imgpipe.core.output import reference_output
from imgpipe.dataset.process import process_run
from imgpipe.dataset.records import COLUMNS, read_dataset_manifest
from imgpipe.synth import corner_error
from imgpipe.workspace import Workspace
from imgpipe.config import load_workspace_part

FIXTURES = Path(__file__).resolve().parents[2] / "fixtures" / "workspace"


@pytest.fixture()
def ws(tmp_path, warm_fixture_workspace):
    root = tmp_path / "ws"
    shutil.copytree(warm_fixture_workspace, root)
    return Workspace(root)


def run_dir(ws):
    return ws.capture_dir(1) / "fixture"


def _tree_state(folder):
    return {p: (p.stat().st_mtime_ns, imageio.sha256_file(p)) for p in sorted(Path(folder).rglob("*")) if p.is_file()}


def test_fixture_run_recovers_ground_truth_and_matches_the_plain_path(ws):
    truth = json.loads((ws.root / "truth.json").read_text())
    before = _tree_state(ws.root / "capture")
    res = process_run(run_dir(ws), workspace=ws, workers=1, report=False)
    assert _tree_state(ws.root / "capture") == before  # inputs never change
    assert res.count("ok") + res.count("flagged") == len(truth["shots"]), [(r.file, r.reason) for r in res.records]
    rows = {r.file: r for r in read_dataset_manifest(res.out_dir / "manifest.csv")}
    assert set(rows) == set(truth["shots"])
    part = load_workspace_part(ws, 1)
    for name, t in truth["shots"].items():
        r = rows[name]
        err = corner_error(r.matrix, np.array(t["H"]), tuple(truth["size"]))
        assert err <= truth["tolerances"]["corner_error_px"], (name, err)
        assert r.registration.model in ("similarity", "affine", "homography")
        assert r.registration.inliers >= part.processing.limits.min_inliers
        out = cv2.imread(str(res.out_dir / r.output))
        assert out.shape == (500, 500, 3)
        # Against the plain path with the *true* transform: registration and resampling together.
        region = part.region(t["region"])
        mask_img = imageio.read_image(region.mask.path, allow_gray=True).image if region.mask.kind == "image" else None
        mask = rasterize(region.mask, tuple(truth["size"]), image=mask_img)
        shot = cv2.imread(str(run_dir(ws) / name))
        ref = reference_output(shot, np.array(t["H"]), mask)
        d = np.abs(out.astype(int) - ref.astype(int))
        assert d.mean() < 3.0, (name, d.mean())


def test_rerun_skips_done_shots_and_force_redoes_them(ws):
    first = process_run(run_dir(ws), workspace=ws, workers=1, report=False)
    second = process_run(run_dir(ws), workspace=ws, workers=1, report=False)
    assert second.reused == len(first.records)
    assert [r.sha256 for r in second.records] == [r.sha256 for r in first.records]
    forced = process_run(run_dir(ws), workspace=ws, workers=1, force=True, report=False)
    assert forced.reused == 0
    assert [r.registration.matrix for r in forced.records] == [r.registration.matrix for r in first.records]  # deterministic


def test_changed_part_definition_invalidates_previous_results(ws):
    first = process_run(run_dir(ws), workspace=ws, workers=1, report=False)
    toml = ws.part_toml(1)
    toml.write_text(toml.read_text().replace('aspect = "stretch"', 'aspect = "pad"'))
    again = process_run(run_dir(ws), workspace=ws, workers=1, report=False)
    assert again.reused == 0
    assert all(a.params != b.params for a, b in zip(first.records, again.records))
    # Region 1's mask is a 1248x780 rect: padded to 500x312, the output has 94-row black bars,
    # also in this process, which has the stretched region cached from the first run.
    out = cv2.imread(str(again.out_dir / "region_01.png"))
    assert out[:93].max() == 0 and out[-93:].max() == 0 and out[250].max() > 0


def test_interrupted_run_resumes_without_half_written_files(ws):
    seen = []

    def progress(done, total, rec):
        if rec is not None:
            seen.append(rec.file)
            if len(seen) == 2:
                raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        process_run(run_dir(ws), workspace=ws, workers=1, progress=progress, report=False)
    out_dir = ws.dataset_dir(1, "fixture")
    assert not list(out_dir.glob(".*.tmp")) and not list(out_dir.glob("*.tmp"))
    assert {r.file for r in read_dataset_manifest(out_dir / "manifest.csv")} == set(seen)
    res = process_run(run_dir(ws), workspace=ws, workers=1, report=False)
    assert res.reused == 2 and res.ok and len(res.records) == 6


def test_two_workers_give_the_same_rows_as_one(ws, tmp_path):
    one = process_run(run_dir(ws), workspace=ws, workers=1, out=tmp_path / "a", report=False)
    two = process_run(run_dir(ws), workspace=ws, workers=2, out=tmp_path / "b", report=False)
    strip = lambda recs: [{k: v for k, v in r.to_json().items() if k != "seconds"} for r in recs]
    assert strip(one.records) == strip(two.records)
    for r in one.records:
        a = (tmp_path / "a" / "part_1" / "fixture" / r.output).read_bytes()
        b = (tmp_path / "b" / "part_1" / "fixture" / r.output).read_bytes()
        assert a == b


def test_manifest_has_the_documented_columns(ws):
    res = process_run(run_dir(ws), workspace=ws, workers=1, report=False)
    header = (res.out_dir / "manifest.csv").read_text().splitlines()[0].split(",")
    assert header == list(COLUMNS)
    for col in ("file", "sha256", "region", "status", "reason", "matches", "inliers", "rmse_px", "matrix", "output"):
        assert col in header


# --------------------------------------------------------------------------- bad input


def _bad_run(ws, tmp_path):
    """A run with the fixture's good shots plus one bad file per kind of fault, no manifest."""
    src = run_dir(ws)
    d = ws.capture_dir(1) / "bad"
    d.mkdir()
    good = (src / "region_01.jpg").read_bytes()
    (d / "region_01.jpg").write_bytes(b"")  # zero bytes
    (d / "region_02.jpg").write_bytes(good[: len(good) * 6 // 10])  # truncated
    corrupt = bytearray(good)
    corrupt[20:400] = os.urandom(380)
    (d / "region_03.jpg").write_bytes(bytes(corrupt))  # corrupt header
    (d / "region_04.jpg").write_text("this is not an image\n")
    small = cv2.imread(str(src / "region_05.jpg"))
    cv2.imwrite(str(d / "region_05.jpg"), cv2.resize(small, (780, 520)))  # wrong size
    gray = cv2.imread(str(src / "region_06.jpg"), cv2.IMREAD_GRAYSCALE)
    cv2.imwrite(str(d / "region_06.jpg"), gray)  # grayscale
    return d


def test_every_bad_shot_is_quarantined_with_a_one_line_reason_and_the_batch_goes_on(ws, tmp_path):
    d = _bad_run(ws, tmp_path)
    before = _tree_state(d)
    res = process_run(d, workspace=ws, workers=1, report=False)
    assert _tree_state(d) == before
    rows = {r.file: r for r in res.records}
    expect = {
        "region_01.jpg": "empty file",
        "region_02.jpg": "truncated",
        "region_03.jpg": "corrupt",
        "region_04.jpg": "not an image",
        "region_05.jpg": "differs from the calibration image",
        "region_06.jpg": "grayscale",
    }
    for name, word in expect.items():
        r = rows[name]
        assert r.status == "quarantined", (name, r)
        assert word in r.reason and name in r.reason and "\n" not in r.reason, (name, r.reason)
    assert not any(res.out_dir.glob("region_*.png"))
    assert not res.ok


def _single(ws, region, image, name=None):
    d = ws.capture_dir(1) / f"one_{region}"
    d.mkdir(exist_ok=True)
    p = d / (name or f"region_{region:02d}.jpg")
    cv2.imwrite(str(p), image, [cv2.IMWRITE_JPEG_QUALITY, 95])
    return d


@pytest.mark.parametrize(
    "kind,word",
    [("blank", "features"), ("saturated", "features"), ("noise", "")],
)
def test_blank_saturated_and_random_shots_are_rejected(ws, kind, word):
    h, w = 1040, 1560
    img = {
        "blank": np.full((h, w, 3), 90, np.uint8),
        "saturated": np.full((h, w, 3), 255, np.uint8),
        "noise": np.random.default_rng(1).integers(0, 255, (h, w, 3), dtype=np.uint8),
    }[kind]
    res = process_run(_single(ws, 1, img), workspace=ws, workers=1, report=False)
    (r,) = res.records
    assert r.status == "quarantined" and "registration rejected" in r.reason
    assert word in r.reason


def test_shot_of_the_wrong_region_is_rejected(ws):
    other = cv2.imread(str(run_dir(ws) / "region_03.jpg"))
    res = process_run(_single(ws, 1, other), workspace=ws, workers=1, report=False)
    (r,) = res.records
    assert r.status == "quarantined" and "registration rejected" in r.reason


def test_missing_calibration_image_and_mask_quarantine_only_their_regions(ws):
    (ws.part_dir(1) / "region_02.jpg").unlink()
    (ws.masks_dir(1) / "region_04.png").unlink()
    res = process_run(run_dir(ws), workspace=ws, workers=1, report=False)
    rows = {r.region: r for r in res.records}
    assert rows[2].status == "quarantined" and "calibration image not found" in rows[2].reason
    assert rows[4].status == "quarantined" and "mask image not found" in rows[4].reason
    assert all(rows[k].status in ("ok", "flagged") for k in (1, 3, 5, 6))


def test_black_mask_and_mask_outside_the_image(ws):
    cv2.imwrite(str(ws.masks_dir(1) / "region_04.png"), np.zeros((1040, 1560), np.uint8))
    res = process_run(run_dir(ws), workspace=ws, workers=1, report=False)
    rows = {r.region: r for r in res.records}
    assert "entirely black" in rows[4].reason and "region_04.png" in rows[4].reason
    # a mask outside the calibration image is bad input in part.toml, found when the part loads (issue 14 item 11)
    toml = ws.part_toml(1)
    toml.write_text(toml.read_text().replace("mask = { rect = [390, 260, 780, 520] }", "mask = { rect = [5000, 5000, 10, 10] }"))
    with pytest.raises(ConfigError, match=r"part.toml: key 'region\[6\] \(id 6\).mask': the rect lies outside the 1560x1040 px"):
        process_run(run_dir(ws), workspace=ws, workers=1, report=False)


def test_missing_part_toml_is_a_clear_error(ws):
    ws.part_toml(1).unlink()
    with pytest.raises(ConfigError, match="part.toml: part definition not found"):
        process_run(run_dir(ws), workspace=ws, workers=1, report=False)


def test_unwritable_output_folder_is_a_clear_error(ws, tmp_path):
    blocker = tmp_path / "not_a_folder"
    blocker.write_text("x")
    with pytest.raises(ConfigError, match="not writable"):
        process_run(run_dir(ws), workspace=ws, out=blocker, workers=1, report=False)


def test_full_disk_fails_each_write_clearly_and_keeps_going(ws, monkeypatch):
    import imgpipe.dataset.shot as shot

    def full(path, image, **kw):
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC), str(path))

    monkeypatch.setattr(shot, "write_png", full)
    res = process_run(run_dir(ws), workspace=ws, workers=1, report=False)
    assert len(res.records) == 6 and all(r.status == "failed" for r in res.records)
    assert all("No space left" in r.reason and "re-run" in r.reason for r in res.records)
    monkeypatch.undo()
    again = process_run(run_dir(ws), workspace=ws, workers=1, report=False)
    assert again.reused == 0 and again.ok


def test_unknown_files_and_superseded_attempts_are_reported(ws):
    d = ws.capture_dir(1) / "mixed"
    d.mkdir()
    src = run_dir(ws)
    shutil.copy(src / "region_01.jpg", d / "region_01.jpg")
    shutil.copy(src / "region_01.jpg", d / "region_01_a2.jpg")
    shutil.copy(src / "region_02.jpg", d / "photo.jpg")
    res = process_run(d, workspace=ws, workers=1, report=False)
    rows = {r.file: r for r in res.records}
    assert rows["region_01_a2.jpg"].status in ("ok", "flagged")
    assert rows["region_01.jpg"].status == "skipped" and "superseded by region_01_a2.jpg" in rows["region_01.jpg"].reason
    assert rows["photo.jpg"].status == "quarantined" and "does not name a region" in rows["photo.jpg"].reason


def test_corrupt_feature_cache_is_rebuilt(ws):
    for f in (ws.cache / "features").glob("*.ref"):
        f.write_bytes(b"not a reference")
    for f in list((ws.cache / "features").glob("*.geom.npz"))[:3]:
        f.write_bytes(b"PK\x03\x04 truncated")
    res = process_run(run_dir(ws), workspace=ws, workers=1, report=False)
    assert res.ok and len(res.records) == 6
    assert all(f.read_bytes() != b"not a reference" for f in (ws.cache / "features").glob("*.ref"))


# --------------------------------------------------------------------------- the shot record and its codec


def test_manifest_round_trips_byte_for_byte_and_json_has_numbers(ws, tmp_path):
    from imgpipe.dataset.records import write_dataset_manifest

    res = process_run(run_dir(ws), workspace=ws, workers=1, report=False)
    path = res.out_dir / "manifest.csv"
    again = tmp_path / "again.csv"
    write_dataset_manifest(again, read_dataset_manifest(path))
    assert again.read_bytes() == path.read_bytes()
    # what the batch returned is what the file holds
    assert [r.to_json() for r in read_dataset_manifest(path)] == [r.to_json() for r in res.records]
    for r in res.records:
        j = json.loads(json.dumps(r.to_json()))
        assert isinstance(j["region"], int) and isinstance(j["inliers"], int) and isinstance(j["rmse_px"], float)
        assert np.array_equal(np.array(j["matrix"]), r.matrix) and np.array(j["matrix"]).shape == (3, 3)
        assert all(isinstance(j[m], float) for m in r.qa) and j["status"] in ("ok", "flagged")


def test_manifest_cells_have_the_documented_formats():
    from imgpipe.dataset.records import Registration, ShotRecord, Status

    rec = ShotRecord(
        file="region_03.jpg", region=3, status=Status.FLAGGED, reason="glare: 0.2 > 0.1", sha256="ab" * 32,
        registration=Registration(model="affine", matches=812, inliers=640, inlier_ratio=640 / 812, rmse_px=0.412345678,
                                  matrix=((1.0, 0.001, 12.5), (-0.001, 1.0, -3.25), (0.0, 0.0, 1.0)),
                                  shift_x_px=12.3456789, shift_y_px=-3.25, rotation_deg=-0.0572958, scale=1.00000049),
        qa={"sharpness": 0.24547712, "sharpness_ratio": float("nan"), "glare_blob_px": 1475.0},
        output="region_03.png", params="0123456789abcdef", seconds=1.23456,
    )
    row = rec.to_row()
    assert list(row) == list(COLUMNS)
    assert (row["inlier_ratio"], row["rmse_px"], row["shift_x_px"], row["rotation_deg"], row["scale"], row["seconds"]) == (
        "0.7882", "0.4123", "12.346", "-0.0573", "1.000000", "1.235")
    assert row["matrix"] == "[[1.0, 0.001, 12.5], [-0.001, 1.0, -3.25], [0.0, 0.0, 1.0]]"
    assert (row["sharpness"], row["sharpness_ratio"], row["glare_blob_px"], row["luma_p50"]) == ("0.245477", "nan", "1475", "")
    back = ShotRecord.from_row(row)
    assert back.to_row() == row
    j = back.to_json()
    assert j["sharpness_ratio"] is None and j["luma_p50"] is None and j["glare_blob_px"] == 1475.0 and j["seconds"] == 1.235
    assert j["matrix"][0] == [1.0, 0.001, 12.5] and j["status"] == "flagged"


@pytest.mark.parametrize("column, cell, word", [
    ("rmse_px", "inf", "finite"), ("inliers", "many", "integer"), ("status", "great", "one of"), ("matrix", "[[1, 0]]", "3x3"),
    ("region", "0", ">= 1"),
])
def test_a_bad_manifest_cell_is_one_clear_line(tmp_path, column, cell, word):
    p = tmp_path / "manifest.csv"
    row = {"file": "region_01.jpg", "region": "1", "status": "ok", column: cell}
    p.write_text(",".join(row) + "\n" + ",".join(f'"{v}"' for v in row.values()) + "\n")
    with pytest.raises(ConfigError) as e:
        read_dataset_manifest(p)
    msg = str(e.value)
    assert str(p) in msg and "line 2" in msg and repr(column) in msg and word in msg and "\n" not in msg


def test_manifest_json_run_cannot_send_outputs_elsewhere(ws, tmp_path):
    for bad in ("/tmp/x", "../..", "a/b", "latest", ""):
        d = ws.capture_dir(1) / "sneaky"
        shutil.rmtree(d, ignore_errors=True)
        shutil.copytree(run_dir(ws), d)
        shots = [{"region": k, "file": f"region_{k:02d}.jpg"} for k in range(1, 7)]
        (d / "manifest.json").write_text(json.dumps({"part": 1, "run": bad, "shots": shots}))
        before = {p for p in tmp_path.rglob("*")} | {p for p in ws.root.rglob("*")}
        with pytest.raises(ConfigError, match="manifest.json: key 'run'"):
            process_run(d, workspace=ws, workers=1, out=tmp_path / "dataset", report=False)
        assert {p for p in tmp_path.rglob("*")} | {p for p in ws.root.rglob("*")} == before, bad


def test_a_run_with_no_shots_names_the_missing_regions(ws):
    empty = ws.capture_dir(1) / "empty"
    empty.mkdir()
    res = process_run(empty, workspace=ws, workers=1, report=False)
    assert res.records == [] and res.missing_regions == [1, 2, 3, 4, 5, 6] and not res.ok
    part_done = ws.capture_dir(1) / "half"
    shutil.copytree(run_dir(ws), part_done)
    (part_done / "manifest.json").unlink(missing_ok=True)  # else the shot list names them, and they are quarantined as not found
    for k in (2, 5):
        (part_done / f"region_{k:02d}.jpg").unlink()
    res = process_run(part_done, workspace=ws, workers=1, report=False)
    assert res.missing_regions == [2, 5] and not res.ok and all(r.status.written for r in res.records)


def test_a_region_without_calibration_image_or_mask_yet_is_quarantined(ws):
    from imgpipe.dataset.process import process_shot

    part = load_workspace_part(ws, 1)
    regions = [r.model_copy(update={"calibration": None}) if r.id == 3 else
               r.model_copy(update={"mask": None}) if r.id == 4 else r for r in part.regions]
    part = part.model_copy(update={"regions": regions})
    rec = process_shot(run_dir(ws) / "region_03.jpg", part, 3, out_path=None)
    assert rec.status == "quarantined" and rec.reason == "region 3 has no calibration image yet; run imgpipe calibrate --part 1"
    rec = process_shot(run_dir(ws) / "region_04.jpg", part, 4, out_path=None)
    assert rec.status == "quarantined" and rec.reason.startswith("region 4 has no mask yet; ") and "\n" not in rec.reason
    assert process_shot(run_dir(ws) / "region_01.jpg", part, 1, out_path=None).status.written


def test_full_disk_for_the_report_still_gives_the_dataset_and_says_so(ws, monkeypatch):
    import imgpipe.dataset.batch as batch

    def full(*a, **k):
        raise imageio.OutputError("report.html: No space left on device", errno.ENOSPC)

    monkeypatch.setattr(batch, "write_report", full)
    res = process_run(run_dir(ws), workspace=ws, workers=1)
    assert len(res.records) == 6 and all(r.status.written for r in res.records)
    assert res.report is None and "report.html" in res.report_error and "imgpipe report" in res.report_error
