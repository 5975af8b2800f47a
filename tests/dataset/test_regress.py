"""`imgpipe regress` on the committed fixtures: passing as committed, failing on perturbed outputs, truth and QA."""

from __future__ import annotations

import json
import re
import shutil
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from imgpipe.dataset import regress as rg
from imgpipe.cli import app
from imgpipe.imageio import read_image, write_png
from imgpipe.dataset.records import read_dataset_manifest

FIXTURES = Path(__file__).resolve().parents[2] / "fixtures"


def _copy_fixtures(dst: Path) -> Path:
    shutil.copytree(FIXTURES / "workspace", dst / "workspace")
    if (FIXTURES / "golden").is_dir():
        shutil.copytree(FIXTURES / "golden", dst / "golden")
    return dst


@pytest.fixture(scope="module")
def committed(tmp_path_factory):
    """One pipeline run on the committed fixtures, through the CLI (the passing case), outputs kept."""
    if not (FIXTURES / "golden" / rg.GOLDEN_QA).is_file():
        pytest.fail("fixtures/golden/ is missing: run `imgpipe regress --update-golden` and commit fixtures/golden/")
    base = tmp_path_factory.mktemp("regress")
    junit = base / "junit.xml"
    res = CliRunner().invoke(app, ["regress", str(FIXTURES), "--junit", str(junit), "--out", str(base / "run")])
    out_dir = base / "run" / "workspace" / "dataset" / "part_1" / "fixture"
    return res, junit, out_dir, read_dataset_manifest(out_dir)


def test_committed_fixtures_pass(committed):
    res, junit, out_dir, rows = committed
    assert res.exit_code == 0, res.output
    assert "no regression" in res.output
    suite = ET.parse(junit).getroot().find("testsuite")
    fx = rg.locate(FIXTURES)
    cases = list(suite.iter("testcase"))
    assert int(suite.get("tests")) == len(cases) == len(fx.truth["shots"]) * len(rg.CHECKS) and suite.get("failures") == "0"
    # one testcase per check of each shot
    assert sorted((tc.get("classname").rsplit(".fixture.", 1)[1], tc.get("name")) for tc in cases) == sorted(
        (f, c) for f in fx.truth["shots"] for c in rg.CHECKS)
    assert not any(tc.find("failure") is not None for tc in cases)
    # the committed fixtures themselves are untouched (the run used a copy)
    assert not (FIXTURES / "workspace" / "dataset").exists()
    assert not (FIXTURES / "workspace" / ".imgpipe-cache").exists()


def test_compare_measures_against_ground_truth(committed, tmp_path):
    _, _, out_dir, rows = committed
    fx = rg.locate(_copy_fixtures(tmp_path))
    results = rg.compare(fx, rows, out_dir)
    assert all(r.passed for r in results), [r.failures for r in results]
    for r in results:
        assert r.corner_error_px <= fx.tolerances["corner_error_px"]
        assert r.psnr_db >= fx.tolerances["min_psnr_db"]


def test_perturbed_output_fails_with_the_expected_psnr(committed, tmp_path):
    _, _, out_dir, rows = committed
    fx = rg.locate(_copy_fixtures(tmp_path / "fx"))
    run = tmp_path / "run"
    shutil.copytree(out_dir, run)
    img = read_image(run / "region_03.png").image
    noise = np.random.default_rng(0).normal(0, 4.0, img.shape)
    write_png(run / "region_03.png", np.clip(img + noise, 0, 255).round().astype(np.uint8))
    results = {r.file: r for r in rg.compare(fx, rows, run)}
    bad = results.pop("region_03.jpg")
    assert {c for c, _ in bad.failures} == {"output"}
    # Gaussian noise of sigma 4 grey levels: PSNR = 20 log10(255 / 4) = 36.1 dB (a little higher: clipping)
    assert bad.psnr_db == pytest.approx(20 * np.log10(255 / 4.0), abs=0.6)
    assert bad.corner_error_px <= fx.tolerances["corner_error_px"]  # the transform did not change
    assert all(r.passed for r in results.values())
    xml_path = rg.write_junit(rg.RegressionResult(fixtures=fx, shots=[bad, *results.values()], out_dir=run), tmp_path / "j.xml")
    suite = ET.parse(xml_path).getroot().find("testsuite")
    assert suite.get("failures") == "1"
    failing = [tc for tc in suite.iter("testcase") if tc.find("failure") is not None]
    assert [(tc.get("classname").rsplit(".", 2)[-2:], tc.get("name")) for tc in failing] == [(["region_03", "jpg"], "output")]
    assert [f.get("type") for f in failing[0].iter("failure")] == ["output"]
    assert "PSNR" in failing[0].find("failure").get("message")


