"""`imgpipe register` and `imgpipe process` as a user runs them."""

import json
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from imgpipe.synth import corner_error

FIXTURES = Path(__file__).resolve().parents[2] / "fixtures" / "workspace"


def imgpipe(*args, cwd=None, env=None):
    return subprocess.run([sys.executable, "-m", "imgpipe", *map(str, args)], capture_output=True, text=True, cwd=cwd, env=env, timeout=300)


@pytest.fixture()
def ws(tmp_path, warm_fixture_workspace):
    root = tmp_path / "ws"
    shutil.copytree(warm_fixture_workspace, root)
    return root


def test_register_json_is_one_object_with_the_true_matrix(ws):
    truth = json.loads((ws / "truth.json").read_text())
    r = imgpipe("register", ws / "calibration/part_1/region_02.jpg", ws / "capture/part_1/fixture/region_02.jpg", "--json")
    assert r.returncode == 0, r.stderr
    lines = r.stdout.strip().splitlines()
    assert len(lines) == 1
    obj = json.loads(lines[0])
    assert set(obj) == {"matrix", "ok", "reason", "matches", "inliers", "rmse_px", "model"}
    assert obj["ok"] is True and obj["reason"] is None and obj["model"] in ("similarity", "affine", "homography")
    err = corner_error(np.array(obj["matrix"]), np.array(truth["shots"]["region_02.jpg"]["H"]), tuple(truth["size"]))
    assert err <= 1.0


def test_register_rejected_fit_exits_1_with_null_matrix(ws):
    r = imgpipe("register", ws / "calibration/part_1/region_02.jpg", ws / "capture/part_1/fixture/region_05.jpg", "--json")
    assert r.returncode == 1, r.stderr
    obj = json.loads(r.stdout)
    assert obj["ok"] is False and obj["matrix"] is None and obj["reason"]


def test_register_bad_input_exits_2_naming_the_file(ws, tmp_path):
    empty = tmp_path / "empty.jpg"
    empty.write_bytes(b"")
    r = imgpipe("register", ws / "calibration/part_1/region_02.jpg", empty, "--json")
    assert r.returncode == 2
    assert json.loads(r.stdout)["ok"] is False
    assert "empty.jpg" in r.stderr and len([l for l in r.stderr.splitlines() if "error" in l]) == 1
    r = imgpipe("register", ws / "calibration/part_1/region_02.jpg", empty, "--model", "projective")
    assert r.returncode == 2 and "--model" in r.stderr


def test_register_model_option_is_honoured(ws):
    r = imgpipe("register", ws / "calibration/part_1/region_02.jpg", ws / "capture/part_1/fixture/region_02.jpg", "--json", "--model", "affine")
    obj = json.loads(r.stdout)
    assert obj["model"] == "affine"
    M = np.array(obj["matrix"])
    assert np.allclose(M[2], [0, 0, 1])


def test_process_command_writes_dataset_and_resumes(ws):
    env = {"IMGPIPE_WORKSPACE": str(ws), "PATH": "/usr/bin:/bin"}
    r = imgpipe("process", ws / "capture/part_1/fixture", "--workers", "1", "--json", env=env)
    assert r.returncode == 0, r.stderr
    obj = json.loads(r.stdout)
    assert obj["counts"]["ok"] + obj["counts"].get("flagged", 0) == 6
    out = ws / "dataset/part_1/fixture"
    assert sorted(p.name for p in out.glob("region_*.png")) == [f"region_{k:02d}.png" for k in range(1, 7)]
    assert (out / "manifest.csv").is_file()
    assert "summary" in r.stderr
    again = imgpipe("process", ws / "capture/part_1/fixture", "--workers", "1", "--json", env=env)
    assert "(6 reused)" in again.stderr


def test_process_exits_1_when_anything_is_quarantined(ws):
    (ws / "capture/part_1/fixture/region_03.jpg").write_bytes(b"")
    r = imgpipe("process", ws / "capture/part_1/fixture", "--workers", "1", "-w", ws)
    assert r.returncode == 1
    assert "quarantined" in r.stderr


def test_process_bad_folder_exits_2(ws):
    r = imgpipe("process", ws / "capture/part_1/nope", "-w", ws)
    assert r.returncode == 2 and "not found" in r.stderr and "Traceback" not in r.stderr


