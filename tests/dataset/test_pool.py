"""imgpipe.dataset.pool: the one worker pool; its workers do not outlive a killed command (issue 14, item 8)."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest

pytestmark = pytest.mark.skipif(not Path("/proc").is_dir(), reason="reads /proc (Linux)")

ROOT = Path(__file__).resolve().parents[2]

OWNER = textwrap.dedent("""
    import os, sys, time
    if __name__ == "__main__":
        from imgpipe.dataset import pool
        p = pool.get_pool(2)
        busy = [p.submit(time.sleep, 120) for _ in range(2)]
        time.sleep(1.0)
        print(os.getpid(), flush=True)
        time.sleep(120)
""")


def _children(pid: int) -> set[int]:
    out = set()
    for d in Path("/proc").iterdir():
        if d.name.isdigit():
            try:
                ppid = int((d / "stat").read_text().rsplit(")", 1)[1].split()[1])
            except (OSError, ValueError, IndexError):
                continue
            if ppid == pid:
                out.add(int(d.name))
    return out


def test_workers_and_helpers_exit_when_the_command_is_killed(tmp_path):
    script = tmp_path / "owner.py"
    script.write_text(OWNER)
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    proc = subprocess.Popen([sys.executable, str(script)], stdout=subprocess.PIPE, text=True, env=env, cwd=tmp_path)
    try:
        owner = int(proc.stdout.readline())
        helpers = _children(owner)  # the forkserver and the resource tracker
        workers = set().union(*(_children(h) for h in helpers))
        assert len(workers) >= 2, (helpers, workers)
        os.kill(owner, signal.SIGKILL)  # no cleanup runs in the owner
        proc.wait(10)
        left = helpers | workers
        deadline = time.monotonic() + 15
        while left and time.monotonic() < deadline:
            left = {p for p in left if Path(f"/proc/{p}").exists() and "Z" not in Path(f"/proc/{p}/stat").read_text().split()[2]}
            time.sleep(0.2)
        assert not left, f"still running after the owner was killed: {sorted(left)}"
    finally:
        for p in _children(proc.pid) | {proc.pid}:
            try:
                os.kill(p, signal.SIGKILL)
            except ProcessLookupError:
                pass


WARM = textwrap.dedent("""
    import sys
    if __name__ == "__main__":
        from imgpipe.dataset import pool
        here = "imgpipe.sim" in sys.modules
        check = "[m in __import__('sys').modules for m in ('imgpipe.dataset.shot', 'imgpipe.sim', 'trimesh')]"
        print(here, pool.get_pool(2).submit(eval, check).result(timeout=120))
""")


def test_a_new_worker_starts_with_the_shot_path_and_the_twin_already_imported(tmp_path):
    """The forkserver imports them once (``pool.PRELOAD``): a worker forked from it needs no import of its own for a
    simulated shot's truth (the twin, trimesh), though the command that owns the pool never imported them."""
    pytest.importorskip("moderngl")
    pytest.importorskip("trimesh")
    script = tmp_path / "warm.py"
    script.write_text(WARM)
    r = subprocess.run([sys.executable, str(script)], capture_output=True, text=True, timeout=180, cwd=tmp_path,
                       env={**os.environ, "PYTHONPATH": str(ROOT)})
    assert r.returncode == 0, r.stderr
    assert r.stdout.split() == ["False", "[True,", "True,", "True]"], r.stdout


THREADS = textwrap.dedent("""
    import os
    if __name__ == "__main__":
        from imgpipe.dataset import pool
        p = pool.get_pool(1)
        names = ["OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS", "LP_NUM_THREADS"]
        print(*[p.submit(os.getenv, k).result() for k in names], *[os.getenv(k) for k in names])
""")


def test_a_worker_runs_blas_and_the_renderer_on_one_thread_and_keeps_what_the_user_set(tmp_path):
    """Where the user set none, the workers get 1 (numpy and Mesa read them in the forkserver as they load) and the
    command itself is left as it was; a value the user set reaches the workers unchanged."""
    script = tmp_path / "threads.py"
    script.write_text(THREADS)
    env = {k: v for k, v in os.environ.items() if k not in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS",
                                                           "LP_NUM_THREADS")}
    r = subprocess.run([sys.executable, str(script)], capture_output=True, text=True, timeout=180, cwd=tmp_path,
                       env={**env, "PYTHONPATH": str(ROOT), "MKL_NUM_THREADS": "3"})
    assert r.returncode == 0, r.stderr
    # workers: OPENBLAS OMP MKL LP, then the command's own
    assert r.stdout.split() == ["1", "1", "3", "1", "None", "None", "3", "None"], r.stdout
