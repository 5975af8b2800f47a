"""The digital twin's full-size shot vs today's flat sim shot (same run, timed alternately).

Mesh shot = ``SimCamera.capture`` with ``scene = "mesh"`` at 6240x4160 on the demo vane
(camera_on_arm, 300 mm off the pressure side, 24 defects): place the scene at the actual pose,
render (grain, tent light, depth of field, noise), read back, upsample, JPEG, EXIF, truth.json,
atomic handover. Reference = the same camera with the flat scene (homography texture, noise,
JPEG, handover). Each round shoots one of each; fastest of the rounds for both (the machine is
shared: the minimum is the least disturbed), medians printed too, and the CPU seconds of each
(process CPU time, llvmpipe's threads included: the ratio least bent by other load). Also
reported: the render alone (``imgpipe.sim.render``), wall and CPU seconds.

Target: a mesh shot <= 1.5 s on 2 cores; reported as a ratio to the flat shot.
Run: ``pytest benchmarks/bench_render.py -s``.
"""

from __future__ import annotations

import json
import resource
import statistics
import time

import numpy as np
import pytest

from imgpipe import sim
from imgpipe.camera import ShotView
from imgpipe.camera.sim import SimCamera
from imgpipe.config import CameraSettings, SimCameraOptions, load_workspace_cell
from imgpipe.robot import kinematics as kin
from imgpipe.workspace import Workspace

pytest.importorskip("moderngl")

SIZE = (6240, 4160)
EYE, TARGET = [-40.0, -304.0, 85.0], [0.0, 0.0, 80.0]  # part frame, mm
PART_POS = [500.0, 0.0, 0.0]


def _tcp(T_mm):
    M = T_mm.copy()
    M[:3, 3] /= 1000.0
    return [float(x) for x in kin.matrix_to_pose(M)]


def _cpu() -> float:
    u = resource.getrusage(resource.RUSAGE_SELF)
    return u.ru_utime + u.ru_stime


def test_mesh_shot_vs_flat_shot(benchmark, tmp_path):
    root = tmp_path / "ws"
    (root / "calibration" / "part_1").mkdir(parents=True)
    (root / "calibration" / "part_1" / "vane.stl").write_bytes(sim.make_vane().export(file_type="stl"))
    T_base_part = np.eye(4)
    T_base_part[:3, 3] = PART_POS
    nominal = _tcp(T_base_part @ np.linalg.inv(sim.look_at(EYE, TARGET)))
    miss = np.eye(4)
    miss[:3, 3] = [1.5, -1.0, 0.3]
    T_nom = kin.pose_to_matrix(nominal)
    T_nom[:3, 3] *= 1000
    actual = _tcp(T_nom @ miss)
    (root / "calibration" / "part_1" / "part.toml").write_text(
        f'[part]\nid = 1\nmesh = "vane.stl"\npose = {{ position_mm = {json.dumps(PART_POS)} }}\n\n'
        f'[[region]]\nid = 1\ncalibration = "region_01.jpg"\nmask = {{ rect = [0, 0, 100, 100] }}\n'
        f"tcp_pose = {json.dumps(nominal)}\n"
    )
    (root / "cell.toml").write_text('camera = "sim"\nrobot = "sim"\nmount = "camera_on_arm"\n[sim_camera]\nscene = "mesh"\n')
    ws = Workspace(root)
    cell = load_workspace_cell(ws)
    mesh_cam = SimCamera(cell.sim_camera, cell=cell, workspace=ws)
    flat_cam = SimCamera(SimCameraOptions())
    for c in (mesh_cam, flat_cam):
        c.open()
        c.apply_settings(CameraSettings())
    out = tmp_path / "run"
    out.mkdir()
    view = ShotView(1, 1, nominal, actual)
    flat_cam.capture(out, "flat_warm", view=view)  # texture cache, GL context, shaders, mesh
    mesh_cam.capture(out, "mesh_warm", view=view)

    flat_s, mesh_s, mesh_cpu, flat_cpu = [], [], [], []
    n = [0]

    def flat_shot():
        c = _cpu()
        t = time.perf_counter()
        flat_cam.capture(out, "flat", view=view)
        flat_s.append(time.perf_counter() - t)
        flat_cpu.append(_cpu() - c)

    def mesh_shot():
        n[0] += 1
        c = _cpu()
        t = time.perf_counter()
        mesh_cam.capture(out, "mesh", view=view)
        mesh_s.append(time.perf_counter() - t)
        mesh_cpu.append(_cpu() - c)

    benchmark.pedantic(mesh_shot, setup=flat_shot, rounds=7, iterations=1, warmup_rounds=0)

    # The render alone.
    part, surface, _ = mesh_cam._part(1)
    T = sim.read_truth(out / "mesh.jpg")["T_camera_part"]
    K = sim.intrinsics(size=SIZE)
    defects = sim.sample_defects(surface.mesh, count=24, seed=0)
    rs, rc = [], []
    for _ in range(5):
        c = _cpu()
        t = time.perf_counter()
        sim.render(surface, K, T, SIZE, defects=defects)
        rs.append(time.perf_counter() - t)
        rc.append(_cpu() - c)

    ratio = min(mesh_s) / min(flat_s)
    benchmark.extra_info.update({
        "mesh_shot_s_min": round(min(mesh_s), 3), "flat_shot_s_min": round(min(flat_s), 3),
        "ratio_min": round(ratio, 2), "mesh_shot_s_median": round(statistics.median(mesh_s), 3),
        "flat_shot_s_median": round(statistics.median(flat_s), 3), "mesh_shot_cpu_s_median": round(statistics.median(mesh_cpu), 3),
        "flat_shot_cpu_s_median": round(statistics.median(flat_cpu), 3),
        "cpu_ratio": round(statistics.median(mesh_cpu) / statistics.median(flat_cpu), 2),
        "render_s_min": round(min(rs), 3), "render_cpu_s_median": round(statistics.median(rc), 3),
        "renderer": sim.renderer_info(),
    })
    print(f"\nfull-size mesh shot {min(mesh_s):.2f} s (median {statistics.median(mesh_s):.2f} s, CPU "
          f"{statistics.median(mesh_cpu):.2f} s), flat shot {min(flat_s):.2f} s (median {statistics.median(flat_s):.2f} s, CPU "
          f"{statistics.median(flat_cpu):.2f} s): ratio {ratio:.2f}, CPU ratio "
          f"{statistics.median(mesh_cpu) / statistics.median(flat_cpu):.2f} (target: mesh shot <= 1.5 s); render alone {min(rs):.2f} s (CPU {statistics.median(rc):.2f} s) "
          f"on {sim.renderer_info()}")
