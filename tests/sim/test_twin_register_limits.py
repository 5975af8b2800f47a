"""`imgpipe register --part N` uses the part's limits; `--no-limits` serves a pair from outside a cell."""

import json
import subprocess
import sys

import cv2
import numpy as np

from imgpipe import synth
from imgpipe.core.register import decompose


def imgpipe(*args, cwd=None):
    return subprocess.run([sys.executable, "-m", "imgpipe", *map(str, args)], capture_output=True, text=True, cwd=cwd, timeout=300)


def _pair(tmp_path, angle_deg):
    size = (960, 640)
    img = synth.render_view(1, 3, size=size, seed=0)
    c = ((size[0] - 1) / 2, (size[1] - 1) / 2)
    A = cv2.getRotationMatrix2D(c, angle_deg, 1.0)
    shot = cv2.warpAffine(img, A, size, flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REFLECT)
    cal, sh = tmp_path / "cal.png", tmp_path / "shot.png"
    cv2.imwrite(str(cal), img)
    cv2.imwrite(str(sh), shot)
    return cal, sh, size


def test_a_pair_rotated_15_deg_is_refused_by_default_and_served_with_no_limits(tmp_path):
    cal, shot, size = _pair(tmp_path, 15.0)
    r = imgpipe("register", cal, shot, "--json")
    assert r.returncode == 1, r.stderr
    assert json.loads(r.stdout)["ok"] is False
    r = imgpipe("register", cal, shot, "--json", "--no-limits")
    assert r.returncode == 0, r.stderr
    obj = json.loads(r.stdout)
    assert obj["ok"] is True
    # The matrix undoes the 15 deg turn, within 0.05 deg.
    assert abs(abs(decompose(np.array(obj["matrix"]), size)["rotation_deg"]) - 15.0) < 0.05


def test_register_part_uses_that_parts_limits(tmp_path):
    cal, shot, _ = _pair(tmp_path, 3.0)
    ws = tmp_path / "ws"
    (ws / "calibration" / "part_4").mkdir(parents=True)
    (ws / "cell.toml").write_text('camera = "sim"\nrobot = "sim"\n')
    (ws / "calibration" / "part_4" / "part.toml").write_text(
        '[part]\nid = 4\n[processing.limits]\nmax_rotation_deg = 1.0\n\n[[region]]\nid = 1\ncalibration = "region_01.jpg"\n'
        "mask = { rect = [0, 0, 10, 10] }\n")
    assert imgpipe("register", cal, shot, "--json", cwd=ws).returncode == 0  # the default limits: 10 deg
    r = imgpipe("register", cal, shot, "--json", "--part", "4", cwd=ws)
    assert r.returncode == 1 and "rotation" in json.loads(r.stdout)["reason"], r.stdout
    r = imgpipe("register", cal, shot, "--part", "9", cwd=ws)
    assert r.returncode == 2 and "part_9" in r.stdout + r.stderr
