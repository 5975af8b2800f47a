"""The twin's set-up faults (issue 27): refused before a run folder exists, as bad input (exit 2, one line)."""

import shutil
from pathlib import Path

import pytest
from typer.testing import CliRunner

from imgpipe.capture.calibrate import plan_calibration
from imgpipe.capture.engine import plan_capture
from imgpipe.cli import app
from imgpipe.config import ConfigError
from imgpipe.workspace import Workspace

pytest.importorskip("trimesh")

ROOT = Path(__file__).resolve().parents[2]


@pytest.fixture()
def shipped(tmp_path):
    """The shipped workspace (the twin's mesh scene, part 1 with its mesh), copied."""
    root = tmp_path / "ws"
    root.mkdir()
    shutil.copy(ROOT / "cell.toml", root / "cell.toml")
    shutil.copytree(ROOT / "calibration", root / "calibration")
    shutil.copytree(ROOT / "masks", root / "masks")
    return Workspace(root)


def _made(ws: Workspace) -> set[str]:
    return {str(p.relative_to(ws.root)) for p in ws.root.rglob("*")}


@pytest.mark.parametrize("command", ["capture", "calibrate"])
@pytest.mark.parametrize("fault, words", [
    ("mesh file gone", ["key 'part.mesh'", "vane.stl: mesh file not found", "put the part's mesh there"]),
    ("no mesh key", ["key 'part.mesh': missing", 'scene = "mesh" needs'])])
def test_a_twin_without_the_parts_mesh_fails_before_a_run_folder_exists(shipped, command, fault, words):
    toml = shipped.part_toml(1)
    if fault == "mesh file gone":
        (toml.parent / "vane.stl").unlink()
    else:
        toml.write_text(toml.read_text().replace('mesh = "vane.stl"\n', ""))
    before = _made(shipped)
    r = CliRunner().invoke(app, [command, "--part", "1", "--yes", "-w", str(shipped.root)], env={"COLUMNS": "80"})
    assert r.exit_code == 2, r.output
    errors = [line for line in r.output.splitlines() if line.startswith("error:")]
    assert len(errors) == 1 and all(w in " ".join(r.output.split()) for w in words), r.output
    assert "fault" not in r.output and "Traceback" not in r.output
    assert _made(shipped) == before  # no capture run, no calibration staging folder, no latest pointer


def test_the_plans_refuse_a_broken_mesh_naming_the_key(shipped):
    (shipped.part_toml(1).parent / "vane.stl").write_bytes(b"solid nothing\nendsolid nothing\n")
    for plan in (plan_capture, plan_calibration):
        with pytest.raises(ConfigError, match=r"part.toml: key 'part.mesh': ") as e:
            plan(shipped, 1)
        assert "\n" not in str(e.value)


def test_the_flat_scene_needs_no_mesh(shipped):
    shipped.cell_toml.write_text(shipped.cell_toml.read_text().replace('scene = "mesh"', 'scene = "flat"'))
    (shipped.part_toml(1).parent / "vane.stl").unlink()
    assert plan_capture(shipped, 1).steps
