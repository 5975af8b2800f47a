"""What `imgpipe plan` loads: planning needs no OpenCV (issue 15: its import was a tenth of the command's start-up).

cv2 came in through imgpipe.config (the schema's field types lived in the core modules that draw and register,
and the config's file edits in imgpipe.imageio) and through imgpipe.robot, which imgpipe.plan.reach imports.
"""

from __future__ import annotations

import json
import subprocess
import sys

import pytest


def _loaded(code: str) -> set[str]:
    """Top-level and imgpipe module names in sys.modules after ``code`` ran in a new interpreter."""
    code += ("\nimport sys\nprint(' '.join(sorted(m for m in sys.modules if m.startswith('imgpipe') or '.' not in m)))")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    return set(r.stdout.splitlines()[-1].split())


def test_config_imageio_and_the_robot_package_load_without_opencv():
    loaded = _loaded("import imgpipe.config, imgpipe.imageio, imgpipe.core.masks, imgpipe.robot.kinematics, imgpipe.cli._common")
    assert {"imgpipe.config.schema", "imgpipe.robot.sim", "imgpipe.core.masks", "numpy", "pydantic"} <= loaded
    assert "cv2" not in loaded
    # the check can see cv2: the modules that process pixels still import it at the top
    assert "cv2" in _loaded("import imgpipe.core.register")


def test_plan_command_does_not_load_opencv(tmp_path):
    """A plan with reach, order and the --json write, run as the command runs, in a new process."""
    pytest.importorskip("trimesh")
    import shapes

    stl = tmp_path / "cube.stl"
    shapes.cube(area_mm2=1e5).export(stl)
    out = tmp_path / "plan.json"
    argv = ["imgpipe", "plan", str(stl), "--json-out", str(out), "-w", str(tmp_path), "--part-pose", "500,0,200,0,0,0", "--tool", "0,0,0.15,0,0,0"]
    loaded = _loaded(f"import sys\nfrom imgpipe.cli import main\nsys.argv = {argv!r}\n"
                     "try:\n    main()\nexcept SystemExit as e:\n    assert e.code == 0, e.code")
    plan = json.loads(out.read_text())
    assert plan["views"] == len(plan["waypoints"]) > 0 and plan["reach"]["reachable"] > 0  # it planned, not just imported
    assert {"imgpipe.plan.reach", "imgpipe.robot", "imgpipe.config", "imgpipe.imageio", "trimesh"} <= loaded
    assert "cv2" not in loaded


def test_the_twin_loads_no_planner():
    """The twin (imgpipe.sim) and the simulated camera take the camera model and the mesh loader from imgpipe.geometry."""
    loaded = _loaded("import imgpipe.sim, imgpipe.camera.sim")
    assert {"imgpipe.geometry.camera", "imgpipe.geometry.mesh", "imgpipe.sim"} <= loaded
    assert not {m for m in loaded if m.startswith("imgpipe.plan")}, sorted(m for m in loaded if m.startswith("imgpipe.plan"))
