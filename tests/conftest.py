import os
import shutil
from pathlib import Path

import pytest

# Keep tests on one BLAS/OpenCV thread unless a test asks otherwise: 2 cores, noisy machines.
os.environ.setdefault("OMP_NUM_THREADS", "1")

FIXTURE_WORKSPACE = Path(__file__).resolve().parent.parent / "fixtures" / "workspace"


@pytest.fixture(scope="session")
def warm_fixture_workspace(tmp_path_factory):
    """A copy of the committed fixture workspace whose calibration features are
    already cached (.imgpipe-cache/), as after a first run. Copy it, don't change it."""
    from imgpipe.dataset.process import process_run
    from imgpipe.workspace import Workspace

    root = tmp_path_factory.mktemp("warm") / "ws"
    shutil.copytree(FIXTURE_WORKSPACE, root)
    process_run(root / "capture" / "part_1" / "fixture", workspace=Workspace(root), workers=1, report=False)
    shutil.rmtree(root / "dataset")
    return root


@pytest.fixture(scope="session")
def disc_stl(tmp_path_factory):
    """A 6 mm x 160 mm disc as an STL file (the plan CLI tests)."""
    import shapes

    p = tmp_path_factory.mktemp("mesh") / "disc.stl"
    shapes.disc(6.0, radius_mm=80.0).export(p)
    return p
