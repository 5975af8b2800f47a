"""End-to-end speed of the core pipeline, as ratios to decoding the same JPEG.

Targets (issue 2): one shot end to end <= 2.0x cv2.imread of the full-size
JPEG on one core; 2 workers >= 1.7x the throughput of 1 worker on 23 shots;
the naive recipe (about 2.9x decode) beaten clearly.
Issue 12: the cold command as a user runs it (a new process ``imgpipe process
RUN``, report included) <= 2.5x decoding the same shots, on 4 full-size shots;
reported for 23 shots too. ``IMGPIPE_BENCH_SRC=/path/to/checkout`` runs the
command from another checkout (e.g. main, for the numbers before a change).
"""

import os
import statistics
import subprocess
import sys
import time
from pathlib import Path
import shutil

import cv2
import numpy as np
import pytest

from benchmarks.conftest import interleaved, report
from imgpipe.config import MaskSpec
from imgpipe.core.masks import rasterize


def _one_core():
    cv2.setNumThreads(1)


def _part_toml(n_regions, mask="{ circle = [3120, 2080, 1500] }"):
    lines = ['[part]\nid = 1\nname = "bench"\n']
    for k in range(1, n_regions + 1):
        lines.append(f'[[region]]\nid = {k}\ncalibration = "region_{k:02d}.jpg"\nmask = {mask}\n')
    return "\n".join(lines)


def test_one_shot_end_to_end_vs_decode(benchmark, full_size_pair, tmp_path):
    from imgpipe.config import load_part
    from imgpipe.dataset.process import load_region, process_shot

    _one_core()
    cal, shot, _ = full_size_pair
    part_dir = tmp_path / "calibration" / "part_1"
    part_dir.mkdir(parents=True)
    shutil.copy(cal, part_dir / "region_01.jpg")
    (part_dir / "part.toml").write_text(_part_toml(1))
    part = load_part(part_dir / "part.toml")
    cache = tmp_path / "cache"
    load_region(part, 1, cache_dir=cache)  # fill the feature cache, as after the first run


    def one():
        ctx = load_region(part, 1, cache_dir=cache)  # reads the cached features
        rec = process_shot(shot, part, 1, out_path=tmp_path / "out.png", context=ctx)
        assert rec.status.written, rec.reason

    benchmark.pedantic(one, rounds=3, warmup_rounds=1)
    t, decode = interleaved(one, lambda: cv2.imread(str(shot)))
    report(benchmark, "one_shot", t, decode, "imread")


def test_naive_recipe_vs_decode(benchmark, full_size_pair):
    """The original cell's recipe done plainly: register both images afresh at 0.1
    scale (SIFT, FLANN, ratio 0.7, RANSAC 5 px), then warp, mask, crop and
    resize at full size."""
    from imgpipe.core.output import reference_output

    _one_core()
    cal, shot, _ = full_size_pair
    mask = rasterize(MaskSpec(kind="circle", circle=(3120, 2080, 1500)), (6240, 4160))

    def naive():
        a, b = cv2.imread(str(cal)), cv2.imread(str(shot))
        sa = cv2.resize(cv2.cvtColor(a, cv2.COLOR_BGR2GRAY), None, fx=0.1, fy=0.1)
        sb = cv2.resize(cv2.cvtColor(b, cv2.COLOR_BGR2GRAY), None, fx=0.1, fy=0.1)
        sift = cv2.SIFT_create()
        ka, da = sift.detectAndCompute(sa, None)
        kb, db = sift.detectAndCompute(sb, None)
        flann = cv2.FlannBasedMatcher({"algorithm": 1, "trees": 5}, {"checks": 50})
        good = [m for m, n in flann.knnMatch(db, da, k=2) if m.distance < 0.7 * n.distance]
        src = np.float32([kb[m.queryIdx].pt for m in good]) / 0.1
        dst = np.float32([ka[m.trainIdx].pt for m in good]) / 0.1
        H, _ = cv2.findHomography(src, dst, cv2.RANSAC, 5.0)
        out = reference_output(b, H, mask)
        cv2.imwrite(str(shot.parent / "naive.png"), out)

    benchmark.pedantic(naive, rounds=2, warmup_rounds=0)
    t, decode = interleaved(naive, lambda: cv2.imread(str(shot)), rounds=3)
    report(benchmark, "naive_recipe", t, decode, "imread")


