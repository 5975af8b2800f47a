"""Throughput of `imgpipe process --scheduler` on a loopback dask cluster: 2 workers vs 1 (issue 12).

A real `dask scheduler` and two single-threaded `dask worker` processes on
127.0.0.1 process 8 full-size shots; the 1-worker case pins the tasks to one
worker (dask.annotate), so both are timed alternately on the same cluster.
Also reported: the cluster's 2 workers against the local pool's 2 workers (the
cost of going through dask). Nothing asserts a timing.
"""

from __future__ import annotations

import shutil

import cv2
import numpy as np
import pytest

from benchmarks.bench_pipeline import _part_toml
from benchmarks.conftest import interleaved

distributed = pytest.importorskip("distributed", reason="the dask extra")
dask = pytest.importorskip("dask")

from tests.dataset.test_cluster import LoopbackCluster  # noqa: E402

N_SHOTS = 8


@pytest.fixture(scope="module")
def shots_workspace(tmp_path_factory):
    from imgpipe import synth

    root = tmp_path_factory.mktemp("cluster_bench")
    size = (6240, 4160)
    part_dir = root / "calibration" / "part_1"
    run = root / "capture" / "part_1" / "bench"
    part_dir.mkdir(parents=True)
    run.mkdir(parents=True)
    (root / "masks").mkdir()
    rng = np.random.default_rng(5)
    for k in range(1, N_SHOTS + 1):
        H = synth.random_transform(rng, size)
        cal = synth.degrade(synth.render_view(1, k, size=size, seed=0), seed=100 + k, noise_sigma=1.5)
        cv2.imwrite(str(part_dir / f"region_{k:02d}.jpg"), cal, [cv2.IMWRITE_JPEG_QUALITY, 96])
        shot = synth.degrade(synth.render_view(1, k, size=size, H=H, seed=0), seed=k, noise_sigma=5.0, blur_sigma=0.8)
        cv2.imwrite(str(run / f"region_{k:02d}.jpg"), shot, [cv2.IMWRITE_JPEG_QUALITY, 96])
    (part_dir / "part.toml").write_text(_part_toml(N_SHOTS))
    return root


def test_cluster_two_workers_vs_one(benchmark, shots_workspace, tmp_path):
    from imgpipe.dataset import cluster as imgpipe_cluster
    from imgpipe.dataset.process import process_run
    from imgpipe.workspace import Workspace

    ws = Workspace(shots_workspace)
    run = ws.capture_dir(1) / "bench"
    c = LoopbackCluster(tmp_path)
    try:
        w1, w2 = c.start_worker("w1"), c.start_worker("w2")
        n = [0]

        def batch(scheduler=None, pin=None, workers=None):
            n[0] += 1
            out = tmp_path / f"o{n[0]}"
            if pin:
                with dask.annotate(workers=[pin], allow_other_workers=False):
                    res = process_run(run, workspace=ws, out=out, scheduler=scheduler, report=False)
            else:
                res = process_run(run, workspace=ws, out=out, scheduler=scheduler, workers=workers, report=False)
            assert sum(r.status.written for r in res.records) == N_SHOTS, [r.reason for r in res.records if r.reason]
            shutil.rmtree(out)

        # warm: the feature cache filled, each worker has imported OpenCV and prepared every region
        batch(c.address, pin=w1), batch(c.address, pin=w2), batch(workers=2)
        benchmark.pedantic(batch, args=(c.address,), rounds=1, warmup_rounds=0)
        two, one = interleaved(lambda: batch(c.address), lambda: batch(c.address, pin=w1), rounds=3)
        dask_two, local_two = interleaved(lambda: batch(c.address), lambda: batch(workers=2), rounds=2)
    finally:
        c.close()
        imgpipe_cluster.close_cluster()
    benchmark.extra_info.update({
        "one_worker_shots_per_s": N_SHOTS / one, "two_workers_shots_per_s": N_SHOTS / two, "speedup_2_vs_1": one / two,
        "cluster_vs_local_pool_2_workers": dask_two / local_two,
    })
    print(f"\ndask cluster, {N_SHOTS} full-size shots: 1 worker {N_SHOTS / one:.2f} shots/s, 2 workers {N_SHOTS / two:.2f} shots/s: "
          f"{one / two:.2f}x; 2 dask workers take {dask_two / local_two:.2f}x the local pool's 2 workers")


@pytest.mark.parametrize("kind", ["refused", "silent"])
def test_an_unanswered_scheduler_is_told_within_the_connect_bound(benchmark, kind):
    """`--scheduler` at a port that refuses, or accepts and never speaks: the time to the one-line error
    (in-process, dask not yet imported by the probe), as a ratio to the connect bound
    (`cluster.CONNECT_TIMEOUT_S`). Issue 27 asked for the user-facing error within 10 s, start-up included."""
    import socket
    import time

    from imgpipe.dataset import cluster

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
        if kind == "silent":
            s.listen(8)

        def attempt() -> None:
            with pytest.raises(cluster.ClusterError):
                cluster.get_cluster(f"tcp://127.0.0.1:{port}")

        t0 = time.perf_counter()
        benchmark.pedantic(attempt, rounds=3, iterations=1)
        took = (time.perf_counter() - t0) / 3
    benchmark.extra_info["ratio_to_connect_bound"] = round(took / cluster.CONNECT_TIMEOUT_S, 3)
    print(f"\n{kind}: {took:.2f} s to the error, {took / cluster.CONNECT_TIMEOUT_S:.2f} x the connect bound")
