"""`imgpipe process --scheduler`: a real dask scheduler and workers on 127.0.0.1, started and stopped here.

Results equal local processing (manifest rows and output bytes), a re-run skips
what is done, a worker killed mid-batch loses nothing, an unreachable scheduler
is one line and exit 2, and a worker without imgpipe or without access to the
files quarantines its shots with the reason while the batch goes on.
"""

from __future__ import annotations

import os
import pwd
import shutil
import socket
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import pytest

dask = pytest.importorskip("dask", reason="the dask extra (pip install 'imgpipe[dask]')")
distributed = pytest.importorskip("distributed")

from imgpipe.dataset import cluster  # noqa: E402
from imgpipe.dataset.process import process_run  # noqa: E402
from imgpipe.dataset.records import read_dataset_manifest  # noqa: E402
from imgpipe.extras import MissingExtraError  # noqa: E402
from imgpipe.workspace import Workspace  # noqa: E402

ROOT = Path(__file__).resolve().parents[2]
pytestmark = pytest.mark.timeout(180)


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class LoopbackCluster:
    """`dask scheduler` and `dask worker` processes on 127.0.0.1, running this worktree's imgpipe."""

    def __init__(self, tmp: Path) -> None:
        self.tmp = tmp
        self.address = f"tcp://127.0.0.1:{_free_port()}"
        self.env = {**os.environ, "PYTHONPATH": str(ROOT), "OMP_NUM_THREADS": "1"}
        self.procs: list[subprocess.Popen] = []
        self.scratch: list[str] = []
        self.scheduler = self._start(["scheduler", "--host", "127.0.0.1", "--port", self.address.rsplit(":", 1)[1], "--no-dashboard"], "scheduler")
        self.client = distributed.Client(self.address, timeout=60, set_as_default=False)

    def _start(self, args: list[str], name: str, *, env=None, user: str | None = None) -> subprocess.Popen:
        cmd = [sys.executable, "-m", "dask", *args]
        if user:
            pw = pwd.getpwnam(user)
            cmd = ["setpriv", f"--reuid={pw.pw_uid}", f"--regid={pw.pw_gid}", "--clear-groups", *cmd]
        log = open(self.tmp / f"{name}.log", "wb")
        p = subprocess.Popen(cmd, env=env or self.env, stdout=log, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
                             cwd="/" if user else self.tmp, start_new_session=True)
        log.close()
        self.procs.append(p)
        return p

    def start_worker(self, name: str, *, env=None, user: str | None = None, wait: bool = True) -> str:
        """Start one single-threaded worker without a nanny (killing it kills the worker); its address."""
        # another user cannot enter pytest's 0700 folders: its scratch space is a fresh folder in /tmp
        local = tempfile.mkdtemp(prefix=f"imgpipe-dask-{name}-", dir=None if user else self.tmp)
        if user:
            self.scratch.append(local)
        os.chmod(local, 0o777)
        before = set(self.client.scheduler_info(n_workers=-1)["workers"])
        self._start(["worker", self.address, "--host", "127.0.0.1", "--nthreads", "1", "--no-nanny", "--no-dashboard",
                     "--name", name, "--local-directory", local, "--death-timeout", "60"], name, env=env, user=user)
        deadline = time.monotonic() + 90
        while time.monotonic() < deadline:
            new = {a for a, w in self.client.scheduler_info(n_workers=-1)["workers"].items() if w.get("name") == name} - before
            if new:
                return new.pop()
            time.sleep(0.2)
        raise AssertionError(f"worker {name} did not register: {(self.tmp / f'{name}.log').read_text()[-2000:]}")

    def pid(self, address: str) -> int:
        return self.client.run(os.getpid, workers=[address])[address]

    def close(self) -> None:
        try:
            self.client.close(timeout=10)
        except Exception:
            pass
        # workers first: a worker whose scheduler went away first waits to reconnect
        for group in (self.procs[1:], self.procs[:1]):
            for p in group:
                if p.poll() is None:
                    p.terminate()
            for p in group:
                try:
                    p.wait(timeout=5)
                except subprocess.TimeoutExpired:
                    p.kill()
                    p.wait(timeout=10)
        for d in self.scratch:
            shutil.rmtree(d, ignore_errors=True)