@pytest.fixture(scope="module")
def batch_workspace(tmp_path_factory):
    """23 regions at full size, each with a calibration image and a perturbed shot."""
    from imgpipe import synth

    root = tmp_path_factory.mktemp("batch")
    size = (6240, 4160)
    part_dir = root / "calibration" / "part_1"
    run = root / "capture" / "part_1" / "bench"
    part_dir.mkdir(parents=True)
    run.mkdir(parents=True)
    (root / "masks").mkdir()
    rng = np.random.default_rng(3)
    for k in range(1, 24):
        H = synth.random_transform(rng, size)
        cal = synth.degrade(synth.render_view(1, k, size=size, seed=0), seed=100 + k, noise_sigma=1.5)
        cv2.imwrite(str(part_dir / f"region_{k:02d}.jpg"), cal, [cv2.IMWRITE_JPEG_QUALITY, 96])
        shot = synth.degrade(synth.render_view(1, k, size=size, H=H, seed=0), seed=k, noise_sigma=5.0, blur_sigma=0.8)
        cv2.imwrite(str(run / f"region_{k:02d}.jpg"), shot, [cv2.IMWRITE_JPEG_QUALITY, 96])
    (part_dir / "part.toml").write_text(_part_toml(23))
    return root


def test_batch_throughput_two_workers_vs_one(benchmark, batch_workspace, tmp_path):
    """23 full-size shots, 1 worker and 2 workers timed alternately (3 rounds each)."""
    from imgpipe.dataset.process import process_run
    from imgpipe.workspace import Workspace

    ws = Workspace(batch_workspace)
    run = ws.capture_dir(1) / "bench"
    process_run(run, workspace=ws, out=tmp_path / "warm", workers=1, report=False)  # feature cache filled
    n = [0]

    def batch(workers):
        n[0] += 1
        res = process_run(run, workspace=ws, out=tmp_path / f"o{n[0]}", workers=workers, report=False)
        assert res.count("ok") + res.count("flagged") == 23, [r.reason for r in res.records if r.reason]

    benchmark.pedantic(batch, args=(2,), rounds=1, warmup_rounds=1)
    (two, two_med), (one, one_med) = _alternate(lambda: batch(2), lambda: batch(1), rounds=3)
    speedup = one / two
    benchmark.extra_info.update({"one_worker_s": one, "two_workers_s": two, "speedup_2_vs_1": speedup, "shots_per_s_2": 23 / two,
                                 "speedup_median": one_med / two_med, "shots_per_s_1": 23 / one})
    print(f"\nbatch of 23: 1 worker {one:.1f} s (median {one_med:.1f}), 2 workers {two:.1f} s (median {two_med:.1f}): "
          f"{speedup:.2f}x throughput (median {one_med / two_med:.2f}x); {23 / one:.2f} shots/s on 1, {23 / two:.2f} on 2")


def _alternate(target, reference, *, rounds):
    """(min, median) seconds of ``target`` and of ``reference``, timed alternately (machine load hits both alike)."""
    a, b = [], []
    for _ in range(rounds):
        t = time.perf_counter()
        target()
        a.append(time.perf_counter() - t)
        t = time.perf_counter()
        reference()
        b.append(time.perf_counter() - t)
    return (min(a), statistics.median(a)), (min(b), statistics.median(b))


def _sub_workspace(batch_root: Path, dest: Path, n: int) -> Path:
    """A workspace with the first ``n`` regions (calibration, shot) of the 23-region batch workspace."""
    part_dir, run = dest / "calibration" / "part_1", dest / "capture" / "part_1" / f"bench{n}"
    part_dir.mkdir(parents=True)
    run.mkdir(parents=True)
    (dest / "masks").mkdir()
    for k in range(1, n + 1):
        shutil.copy(batch_root / "calibration" / "part_1" / f"region_{k:02d}.jpg", part_dir)
        shutil.copy(batch_root / "capture" / "part_1" / "bench" / f"region_{k:02d}.jpg", run)
    (part_dir / "part.toml").write_text(_part_toml(n))
    return run


