"""Edge cases of processing (issue 27): a bad shot list, a full disk under --force, refused shots in the report."""

import errno
import json
import re
import shutil
from pathlib import Path

import numpy as np
import pytest

from imgpipe import imageio
from imgpipe.config import ConfigError
from imgpipe.dataset.process import process_run
from imgpipe.dataset.records import read_dataset_manifest
from imgpipe.dataset.report import build_report
from imgpipe.workspace import Workspace


@pytest.fixture()
def ws(tmp_path, warm_fixture_workspace):
    root = tmp_path / "ws"
    shutil.copytree(warm_fixture_workspace, root)
    return Workspace(root)


def _run(ws):
    return ws.capture_dir(1) / "fixture"


def _shot_list(ws):
    return json.loads((_run(ws) / "manifest.json").read_text())


def _write_shot_list(ws, man):
    (_run(ws) / "manifest.json").write_text(json.dumps(man))


# --------------------------------------------------------------------------- the shot list (manifest.json)


@pytest.mark.parametrize("region, shown", [(-3, "-3"), (0, "0"), ("x", '"x"'), (2.5, "2.5"), (True, "true"), ([1], "a list of 1"),
                                           (None, "null"), (10**7, "10000000")])
def test_a_shot_list_region_that_is_not_a_region_number_refuses_that_shot_alone(ws, region, shown):
    from imgpipe.dataset.discover import discover_shots

    man = _shot_list(ws)
    man["shots"][2]["region"] = region
    _write_shot_list(ws, man)
    part, run, shots = discover_shots(_run(ws))
    assert (part, run, len(shots)) == (1, "fixture", 6)
    assert [s.region for s in shots] == [1, 2, None, 4, 5, 6] and [s.problem is None for s in shots].count(False) == 1
    assert shots[2].path.name == "region_03.jpg" and shots[2].sha256 == man["shots"][2]["sha256"]
    assert f"key 'shots[2].region': expected a region number 1..999999, got {shown};" in shots[2].problem


def test_a_shot_list_region_as_decimal_digits_still_reads():
    from imgpipe.dataset.discover import _listed_id

    assert [_listed_id(v) for v in ("7", 7, "07", " 7", "7.0", "", "٣")] == [7, 7, 7, None, None, None, None]


@pytest.mark.parametrize("region", [-3, "x"])
def test_a_shot_with_a_bad_region_is_refused_with_its_reason_and_the_run_goes_on(ws, region):
    man = _shot_list(ws)
    man["shots"][2]["region"] = region  # region_03.jpg
    _write_shot_list(ws, man)
    res = process_run(_run(ws), workspace=ws, workers=1)  # the report reads manifest.csv back
    rows = {r.file: r for r in res.records}
    bad = rows["region_03.jpg"]
    assert bad.status == "quarantined" and bad.region is None, bad
    assert "key 'shots[2].region'" in bad.reason and "expected a region number" in bad.reason and "\n" not in bad.reason
    assert all(r.status.written for f, r in rows.items() if f != "region_03.jpg")
    assert res.missing_regions == [3] and res.report is not None and res.report_error is None
    # manifest.csv reads back (no "re-process the run (imgpipe process --force)"), and a re-run goes on
    assert {r.file: r.status for r in read_dataset_manifest(res.out_dir)} == {f: r.status for f, r in rows.items()}
    again = process_run(_run(ws), workspace=ws, workers=1, report=False)
    assert again.reused == len(rows) - 1
    assert [(r.file, r.status, r.reason) for r in again.records] == [(r.file, r.status, r.reason) for r in res.records]