def test_wrong_transform_fails(committed, tmp_path):
    _, _, out_dir, rows = committed
    root = _copy_fixtures(tmp_path)
    truth_path = root / "workspace" / "truth.json"
    truth = json.loads(truth_path.read_text())
    H = np.asarray(truth["shots"]["region_01.jpg"]["H"])
    # the "true" transform moved by 3 px in calibration px: every corner is 3 px off
    truth["shots"]["region_01.jpg"]["H"] = (np.array([[1, 0, 3.0], [0, 1, 0], [0, 0, 1]]) @ H).tolist()
    truth_path.write_text(json.dumps(truth))
    fx = rg.locate(root)
    results = {r.file: r for r in rg.compare(fx, rows, out_dir)}
    r1 = results.pop("region_01.jpg")
    assert {c for c, _ in r1.failures} == {"transform"}
    assert r1.corner_error_px == pytest.approx(3.0, abs=fx.tolerances["corner_error_px"])
    assert all(r.passed for r in results.values())


def test_qa_and_status_changes_fail(committed, tmp_path):
    _, _, out_dir, rows = committed
    root = _copy_fixtures(tmp_path)
    qp = root / "golden" / rg.GOLDEN_QA
    doc = json.loads(qp.read_text())
    rec = doc["shots"]["region_01.jpg"]["metrics"]
    rec["luma_p50"] *= 1.02  # within the 5 % tolerance
    rec["sharpness_ratio"] *= 1.25  # not
    doc["shots"]["region_04.jpg"]["status"] = "flagged" if doc["shots"]["region_04.jpg"]["status"] == "ok" else "ok"
    doc["shots"]["region_02.jpg"]["sha256"] = "0" * 64  # goldens recorded from another fixture shot
    qp.write_text(json.dumps(doc))
    results = {r.file: r for r in rg.compare(rg.locate(root), rows, out_dir)}
    f1 = results["region_01.jpg"].failures
    assert len(f1) == 1 and f1[0][0] == "qa" and f1[0][1].startswith("sharpness_ratio")
    assert [c for c, _ in results["region_04.jpg"].failures] == ["status"]
    f2 = results["region_02.jpg"].failures
    assert [c for c, _ in f2] == ["fixture"] and "--update-golden" in f2[0][1]
    assert all(results[f].passed for f in results if f not in ("region_01.jpg", "region_02.jpg", "region_04.jpg"))


def test_update_golden_shows_what_changed(committed, tmp_path):
    _, _, out_dir, rows = committed
    root = _copy_fixtures(tmp_path)
    fx = rg.locate(root)
    rg.update_golden(fx, rows, out_dir)  # in step with this run: the committed goldens may differ within tolerance
    g2 = root / "golden" / "region_02.png"
    write_png(g2, 255 - read_image(g2).image)
    qp = root / "golden" / rg.GOLDEN_QA
    doc = json.loads(qp.read_text())
    doc["shots"]["region_05.jpg"]["metrics"]["luma_p99"] = 1.0
    qp.write_text(json.dumps(doc))
    assert not all(r.passed for r in rg.compare(fx, rows, out_dir))
    changes = rg.update_golden(fx, rows, out_dir)
    assert len(changes) == 2
    assert changes[0].startswith("region_02.png: output changed (PSNR")
    assert changes[1].startswith("region_05.jpg: luma_p99 1 -> ")
    assert all(r.passed for r in rg.compare(fx, rows, out_dir))
    assert rg.update_golden(fx, rows, out_dir) == []  # nothing left to change
    assert (root / "golden" / "region_02.png").read_bytes() == (out_dir / "region_02.png").read_bytes()


