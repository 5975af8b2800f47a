"""Optional extras: pyproject.toml and imgpipe.extras agree, and a missing extra is one line naming it."""

from __future__ import annotations

import importlib
import re
import subprocess
import sys
from pathlib import Path

import pytest

from imgpipe.camera.base import CameraError
from imgpipe.camera.gphoto2 import load_gphoto2
from imgpipe.extras import EXTRAS, MissingExtraError, missing_extra
from imgpipe.robot.ur import _RealRtde

import tomllib

ROOT = Path(__file__).resolve().parent.parent


def _name(req: str) -> str:
    return re.split(r"[<>=!~;\[ ]", req, maxsplit=1)[0].lower()


@pytest.fixture(scope="module")
def project() -> dict:
    return tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]


def test_pyproject_extras_match_imgpipe_extras(project):
    opt = project["optional-dependencies"]
    for extra, dists in EXTRAS.items():
        assert sorted(_name(r) for r in opt[extra]) == sorted(dists), extra
    core = {_name(r) for r in project["dependencies"]}
    optional = {d for dists in EXTRAS.values() for d in dists}
    assert not core & optional, core & optional  # a processing PC installs none of them
    assert {"gphoto2", "ur-rtde", "trimesh"} <= optional
    (all_,) = opt["all"]
    assert sorted(all_[all_.index("[") + 1 : -1].split(",")) == sorted(EXTRAS)
    assert "imgpipe[all]" in opt["dev"]


def _one_line(msg: str, extra: str) -> None:
    assert "\n" not in msg, msg
    assert f"needs the '{extra}' extra" in msg and f"pip install 'imgpipe[{extra}]'" in msg, msg


def test_missing_gphoto2_names_the_camera_extra(monkeypatch):
    monkeypatch.setitem(sys.modules, "gphoto2", None)  # import gphoto2 -> ImportError
    with pytest.raises(CameraError) as e:
        load_gphoto2()
    _one_line(str(e.value), "camera")
    assert "gphoto2" in str(e.value)


@pytest.mark.parametrize("attr, module", [("RTDEReceiveInterface", "rtde_receive"), ("RTDEControlInterface", "rtde_control"), ("DashboardClient", "dashboard_client")])
def test_missing_ur_rtde_names_the_robot_extra(monkeypatch, attr, module):
    monkeypatch.setitem(sys.modules, module, None)
    with pytest.raises(MissingExtraError) as e:
        getattr(_RealRtde(), attr)
    assert e.value.extra == "robot"
    _one_line(str(e.value), "robot")


def test_missing_trimesh_names_the_plan_extra(monkeypatch):
    import imgpipe

    # The fresh import below rebinds the package's `plan` attribute too: put it back with sys.modules, or a later
    # test's "imgpipe.plan.cell..." resolves through the broken module.
    monkeypatch.setattr(imgpipe, "plan", importlib.import_module("imgpipe.plan"))
    for name in [m for m in sys.modules if m == "imgpipe.plan" or m.startswith("imgpipe.plan.")]:
        monkeypatch.delitem(sys.modules, name)
    monkeypatch.setitem(sys.modules, "trimesh", None)
    plan = importlib.import_module("imgpipe.plan")  # the face hands names on lazily: the planner loads on first use
    with pytest.raises(MissingExtraError) as e:
        plan.plan_mesh
    assert e.value.extra == "plan" and "trimesh" in str(e.value)
    _one_line(str(e.value), "plan")


def test_missing_sklearn_names_the_plan_extra_for_the_thesis_method(monkeypatch):
    """scikit-learn is imported only by --method thesis (start-up), so only that method needs it."""
    from imgpipe.plan import thesis

    monkeypatch.setitem(sys.modules, "sklearn", None)
    monkeypatch.setitem(sys.modules, "sklearn.cluster", None)
    with pytest.raises(MissingExtraError) as e:
        thesis.plan_thesis(None, None, None)
    assert e.value.extra == "plan" and "sklearn" in str(e.value)
    _one_line(str(e.value), "plan")


@pytest.mark.parametrize(
    "blocked, argv, extra, exit_code",
    # plan, ui: exit 2 (a missing extra is bad input to the command); camera list: a camera error, exit 1
    [("trimesh", ["plan", "part.stl"], "plan", 2), ("gphoto2", ["camera", "list"], "camera", 1), ("fastapi", ["ui"], "ui", 2)],
    ids=["plan", "camera", "ui"],
)
def test_cli_without_an_extra_says_what_to_install(tmp_path, blocked, argv, extra, exit_code):
    code = (
        f"import sys; sys.modules[{blocked!r}] = None; "
        f"sys.argv = ['imgpipe', *{argv!r}]; "
        "from imgpipe.cli import main; main()"
    )
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120, cwd=tmp_path)
    assert r.returncode == exit_code, (r.returncode, r.stderr)
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1, r.stderr
    _one_line(lines[0], extra)  # the pip command exactly, with no markup escape left in it
    assert "Traceback" not in r.stderr


def test_missing_extra_rejects_an_unknown_extra():
    with pytest.raises(ValueError, match="unknown extra"):
        missing_extra("nope", ImportError("x"), what="something")


#: Every module an extra brings (import names), blocked below to stand for a PC without any extra.
_EXTRA_MODULES = ["gphoto2", "rtde_control", "rtde_receive", "dashboard_client", "trimesh", "embreex", "rtree", "sklearn", "dask", "distributed"]


def test_a_processing_pc_needs_no_extra(tmp_path):
    cal = ROOT / "fixtures" / "workspace" / "calibration" / "part_1" / "region_01.jpg"
    shot = ROOT / "fixtures" / "workspace" / "capture" / "part_1" / "fixture" / "region_01.jpg"
    code = (
        f"import sys\nfor m in {_EXTRA_MODULES!r}: sys.modules[m] = None\n"
        "import imgpipe.cli, imgpipe.dataset.process, imgpipe.dataset.regress, imgpipe.dataset.export, imgpipe.dataset.report\n"
        "import imgpipe.camera.gphoto2, imgpipe.robot.ur  # importable; they need their extra only when used\n"
        f"sys.argv = ['imgpipe', 'register', {str(cal)!r}, {str(shot)!r}, '--json']\n"
        "from imgpipe.cli import main; main()\n"
    )
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300, cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    import json

    fit = json.loads(r.stdout)
    assert fit["ok"] and fit["inliers"] >= 25, fit
