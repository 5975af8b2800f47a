"""Registration speed, as a ratio to decoding the same full-size JPEG with cv2.imread (same run).

Run::

    pytest benchmarks/bench_register.py --benchmark-only -p no:cacheprovider

Everything on ONE OpenCV thread. The ratios (and the accuracy seen) are in
``benchmark.extra_info``; nothing here asserts a time.
"""

from __future__ import annotations

import json
import time
from pathlib import Path

import cv2
import numpy as np
import pytest

from imgpipe import synth
from imgpipe.core.register import corner_error, plain_recipe, prepare_reference, register

cv2.setNumThreads(1)
SIZE = synth.FULL_SIZE
FIXTURES = Path(__file__).resolve().parent.parent / "fixtures" / "workspace"


@pytest.fixture(scope="module")
def scene(tmp_path_factory):
    d = tmp_path_factory.mktemp("bench")
    H = synth.random_transform(np.random.default_rng(1), SIZE)
    calib = synth.degrade(synth.render_view(1, 1, size=SIZE), seed=1, noise_sigma=1.5)
    # ISO 5000 noise and camera-like "fine" JPEG quality: ~11 MB, like a 6D Mark II JPEG, so the
    # imread yardstick costs what it costs on real shots
    shot = synth.degrade(synth.render_view(1, 1, size=SIZE, H=H), seed=2, noise_sigma=5.0, blur_sigma=0.8, gain=1.05)
    cv2.imwrite(str(d / "calib.jpg"), calib, [cv2.IMWRITE_JPEG_QUALITY, 96])
    cv2.imwrite(str(d / "shot.jpg"), shot, [cv2.IMWRITE_JPEG_QUALITY, 96])
    ref = prepare_reference(cv2.imread(str(d / "calib.jpg"), cv2.IMREAD_REDUCED_COLOR_2), scale=0.5, full_size=SIZE)
    # the yardstick, measured now, in this run
    ts = []
    for _ in range(5):
        t = time.perf_counter()
        cv2.imread(str(d / "shot.jpg"))
        ts.append(time.perf_counter() - t)
    return {"dir": d, "H": H, "ref": ref, "imread_s": float(np.median(ts))}


def _record(benchmark, scene, extra):
    mean = benchmark.stats.stats.mean
    benchmark.extra_info.update({"imread_full_s": scene["imread_s"], "ratio_to_imread": mean / scene["imread_s"],
                                 "jpeg_mb": (scene["dir"] / "shot.jpg").stat().st_size / 1e6, **extra})


def test_imread_full(benchmark, scene):
    benchmark(cv2.imread, str(scene["dir"] / "shot.jpg"))
    _record(benchmark, scene, {})


@pytest.mark.parametrize("reduction", [2, 4])
def test_register_decoded(benchmark, scene, reduction):
    flag = {2: cv2.IMREAD_REDUCED_COLOR_2, 4: cv2.IMREAD_REDUCED_COLOR_4}[reduction]
    img = cv2.imread(str(scene["dir"] / "shot.jpg"), flag)
    r = benchmark(register, img, scene["ref"], scale=1 / reduction)
    _record(benchmark, scene, {"ok": r.ok, "model": r.model, "corner_error_px": corner_error(r.matrix, scene["H"], SIZE)})


def test_end_to_end_decode_half_and_register(benchmark, scene):
    path = str(scene["dir"] / "shot.jpg")

    def run():
        return register(cv2.imread(path, cv2.IMREAD_REDUCED_COLOR_2), scene["ref"], scale=0.5)

    r = benchmark(run)
    _record(benchmark, scene, {"ok": r.ok, "corner_error_px": corner_error(r.matrix, scene["H"], SIZE),
                               "target_ratio": 2.0})


def test_plain_recipe_quarter(benchmark, scene):
    shot = cv2.imread(str(scene["dir"] / "shot.jpg"), cv2.IMREAD_REDUCED_COLOR_4)
    calib = cv2.imread(str(scene["dir"] / "calib.jpg"), cv2.IMREAD_REDUCED_COLOR_4)
    H, _, _ = benchmark.pedantic(plain_recipe, args=(shot, calib), rounds=3, iterations=1)
    D = np.array([[0.25, 0, -0.375], [0, 0.25, -0.375], [0, 0, 1.0]])
    _record(benchmark, scene, {"corner_error_px": corner_error(np.linalg.inv(D) @ H @ D, scene["H"], SIZE)})


@pytest.mark.parametrize("robust", ["magsac", "ransac"])
def test_fixture_accuracy_by_robust_method(benchmark, robust):
    """USAC MAGSAC++ vs classic RANSAC on the committed fixtures: time and corner error."""
    from imgpipe.config import Limits

    truth = json.loads((FIXTURES / "truth.json").read_text())
    size = tuple(truth["size"])
    refs = {s["region"]: prepare_reference(cv2.imread(str(FIXTURES / f"calibration/part_1/region_{s['region']:02d}.jpg")))
            for s in truth["shots"].values()}
    shots = {n: cv2.imread(str(FIXTURES / "capture/part_1/fixture" / n)) for n in truth["shots"]}
    lim = Limits(max_shift_px=150)

    def run():
        return {n: register(shots[n], refs[s["region"]], limits=lim, robust=robust) for n, s in truth["shots"].items()}

    res = benchmark.pedantic(run, rounds=3, iterations=1)
    errs = [corner_error(r.matrix, np.array(truth["shots"][n]["H"]), size) for n, r in res.items()]
    unrefined = [corner_error(register(shots[n], refs[s["region"]], limits=lim, robust=robust, refine=False).matrix,
                              np.array(s["H"]), size) for n, s in truth["shots"].items()]
    benchmark.extra_info.update({"mean_corner_error_px": float(np.mean(errs)), "max_corner_error_px": float(np.max(errs)),
                                 "mean_corner_error_unrefined_px": float(np.mean(unrefined)),
                                 "all_ok": all(r.ok for r in res.values())})