@pytest.fixture(scope="module")
def dask_cluster(tmp_path_factory):
    c = LoopbackCluster(tmp_path_factory.mktemp("dask"))
    try:
        c.workers = [c.start_worker("w1"), c.start_worker("w2")]
        yield c
    finally:
        c.close()
        cluster.close_cluster()


@pytest.fixture()
def ws(tmp_path, warm_fixture_workspace):
    root = tmp_path / "ws"
    shutil.copytree(warm_fixture_workspace, root)
    return Workspace(root)


def _run(ws: Workspace) -> Path:
    return ws.capture_dir(1) / "fixture"


def _rows(out_dir: Path) -> dict[str, dict]:
    # every column but the time a shot took
    return {r.file: {k: v for k, v in r.to_row().items() if k != "seconds"} for r in read_dataset_manifest(out_dir / "manifest.csv")}


def _outputs(out_dir: Path) -> dict[str, bytes]:
    return {p.name: p.read_bytes() for p in sorted(out_dir.glob("*.png"))}


@pytest.fixture(scope="module")
def local_result(tmp_path_factory, warm_fixture_workspace):
    """The fixture run processed locally, in this process: what the cluster must reproduce."""
    root = tmp_path_factory.mktemp("local") / "ws"
    shutil.copytree(warm_fixture_workspace, root)
    res = process_run(root / "capture" / "part_1" / "fixture", workspace=Workspace(root), workers=1, report=False)
    return _rows(res.out_dir), _outputs(res.out_dir)


def test_cluster_results_equal_local_processing_and_a_rerun_skips_them(dask_cluster, ws, local_result):
    rows, outputs = local_result
    assert len(rows) == 6 and len(outputs) == 6
    with distributed.get_task_stream(client=dask_cluster.client) as ts:
        res = process_run(_run(ws), workspace=ws, scheduler=dask_cluster.address, report=False)
    shots = [t for t in ts.data if str(t["key"]).startswith("imgpipe-shot-")]
    assert len(shots) == 6 and {t["worker"] for t in shots} <= set(dask_cluster.workers), shots  # ran on the cluster
    assert all(r.status.written for r in res.records), [r.reason for r in res.records]
    assert _rows(res.out_dir) == rows
    assert _outputs(res.out_dir) == outputs  # byte for byte
    with distributed.get_task_stream(client=dask_cluster.client) as ts:
        again = process_run(_run(ws), workspace=ws, scheduler=dask_cluster.address, report=False)
    assert again.reused == 6 and not [t for t in ts.data if str(t["key"]).startswith("imgpipe-shot-")]


def test_a_worker_killed_mid_batch_loses_nothing_and_writes_each_shot_once(dask_cluster, ws, local_result, tmp_path):
    rows, outputs = local_result
    # A fresh worker: its first shot imports OpenCV and imgpipe first, so it is surely still running when killed.
    victim = dask_cluster.start_worker("victim")
    victim_pid = dask_cluster.pid(victim)
    held: list = []

    def kill_when_busy() -> None:
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline and not held:
            keys = dask_cluster.client.processing(workers=[victim]).get(victim, [])
            if keys:
                os.kill(victim_pid, 9)
                held.extend(keys)
                return
            time.sleep(0.01)

    killer = threading.Thread(target=kill_when_busy, daemon=True)
    killer.start()
    with distributed.get_task_stream(client=dask_cluster.client) as ts:
        res = process_run(_run(ws), workspace=ws, scheduler=dask_cluster.address, report=False)
    killer.join(timeout=60)
    assert held, "the victim worker never got a shot"
    done_on = {t["key"]: t["worker"] for t in ts.data if t.get("status", "OK") == "OK"}
    for key in held:  # the shots in flight on the dead worker were done elsewhere
        assert key in done_on and done_on[key] != victim, (key, done_on)
    assert [r.file for r in res.records] == sorted(rows) and all(r.status.written for r in res.records)
    assert _rows(res.out_dir) == rows  # one row per shot, as local
    assert _outputs(res.out_dir) == outputs
    assert not list(res.out_dir.glob(".*.tmp")), list(res.out_dir.iterdir())