@pytest.mark.parametrize("n", [4, 23])
def test_cold_command_vs_decode(benchmark, batch_workspace, tmp_path, n):
    """``imgpipe process RUN`` in a new process (default workers, report included, feature cache warm as after the
    first run of a part), against cv2.imread of the same n full-size shots in this process."""
    src = os.environ.get("IMGPIPE_BENCH_SRC") or str(Path(__file__).resolve().parent.parent)
    ws = tmp_path / "ws"
    run = _sub_workspace(batch_workspace, ws, n)
    shots = sorted(run.glob("region_*.jpg"))
    env = {**os.environ, "PYTHONPATH": src}  # run from tmp_path: `python -m` puts the cwd before PYTHONPATH
    rounds = [0]

    def command(out=None):
        rounds[0] += 1
        out = out or tmp_path / f"out{rounds[0]}"
        t = time.perf_counter()
        r = subprocess.run([sys.executable, "-m", "imgpipe", "process", str(run), "--out", str(out), "-w", str(ws)],
                           capture_output=True, text=True, env=env, timeout=600, cwd=tmp_path)
        assert r.returncode in (0, 1), r.stderr
        assert (out / "part_1" / run.name / "report.html").is_file()
        return time.perf_counter() - t, r.stderr

    def decode():
        for p in shots:
            cv2.imread(str(p))

    first, _ = command()  # empty feature cache: the first run of a part
    k = 5 if n <= 4 else 3
    base = os.environ.get("IMGPIPE_BENCH_BASELINE")  # another checkout timed alternately too (before/after)
    if base:
        base_env = {**os.environ, "PYTHONPATH": base}
        times = {"cmd": [], "base": [], "decode": []}
        for _ in range(k):
            for name, fn in (("cmd", command), ("base", lambda: _run_other(run, tmp_path, ws, base_env)), ("decode", decode)):
                t = time.perf_counter()
                fn()
                times[name].append(time.perf_counter() - t)
        (t_min, t_med), (d_min, d_med) = ((min(times["cmd"]), statistics.median(times["cmd"])),
                                          (min(times["decode"]), statistics.median(times["decode"])))
        b_min, b_med = min(times["base"]), statistics.median(times["base"])
        print(f"\nbaseline {base}: min {b_min:.2f} s / median {b_med:.2f} s: {b_min / d_min:.2f}x (min) {b_med / d_med:.2f}x (median)")
        benchmark.extra_info.update({"baseline_min_s": b_min, "baseline_median_s": b_med})
    else:
        (t_min, t_med), (d_min, d_med) = _alternate(lambda: command(), decode, rounds=k)
    _, said = command()
    benchmark.pedantic(decode, rounds=1, warmup_rounds=0)
    benchmark.extra_info.update({"shots": n, "command_min_s": t_min, "command_median_s": t_med, "decode_min_s": d_min,
                                 "decode_median_s": d_med, "ratio_min": t_min / d_min, "ratio_median": t_med / d_med,
                                 "first_run_s": first, "src": src})
    line = next((l for l in said.splitlines() if l.startswith("summary:")), "")
    print(f"\ncold command, {n} shots ({src}): min {t_min:.2f} s / median {t_med:.2f} s; decode min {d_min:.2f} / median "
          f"{d_med:.2f} s: {t_min / d_min:.2f}x (min) {t_med / d_med:.2f}x (median); first run (cold cache) {first:.2f} s\n  {line}")


def _run_other(run, tmp_path, ws, env):
    out = tmp_path / f"base{time.monotonic_ns()}"
    r = subprocess.run([sys.executable, "-m", "imgpipe", "process", str(run), "--out", str(out), "-w", str(ws)],
                       capture_output=True, text=True, env=env, timeout=600, cwd=tmp_path)
    assert r.returncode in (0, 1), r.stderr
