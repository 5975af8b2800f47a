"""Help texts and messages as a new user reads them (issue 27 item 14).

No literal ``\\[`` in any help, the demo's region count read from its part, a value past its limit never
shown equal to it ("0.75 px > 0.75 px"), "capture interrupted" / "stopped on a fault: <kind>" instead
of "stopped by interrupted", "region 9" for one region, and the CAD demo's workspace ignored by git.
"""

from __future__ import annotations

import subprocess
import tomllib
from pathlib import Path

import pytest
from typer.testing import CliRunner

from imgpipe.cli import app
from imgpipe.core.options import QAThresholds
from imgpipe.core.qa import judge

ROOT = Path(__file__).resolve().parents[2]


def test_no_help_text_shows_a_backslash_before_a_bracket(cli_commands):
    runner = CliRunner()
    for path, _cmd in cli_commands:
        r = runner.invoke(app, [*path, "--help"], prog_name="imgpipe", terminal_width=80)
        assert r.exit_code == 0, (path, r.output)
        assert "\\[" not in r.output, f"imgpipe {' '.join(path)} --help:\n{r.output}"
    # The ones the issue found, with their brackets intact.
    for path, word in [(["daemon"], "[daemon] host"), (["ui"], "imgpipe[ui]"), (["part", "new"], "[part] and [camera]"),
                       (["camera", "config"], "[camera] exposure"), (["camera", "shoot"], "[camera] exposure")]:
        out = " ".join(runner.invoke(app, [*path, "--help"], prog_name="imgpipe", terminal_width=200).output.split())
        assert word in out, (path, out)


def test_demo_help_counts_the_regions_of_the_shipped_part(tmp_path):
    with open(ROOT / "calibration" / "part_1" / "part.toml", "rb") as f:
        n = len(tomllib.load(f)["region"])
    out = " ".join(CliRunner().invoke(app, ["demo", "--help"], prog_name="imgpipe", terminal_width=200).output.split())
    assert f"{n} regions planned from its mesh" in out, out
    from imgpipe.cli.capture import demo_regions_text

    one = tmp_path / "part.toml"
    one.write_text('[part]\nid = 1\nname = "x"\n[[region]]\nid = 1\n')
    assert demo_regions_text(one) == "1 region planned from its mesh"
    assert demo_regions_text(tmp_path / "none.toml") == "regions planned from its mesh"


@pytest.mark.parametrize("value,limit,digits,kw,want", [
    (0.7512, 0.75, 2, {"limit_text": "0.75"}, "0.751"),
    (0.5999, 0.60, 2, {}, "0.5999"),
    (0.005012, 0.005, 2, {"percent": True}, "0.501%"),
    (300.4, 300.0, 0, {}, "300.4"),
    (0.9, 0.75, 2, {}, "0.90"),  # far enough past: the usual digits
])
def test_a_value_past_its_limit_never_reads_as_the_limit(value, limit, digits, kw, want):
    from imgpipe.core.limits_text import shown_past

    assert shown_past(value, limit, digits, **kw) == want


def test_qa_reasons_show_the_value_past_the_limit():
    t = QAThresholds()
    reasons = judge({"sharpness_ratio": t.min_sharpness_ratio - 1e-4, "glare_fraction": t.max_glare_fraction + 1e-5}, t)
    assert len(reasons) == 2, reasons
    for r in reasons:
        shown, limit = r.split(": ", 1)[1].split(" ", 1)[0].rstrip("x"), r.rsplit(" ", 1)[1].rstrip(")")
        assert shown != limit, r


def test_residual_reason_is_not_equal_on_both_sides():
    from imgpipe.core.residual import ResidualOptions, residual_problem

    class Field:  # the four numbers residual_problem reads
        support, p99_px, roughness_px, extrapolation_px = 1.0, 1.0, 1.0, 0.5012

    msg = residual_problem(Field(), ResidualOptions())
    assert "0.501 px > 0.5 px" in msg and "0.5 px > 0.5 px" not in msg, msg


def test_one_region_is_region_not_regions():
    from imgpipe.capture.waypoints import regions_text

    assert regions_text([9]) == "region 9" and regions_text([1, 2, 3, 7]) == "regions 1-3, 7"


def test_capture_stopped_by_a_fault_reads_as_a_sentence(tmp_path):
    from simcell import tiny_ws

    ws = tiny_ws(tmp_path, 3, faults={"protective_stop": [2]})
    r = CliRunner().invoke(app, ["capture", "--part", "1", "--yes", "-w", str(ws.root)], terminal_width=300)
    out = " ".join(r.output.split())
    assert "capture stopped on a fault (protective_stop); every shot taken is kept" in out and "stopped by" not in out, out
    assert "missing region 3;" in out, out
    from imgpipe.cli.capture import stop_text

    assert stop_text({"kind": "interrupted", "message": "SIGTERM: stopped after the step in flight"}) == "interrupted"


def test_the_cad_demos_workspace_is_ignored_by_git(tmp_path):
    r = subprocess.run(["git", "check-ignore", "-q", "cad/part.toml"], cwd=ROOT, capture_output=True)
    assert r.returncode == 0, "cad/ (imgpipe demo --part 2) is not in .gitignore"