@pytest.mark.parametrize("kind", ["refused", "silent"])
def test_a_scheduler_that_does_not_answer_is_one_line_and_exit_2(tmp_path, kind):
    listener = None
    port = _free_port()
    if kind == "silent":  # accepts the connection (kernel backlog) and never speaks
        listener = socket.socket()
        listener.bind(("127.0.0.1", port))
        listener.listen(8)
    try:
        r = subprocess.run(
            [sys.executable, "-m", "imgpipe", "process", str(ROOT / "fixtures" / "workspace" / "capture" / "part_1" / "fixture"),
             "--out", str(tmp_path / "out"), "--scheduler", f"tcp://127.0.0.1:{port}"],
            env={**os.environ, "PYTHONPATH": str(ROOT), "COLUMNS": "80"}, capture_output=True, text=True, timeout=60, cwd=ROOT,
        )
    finally:
        if listener:
            listener.close()
    assert r.returncode == 2, (r.returncode, r.stderr)
    errors = [line for line in r.stderr.splitlines() if line.startswith("error:")]
    assert len(errors) == 1 and "Traceback" not in r.stderr, r.stderr
    assert f"tcp://127.0.0.1:{port}" in errors[0] and "no dask scheduler answered" in errors[0], errors
    # the probe's reason, not a clock (bench_cluster times it): refused at once, silent at the connect bound
    why = ("(connection refused)" if kind == "refused"
           else f"within {cluster.CONNECT_TIMEOUT_S:g} s (connected, but no dask handshake)")
    assert why in errors[0], errors
    assert not (tmp_path / "out" / "part_1").exists() or not any((tmp_path / "out" / "part_1").rglob("*.png"))


@pytest.mark.parametrize("address", ["127.0.0.1:8786", "http://h:1", "tcp://h", "tcp://h:99999", "tcp://h:1/x"])
def test_a_malformed_scheduler_address_says_what_is_expected(address):
    with pytest.raises(cluster.ClusterError, match="expected tcp://HOST:PORT"):
        cluster.check_address(address)


def test_without_dask_the_scheduler_option_names_the_extra(monkeypatch):
    monkeypatch.setitem(sys.modules, "distributed", None)
    with pytest.raises(MissingExtraError) as e:
        cluster.get_cluster("tcp://127.0.0.1:1")
    assert e.value.extra == "dask" and "pip install 'imgpipe[dask]'" in str(e.value) and "\n" not in str(e.value)


def _pinned(address: str):
    return dask.annotate(workers=[address], allow_other_workers=False)


def test_a_worker_without_imgpipe_quarantines_its_shots_and_the_batch_goes_on(dask_cluster, ws, tmp_path):
    block = tmp_path / "no_imgpipe.py"  # a worker environment where imgpipe is not importable
    block.write_text("import sys\nsys.modules['imgpipe'] = None\n")
    bad = dask_cluster.start_worker("no-imgpipe", env={**dask_cluster.env, "DASK_DISTRIBUTED__WORKER__PRELOAD": f'["{block}"]'})
    try:
        with _pinned(bad):
            res = process_run(_run(ws), workspace=ws, scheduler=dask_cluster.address, report=False)
        assert len(res.records) == 6
        for r in res.records:
            assert r.status == "quarantined" and not r.output, r
            assert r.reason.startswith(f"worker {bad}: cannot import imgpipe") and "install imgpipe" in r.reason, r.reason
        assert not list(res.out_dir.glob("*.png"))
        assert dask_cluster.client.run(os.getpid, workers=[bad])  # still alive: it did not die on the task
    finally:
        dask_cluster.client.retire_workers([bad], close_workers=True)
    # Those shots are not "done": a re-run on the good workers does them.
    again = process_run(_run(ws), workspace=ws, scheduler=dask_cluster.address, report=False)
    assert again.reused == 0 and all(r.status.written for r in again.records), [r.reason for r in again.records]