@pytest.mark.parametrize("key, value, words", [
    ("part", "../x", ["key 'part'", "expected a part number", '"../x"']),
    ("part", -1, ["key 'part'", "expected a part number"]),
    ("part", True, ["key 'part'", "expected a part number"]),
    ("shots", "x", ["key 'shots'", "expected a list"]),
    ("shots", {"region": 1}, ["key 'shots'", "expected a list"]),
    ("shots", ["x"], ["key 'shots[0]'", "expected {'region'"]),
    ("shots", [{"region": 1, "file": 5}], ["key 'shots[0].file'", "plain file name"]),
    ("shots", [{"region": 1, "file": "../region_01.jpg"}], ["key 'shots[0].file'", "plain file name"]),
    ("shots", None, ["key 'shots'", "expected a list"]),
])
def test_a_bad_part_or_shots_key_is_one_line_naming_the_key(ws, tmp_path, key, value, words):
    man = _shot_list(ws)
    man[key] = value
    _write_shot_list(ws, man)
    with pytest.raises(ConfigError) as e:
        process_run(_run(ws), workspace=ws, workers=1, out=tmp_path / "out", report=False)
    msg = str(e.value)
    assert "manifest.json" in msg and "\n" not in msg and all(w in msg for w in words), msg
    assert "invalid literal" not in msg and "string indices" not in msg
    assert not (tmp_path / "out").exists()  # refused before anything is written


@pytest.mark.parametrize("text, word", [("[1, 2]", "got a JSON list"), ('{"run": "fixture"}', "key 'part': missing"),
                                        ("{not json", "not a readable JSON shot list")])
def test_a_shot_list_that_is_not_the_expected_object_is_one_line(ws, text, word):
    (_run(ws) / "manifest.json").write_text(text)
    with pytest.raises(ConfigError, match=word) as e:
        process_run(_run(ws), workspace=ws, workers=1, report=False)
    assert "\n" not in str(e.value)


def test_the_cli_refuses_a_bad_region_by_itself_and_exits_1(ws):
    from typer.testing import CliRunner

    from imgpipe.cli import app

    man = _shot_list(ws)
    man["shots"][0]["region"] = -3
    _write_shot_list(ws, man)
    r = CliRunner().invoke(app, ["process", str(_run(ws)), "--workspace", str(ws.root), "--workers", "1"])
    assert r.exit_code == 1, r.output
    assert "key 'shots[0].region'" in r.output and "re-process the run" not in r.output


# --------------------------------------------------------------------------- --force on a full disk


def test_force_on_a_full_disk_never_removes_an_output_that_manifest_csv_still_calls_ok(ws, monkeypatch):
    import imgpipe.dataset.records as records
    import imgpipe.dataset.shot as shot

    first = process_run(_run(ws), workspace=ws, workers=1, report=False)
    assert first.ok
    out_dir = first.out_dir
    before = {p.name: p.read_bytes() for p in out_dir.glob("region_*.png")}
    assert len(before) == 6

    def full(path, *a, **k):
        raise imageio.OutputError(f"{path}: disk full (or quota exceeded); free space or write elsewhere", errno.ENOSPC)

    monkeypatch.setattr(shot, "write_png", full)  # the outputs do not fit ...
    monkeypatch.setattr(records, "atomic_write_bytes", full)  # ... and neither does manifest.csv
    res = process_run(_run(ws), workspace=ws, workers=1, force=True, report=False)
    assert all(r.status == "failed" for r in res.records) and res.manifest_error and not res.ok
    monkeypatch.undo()
    on_disk = read_dataset_manifest(out_dir)
    assert [r.status for r in on_disk] == [r.status for r in first.records]  # the old rows: all ok
    for r in on_disk:  # every row manifest.csv calls ok names an output that is there, unchanged
        assert r.status.written and (out_dir / r.output).read_bytes() == before[r.output], r.file
    again = process_run(_run(ws), workspace=ws, workers=1, force=True, report=False)
    assert again.ok and {p.name for p in out_dir.glob("region_*.png")} == set(before)


def test_a_failed_output_is_removed_once_manifest_csv_durably_says_failed(ws, monkeypatch):
    import imgpipe.dataset.shot as shot

    first = process_run(_run(ws), workspace=ws, workers=1, report=False)

    def full(path, *a, **k):
        raise imageio.OutputError(f"{path}: disk full (or quota exceeded); free space or write elsewhere", errno.ENOSPC)

    monkeypatch.setattr(shot, "write_png", full)  # manifest.csv still fits
    res = process_run(_run(ws), workspace=ws, workers=1, force=True, report=False)
    assert res.manifest_error is None and all(r.status == "failed" for r in read_dataset_manifest(first.out_dir))
    assert not list(first.out_dir.glob("region_*.png"))  # no image that manifest.csv calls failed