def test_process_json_gives_numbers_as_numbers(ws):
    env = {"IMGPIPE_WORKSPACE": str(ws), "PATH": "/usr/bin:/bin"}
    r = imgpipe("process", ws / "capture/part_1/fixture", "--workers", "1", "--json", env=env)
    assert r.returncode == 0, r.stderr
    obj = json.loads(r.stdout)
    truth = json.loads((ws / "truth.json").read_text())
    assert len(obj["rows"]) == 6 and obj["missing_regions"] == [] and obj["errors"] == []
    for row in obj["rows"]:
        for key in ("region", "matches", "inliers"):
            assert type(row[key]) is int, (key, row[key])
        for key in ("inlier_ratio", "rmse_px", "shift_x_px", "shift_y_px", "rotation_deg", "scale", "seconds", "luma_p50", "sharpness"):
            assert type(row[key]) is float, (key, row[key])
        assert isinstance(row["matrix"], list) and all(len(r) == 3 and all(type(v) is float for v in r) for r in row["matrix"])
        err = corner_error(np.array(row["matrix"]), np.array(truth["shots"][row["file"]]["H"]), tuple(truth["size"]))
        assert err <= 1.0
        assert row["status"] in ("ok", "flagged") and isinstance(row["reason"], str)


def test_choice_options_are_listed_and_checked():
    r = imgpipe("register", "--help", env={"COLUMNS": "200", "PATH": "/usr/bin:/bin"})
    assert r.returncode == 0
    assert "<auto|similarity|affine|homography>" in r.stdout
    r = imgpipe("export", "--help", env={"COLUMNS": "200", "PATH": "/usr/bin:/bin"})
    assert "<folder|anomalib|mvtec>" in r.stdout and "<label|region>" in r.stdout
    # Typer checks them: one line saying what is allowed
    r = imgpipe("register", "a.jpg", "b.jpg", "--model", "projective")
    flat = " ".join(l.strip(" │╭╮╰╯─") for l in r.stderr.splitlines())
    assert r.returncode == 2 and "'projective' is not one of 'auto', 'similarity', 'affine', 'homography'" in flat


def test_bad_input_is_one_line_above_the_table_at_80_columns(ws):
    run = ws / "capture/part_1/fixture"
    (run / "region_03.jpg").write_bytes(b"")
    (run / "manifest.json").unlink()
    (run / "region_05.jpg").unlink()
    r = imgpipe("process", run, "--workers", "1", "-w", ws, env={"COLUMNS": "80", "PATH": "/usr/bin:/bin"})
    assert r.returncode == 1
    lines = r.stderr.splitlines()
    msg = [i for i, l in enumerate(lines) if "region_03.jpg" in l and "empty file" in l]
    assert len(msg) == 1, r.stderr
    line = lines[msg[0]]
    assert line.startswith("quarantined region 3: ") and str(run / "region_03.jpg") in line and len(line) > 80
    title = next(i for i, l in enumerate(lines) if "part 1, run fixture" in l)
    assert msg[0] < title
    # the missing region is named, with what to do
    missing = [l for l in lines if l.startswith("missing: ")]
    assert len(missing) == 1 and "region(s) 5" in missing[0] and "imgpipe capture --part 1 --resume fixture" in missing[0]
    assert "1 region(s) missing" in r.stderr
    # and no table cell holds a reason: every table line fits 80 columns
    assert all(len(l) <= 80 for l in lines[title:] if l.startswith(("┃", "│", "┏", "┡", "└", "┗")))


def test_a_run_with_no_shots_exits_1_naming_the_regions(ws):
    empty = ws / "capture/part_1/empty"
    empty.mkdir()
    r = imgpipe("process", empty, "--workers", "1", "-w", ws, "--json")
    assert r.returncode == 1, r.stderr
    assert json.loads(r.stdout)["missing_regions"] == [1, 2, 3, 4, 5, 6]
    assert "no shot of region(s) 1, 2, 3, 4, 5, 6" in r.stderr and "no shots" in r.stderr


def test_full_disk_for_the_report_still_prints_the_summary_and_json(ws, monkeypatch):
    import errno

    from typer.testing import CliRunner

    import imgpipe.dataset.batch as batch
    from imgpipe.cli import app
    from imgpipe.imageio import OutputError

    def full(out_dir, **kw):
        raise OutputError(f"{out_dir}/report.html: cannot write (No space left on device)", errno.ENOSPC)

    monkeypatch.setattr(batch, "write_report", full)
    r = CliRunner().invoke(app, ["process", str(ws / "capture/part_1/fixture"), "-j", "1", "-w", str(ws), "--json"])
    assert r.exit_code == 1, r.output
    obj = json.loads(r.stdout)
    assert obj["counts"]["ok"] + obj["counts"]["flagged"] == 6 and obj["report"] is None
    assert len(obj["errors"]) == 1 and "report.html" in obj["errors"][0] and "imgpipe report" in obj["errors"][0]
    assert "summary: " in r.stderr and "report.html: not written" in r.stderr