@pytest.mark.skipif(os.geteuid() != 0 or not shutil.which("setpriv"), reason="needs root and setpriv to run a worker as another user")
def test_a_worker_that_cannot_read_the_workspace_quarantines_with_the_path(dask_cluster, ws):
    # The workspace sits under pytest's 0700 temporary folder: a worker running as nobody cannot see it.
    stranger = dask_cluster.start_worker("nobody", user="nobody", env={**dask_cluster.env, "HOME": str(dask_cluster.tmp)})
    try:
        with _pinned(stranger):
            res = process_run(_run(ws), workspace=ws, scheduler=dask_cluster.address, report=False)
        assert len(res.records) == 6
        for r in res.records:
            assert r.status == "quarantined", r
            assert r.reason.startswith(f"worker {stranger}: {_run(ws) / r.file}: shot not found there"), r.reason
            assert "same path" in r.reason
    finally:
        dask_cluster.client.retire_workers([stranger], close_workers=True)


# --------------------------------------------------------------------------- the connection deadline


def test_a_refused_scheduler_is_told_at_once_without_waiting_out_the_deadline(monkeypatch):
    imported = []
    real = cluster._distributed
    monkeypatch.setattr(cluster, "_distributed", lambda: imported.append(1) or real())
    port = _free_port()  # nothing listens there
    with pytest.raises(cluster.ClusterError) as e:
        cluster.get_cluster(f"tcp://127.0.0.1:{port}", timeout_s=20)  # a deadline the test would notice waiting out
    msg = str(e.value)
    assert "connection refused" in msg and f"tcp://127.0.0.1:{port}" in msg and "within" not in msg and "\n" not in msg
    assert not imported  # the refusal is known before dask is imported (0.8 s)


@pytest.fixture()
def peer():
    """A TCP peer on 127.0.0.1: ``peer(send)`` accepts connections and sends ``send`` (None: never speaks)."""
    socks = []

    def start(send):
        ls = socket.socket()
        ls.bind(("127.0.0.1", 0))
        ls.listen(8)
        socks.append(ls)

        def serve():
            while True:
                try:
                    c, _ = ls.accept()
                except OSError:
                    return
                socks.append(c)
                if send is not None:
                    c.sendall(send)

        threading.Thread(target=serve, daemon=True).start()
        return f"tcp://127.0.0.1:{ls.getsockname()[1]}"

    yield start
    for s in socks:
        s.close()


def test_a_peer_that_never_speaks_dask_is_refused_by_the_probe(peer, monkeypatch):
    address = peer(None)
    monkeypatch.setattr(cluster, "_distributed", lambda: pytest.fail("dask imported for a peer that never answered"))
    with pytest.raises(cluster.ClusterError, match=r"within 0\.3 s \(connected, but no dask handshake\)"):
        cluster.get_cluster(address, timeout_s=0.3)


def test_the_connection_deadline_is_passed_through_to_dask(peer, monkeypatch):
    address = peer(b"\x01")  # a scheduler speaks first: its handshake
    seen = {}

    class Client:
        status = "running"

        def __init__(self, addr, **kw):
            seen.update(kw, address=addr)

        def close(self):
            pass

    monkeypatch.setattr(cluster, "_distributed", lambda: type("distributed", (), {"Client": Client}))
    monkeypatch.setattr(cluster, "_clusters", {})
    pool = cluster.get_cluster(address, timeout_s=2.5)
    assert pool.client.status == "running" and seen["address"] == address and seen["set_as_default"] is False
    assert 0 < seen["timeout"] <= 2.5  # one deadline for the probe and dask's connect, not one each
    assert cluster.CONNECT_TIMEOUT_S == 3.0
    doc = (ROOT / "docs" / "tutorials" / "cluster.md").read_text()
    assert f"`imgpipe.dataset.cluster.CONNECT_TIMEOUT_S`, is {cluster.CONNECT_TIMEOUT_S:g} s" in doc