# --------------------------------------------------------------------------- the report and refused shots


def _png_of_size(w: int, h: int) -> bytes:
    """A valid grey PNG of w x h px, made row by row (never the whole image in memory)."""
    import struct
    import zlib

    def chunk(kind: bytes, data: bytes) -> bytes:
        return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data) & 0xFFFFFFFF)

    z = zlib.compressobj(9)
    row = b"\x00" + b"\x80" * w
    idat = b"".join(z.compress(row) for _ in range(h)) + z.flush()
    return (b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", struct.pack(">IIBBBBB", w, h, 8, 0, 0, 0, 0))
            + chunk(b"IDAT", idat) + chunk(b"IEND", b""))


def test_the_report_never_decodes_a_refused_shot_and_shows_a_placeholder(ws, monkeypatch):
    import imgpipe.dataset.report as report

    bad = _run(ws) / "region_03.jpg"
    bad.write_bytes(_png_of_size(2500, 1800))  # not the calibration image's size: quarantined from its header
    decoded = []
    real = report.read_image

    def spy(path, *a, **k):
        decoded.append(Path(path).name)
        return real(path, *a, **k)

    monkeypatch.setattr(report, "read_image", spy)
    res = process_run(_run(ws), workspace=ws, workers=1)
    rows = {r.file: r for r in res.records}
    assert rows["region_03.jpg"].status == "quarantined" and "differs from the calibration image" in rows["region_03.jpg"].reason
    assert "region_03.jpg" not in decoded, decoded
    html = res.report.read_text(encoding="utf-8")
    imgs = {alt: src for src, alt in re.findall(r'<img src="(data:image/jpeg;base64,[^"]+)" alt="(region \d+ input)"', html)}
    assert set(imgs) == {f"region {k} input" for k in range(1, 7)}  # every shot has its picture ...
    ph = _decode_jpeg(imgs["region 3 input"])
    assert ph.shape[1] == 360 and ph.shape[0] < 200 and "not decoded" in html  # ... region 3 the placeholder
    # a run without the workers' thumbnails (an older version's): the accepted shots are decoded, the refused one never
    shutil.rmtree(res.out_dir / ".thumbs")
    decoded.clear()
    data = build_report(res.out_dir)
    assert "region_03.jpg" not in decoded and len(decoded) >= 5, decoded
    shots = {s.record.region: s for s in data.shots}
    assert shots[3].input_thumb is not None and "not decoded" in shots[3].input_note
    assert all(shots[k].input_thumb is not None and shots[k].input_note == "" for k in (1, 2, 4, 5, 6))


def test_the_report_does_not_decode_a_shot_whose_bytes_changed_since_it_was_processed(ws, monkeypatch):
    import imgpipe.dataset.report as report

    res = process_run(_run(ws), workspace=ws, workers=1, report=False)
    shutil.rmtree(res.out_dir / ".thumbs")  # an older version's run: the report would decode the shots
    (_run(ws) / "region_02.jpg").write_bytes(_png_of_size(3000, 2000))  # swapped after processing
    decoded = []
    real = report.read_image
    monkeypatch.setattr(report, "read_image", lambda path, *a, **k: decoded.append(Path(path).name) or real(path, *a, **k))
    shots = {s.record.region: s for s in build_report(res.out_dir).shots}
    assert "region_02.jpg" not in decoded and "changed since it was processed" in shots[2].input_note
    assert "region_01.jpg" in decoded


def _decode_jpeg(uri: str) -> np.ndarray:
    import base64

    import cv2

    return cv2.imdecode(np.frombuffer(base64.b64decode(uri.split(",", 1)[1]), np.uint8), cv2.IMREAD_COLOR)