def test_cli_fails_when_the_code_changes_the_outputs(tmp_path, monkeypatch):
    """A 'code change' (the output warp moved by 2 px) must not pass silently."""
    import imgpipe.dataset.shot as shot

    real = shot.render_output

    def shifted(*a, **k):
        return np.roll(real(*a, **k), 2, axis=1)

    monkeypatch.setattr(shot, "render_output", shifted)
    root = _copy_fixtures(tmp_path / "fx")
    junit = tmp_path / "junit.xml"
    res = CliRunner().invoke(app, ["regress", str(root), "--junit", str(junit), "-j", "1"])
    assert res.exit_code == 1, res.output
    assert "regressed" in res.output
    suite = ET.parse(junit).getroot().find("testsuite")
    shots = set(rg.locate(root).truth["shots"])
    failing = [tc for tc in suite.iter("testcase") if tc.find("failure") is not None]
    # every shot fails (at least its output check), and the Ant schema holds: at most one <failure> per testcase
    assert {tc.get("classname").split(".fixture.", 1)[1] for tc in failing} == shots
    assert all(len(tc.findall("failure")) == 1 for tc in suite.iter("testcase") if tc.find("failure") is not None)
    assert suite.get("failures") == str(len(failing))
    types = {f.get("type") for f in suite.iter("failure")}
    assert "output" in types and "transform" not in types
    assert {tc.get("name") for tc in failing if tc.find("failure").get("type") == "output"} == {"output"}
    assert len([tc for tc in failing if tc.get("name") == "output"]) == len(shots)
    # and the goldens were not touched without --update-golden
    assert (root / "golden" / "region_01.png").read_bytes() == (FIXTURES / "golden" / "region_01.png").read_bytes()


def test_missing_fixtures_is_bad_input(tmp_path):
    res = CliRunner().invoke(app, ["regress", str(tmp_path)])
    assert res.exit_code == 2
    assert "truth.json" in res.output


def test_junit_puts_several_failures_of_one_check_into_one_failure(committed, tmp_path):
    """Two QA metrics off in one shot: one 'qa' testcase with one <failure> naming both."""
    _, _, out_dir, rows = committed
    root = _copy_fixtures(tmp_path)
    qp = root / "golden" / rg.GOLDEN_QA
    doc = json.loads(qp.read_text())
    rec = doc["shots"]["region_01.jpg"]["metrics"]
    rec["sharpness_ratio"] *= 1.25
    rec["luma_p50"] *= 1.5
    qp.write_text(json.dumps(doc))
    fx = rg.locate(root)
    results = rg.compare(fx, rows, out_dir)
    xml_path = rg.write_junit(rg.RegressionResult(fixtures=fx, shots=results, out_dir=out_dir), tmp_path / "j.xml")
    suite = ET.parse(xml_path).getroot().find("testsuite")
    failing = [tc for tc in suite.iter("testcase") if tc.find("failure") is not None]
    assert [tc.get("name") for tc in failing] == ["qa"] and len(failing[0].findall("failure")) == 1
    f = failing[0].find("failure")
    assert f.get("message").endswith("(and 1 more)") and "sharpness_ratio" in f.text and "luma_p50" in f.text
    assert suite.get("failures") == "1" and int(suite.get("tests")) == len(results) * len(rg.CHECKS)


def test_regress_shows_progress(committed):
    res, *_ = committed
    n = len(rg.locate(FIXTURES).truth["shots"])
    assert re.search(rf"regress\b.*\b{n}/{n}\b", res.stderr), res.stderr
