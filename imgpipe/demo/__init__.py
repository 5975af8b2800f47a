"""The demo cells on the digital twin, scripts over the library calls behind the commands: part 1, the
manual cell (:mod:`imgpipe.demo.manual`), and part 2, the CAD cell (:mod:`imgpipe.demo.cad`)."""

from imgpipe.demo.cad import CAD_DIR, CAD_PART, run_cad_demo, write_cad_workspace
from imgpipe.demo.manual import CAMERA_POSE_MM, GRIP_OFFSET_MM, MESH_NAME, DemoResult, run_demo, write_workspace

__all__ = ["write_workspace", "run_demo", "DemoResult", "MESH_NAME", "CAMERA_POSE_MM", "GRIP_OFFSET_MM",
           "write_cad_workspace", "run_cad_demo", "CAD_PART", "CAD_DIR"]
