"""Benchmarks report speed as ratios to a reference measured in the same run.

Run: .venv/bin/pytest benchmarks -q  (see README, 'Benchmarks'). Nothing here asserts a timing.
"""

import statistics
import time

import cv2
import numpy as np
import pytest


@pytest.hookimpl(tryfirst=True)
def pytest_cmdline_main(config):
    """Benchmarks run in one process: the suite's ``-n 3`` (pyproject.toml addopts) would make
    pytest-benchmark disable itself and ``-s`` print nothing. (Before xdist's own hook: a conftest's runs first.)"""
    if hasattr(config.option, "numprocesses"):
        config.option.numprocesses = 0
        config.option.dist = "no"


def median_seconds(fn, *, repeat=5, warmup=1):
    for _ in range(warmup):
        fn()
    ts = []
    for _ in range(repeat):
        t = time.perf_counter()
        fn()
        ts.append(time.perf_counter() - t)
    return statistics.median(ts)


@pytest.fixture(scope="session")
def full_size_pair(tmp_path_factory):
    """A full-size (6240x4160) calibration image and a perturbed shot of it, as JPEG files.

    The shot has ISO 5000-like noise and camera-like "fine" JPEG quality (about
    11 MB, like a 6D Mark II JPEG), so the imread yardstick costs what it costs
    on real shots."""
    from imgpipe import synth

    d = tmp_path_factory.mktemp("full")
    size = (6240, 4160)
    rng = np.random.default_rng(7)
    H = synth.random_transform(rng, size)
    cal = synth.degrade(synth.render_view(1, 1, size=size, seed=0), seed=0, noise_sigma=1.5)
    shot = synth.degrade(synth.render_view(1, 1, size=size, H=H, seed=0), seed=1, noise_sigma=5.0, blur_sigma=0.8, gain=1.03)
    cv2.imwrite(str(d / "cal.jpg"), cal, [cv2.IMWRITE_JPEG_QUALITY, 96])
    cv2.imwrite(str(d / "shot.jpg"), shot, [cv2.IMWRITE_JPEG_QUALITY, 96])
    return d / "cal.jpg", d / "shot.jpg", H


def interleaved(target, reference, *, rounds=7):
    """Fastest seconds of ``target`` and ``reference`` over ``rounds``, timed
    alternately so that machine load hits both alike (the minimum is the
    estimate least disturbed by other jobs on a shared machine)."""
    target(), reference()
    a, b = [], []
    for _ in range(rounds):
        t = time.perf_counter()
        target()
        a.append(time.perf_counter() - t)
        t = time.perf_counter()
        reference()
        b.append(time.perf_counter() - t)
    return min(a), min(b)


def report(benchmark, name, seconds, ref_seconds, ref_name):
    ratio = seconds / ref_seconds
    benchmark.extra_info.update({f"{name}_s": seconds, f"{ref_name}_s": ref_seconds, "ratio": ratio})
    print(f"\n{name}: {seconds * 1e3:.1f} ms = {ratio:.2f}x {ref_name} ({ref_seconds * 1e3:.1f} ms)")
    return ratio
