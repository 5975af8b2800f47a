"""The capture daemon over a real loopback socket with the sim camera.

Every test ends by checking the run: each journaled shot's file exists, its
sha256 matches the journal, the reply and manifest.json, and nothing else was
written.
"""

import hashlib
import json
import os
import signal
import socket
import subprocess
import sys
import threading
import time

import numpy as np
import pytest

from imgpipe import synth
from imgpipe.config import ConfigError
from imgpipe.capture.daemon import MAX_LINE, CaptureDaemon, DaemonClient, DaemonError, parse_request, running, ProtocolError
from imgpipe.capture.journal import Journal, write_manifest
from imgpipe.workspace import Workspace

NOMINAL = [0.40, -0.10, 0.30, 0.0, 3.1416, 0.0]
ACTUAL = [0.403, -0.098, 0.301, 0.0, 3.1416, 0.008]
JOINTS = [0.1, -1.2, 1.5, -1.8, -1.57, 0.3]


def make_ws(tmp_path, *, delay=0.0, faults=None, token=None, retries=2, regions=3):
    root = tmp_path / "ws"
    (root / "calibration" / "part_1").mkdir(parents=True)
    (root / "masks").mkdir()
    (root / "capture").mkdir()
    cell = f'camera = "sim"\nrobot = "sim"\n[sim_camera]\nwidth = 96\nheight = 64\ndelay_s = {delay}\n'
    if faults:
        cell += "faults = {" + ", ".join(f"{k} = {v}" for k, v in faults.items()) + "}\n"
    cell += f"[daemon]\nbackoff_s = 0.0\nretries = {retries}\n"
    if token:
        cell += f'token = "{token}"\n'
    (root / "cell.toml").write_text(cell)
    part = '[part]\nid = 1\nname = "t"\n[camera]\naperture = "22"\nshutterspeed = "1/100"\niso = 5000\n'
    for r in range(1, regions + 1):
        part += f'[[region]]\nid = {r}\ncalibration = "region_{r:02d}.jpg"\nmask = {{rect = [0, 0, 10, 10]}}\n'
    (root / "calibration" / "part_1" / "part.toml").write_text(part)
    return Workspace(root)


class InProcess:
    def __init__(self, ws, **kw):
        self.d = CaptureDaemon(ws, port=0, log=lambda m: None, **kw)
        self.d.start()
        self.t = threading.Thread(target=self.d.serve_forever)
        self.t.start()

    def client(self, **kw):
        return DaemonClient("127.0.0.1", self.d.port, **kw)

    def stop(self):
        self.d.request_stop()
        self.t.join(30)
        assert not self.t.is_alive()


@pytest.fixture
def served(tmp_path):
    started = []

    def start(**kw):
        token = kw.pop("token_in_cell", None)
        ws = make_ws(tmp_path, token=token, **{k: kw.pop(k) for k in ("delay", "faults", "retries") if k in kw})
        s = InProcess(ws, **kw)
        started.append(s)
        return ws, s

    yield start
    for s in started:
        s.stop()


def check_run(ws, run, *, part=1):
    """Journal, files, hashes and manifest agree; returns the shot records."""
    run_dir = ws.capture_dir(part) / run
    j = Journal(run_dir)
    recs = j.records()
    assert j.skipped == 0
    shots = [r for r in recs if r["event"] == "shot"]
    on_disk = {p.name for p in run_dir.iterdir()} - {"journal.jsonl", "manifest.json"}
    journaled = {f["file"] for r in shots for f in r["files"]}
    assert on_disk == journaled, "every file journaled, no stray or temporary file"
    for r in shots:
        assert r["run"] == run and r["part"] == part
        for f in r["files"]:
            data = (run_dir / f["file"]).read_bytes()
            assert hashlib.sha256(data).hexdigest() == f["sha256"] and len(data) == f["size"]
        assert r["sha256"] == r["files"][0]["sha256"]
        assert r["settings"]["iso"] == "5000" and r["exif"]["iso"] == "5000"
    saved = json.loads((run_dir / "manifest.json").read_text())
    assert saved == write_manifest(run_dir, part=part, run=run)  # manifest is what the journal says
    return shots


def raw_exchange(port, payload: bytes, *, timeout=10.0):
    """Send raw bytes, return every reply line until the server closes or goes quiet."""
    s = socket.create_connection(("127.0.0.1", port), timeout=timeout)
    s.sendall(payload)
    s.shutdown(socket.SHUT_WR)
    data = b""
    while True:
        try:
            chunk = s.recv(65536)
        except (socket.timeout, ConnectionResetError):
            break
        if not chunk:
            break
        data += chunk
    s.close()
    return data.decode().splitlines()


# ---------------------------------------------------------------- parsing (no socket)


@pytest.mark.parametrize(
    "line, code",
    [
        (b"CAPTURE one 1\n", "bad_request"),
        (b"CAPTURE 1 1.5\n", "bad_request"),
        (b"CAPTURE -1 1\n", "bad_request"),
        (b"CAPTURE 0 1\n", "bad_request"),
        (b"CAPTURE 1 01\n", "bad_request"),
        (b"CAPTURE 1 9999999\n", "bad_request"),
        (b"CAPTURE 1\n", "bad_request"),
        (b"CAPTURE 1 1 r1 extra\n", "bad_request"),
        (b"CAPTURE 1 1 ../../etc\n", "bad_run"),
        (b"CAPTURE 1 1 a/b\n", "bad_run"),
        (b"CAPTURE 1 1 /abs\n", "bad_run"),
        (b"CAPTURE 1 1 ..\n", "bad_run"),
        (b"CAPTURE 1 1 .hidden\n", "bad_run"),
        (b"CAPTURE 1 5 latest\n", "bad_run"),  # the pointer to the newest run, never a run
        (b"CAPTURE 1 5 LATEST\n", "bad_run"),  # the same folder on macOS, Windows and SMB shares
        (b"CAPTURE 1 5 Latest\n", "bad_run"),

        (b"CAPTURE 1 1 r1 file=/etc/passwd\n", "bad_request"),
        (b"CAPTURE 1 1 r1 nominal=1,2,3\n", "bad_request"),
        (b"CAPTURE 1 1 r1 actual=1,2,3,4,5,x\n", "bad_request"),
        (b"CAPTURE 1 1 r1 actual=nan,0,0,0,0,0\n", "bad_request"),
        (b"CAPTURE 1 1 r1 actual=400,0,300,0,3.14,0\n", "bad_request"),  # mm sent as m
        (b"CAPTURE 1 1 r1 joints=0,0,0,0,0,90\n", "bad_request"),  # degrees sent as rad
        (b"CAPTURE 1 1 r1 actual=1,2,3,4,5,6 actual=1,2,3,4,5,6\n", "bad_request"),
        (b"CAPTURE 1 1 r\xc3\xa9\n", "bad_request"),
        (b"CAPTURE 1 1 r\x001\n", "bad_request"),
        (b"PING now\n", "bad_request"),
        (b"\n", "bad_request"),
        (b"DELETE 1\n", "unknown_command"),
        (b"X" * (MAX_LINE + 1), "too_long"),
    ],
)
def test_parse_rejects(line, code):
    with pytest.raises(ProtocolError) as e:
        parse_request(line)
    assert e.value.code == code
    assert "\n" not in str(e.value)


def test_parse_accepts_urscript_pose_form():
    r = parse_request(b"CAPTURE 3 12 run-1.a actual=p[0.4, -0.1, 0.3, 0, 3.1416, 0] nominal=0.4,-0.1,0.3,0,3.1416,0\r\n")
    assert (r.verb, r.part, r.region, r.run) == ("CAPTURE", 3, 12, "run-1.a")
    assert r.actual == r.nominal == (0.4, -0.1, 0.3, 0.0, 3.1416, 0.0)
    assert parse_request(b"capture 1 2\n").run is None


# ---------------------------------------------------------------- over the socket


def test_capture_ping_status_settings(served):
    ws, s = served()
    with s.client() as c:
        assert c.ping()
        rel, sha = c.capture(1, 2, "r1", nominal=NOMINAL, actual=ACTUAL, joints=JOINTS)
        assert rel == "capture/part_1/r1/region_02.jpg"
        assert hashlib.sha256((ws.root / rel).read_bytes()).hexdigest() == sha
        rel2, sha2 = c.capture(1, 2, "r1")
        assert rel2 == "capture/part_1/r1/region_02_a2.jpg" and sha2 != sha
        st = c.status()
        assert st["backend"] == "sim" and st["shots"] == 2 and st["busy"] is False
        got = c.settings()
        assert got["read_back"]["iso"] == "5000" and got["applied_for"] == {"part": 1, "run": "r1"}
    shots = check_run(ws, "r1")
    assert [(r["region"], r["attempt"]) for r in shots] == [(2, 1), (2, 2)]
    assert shots[0]["nominal_tcp"] == NOMINAL and shots[0]["tcp_pose"] == ACTUAL and shots[0]["joints"] == JOINTS
    assert shots[1]["joints"] is None
    H = np.array(json.loads(shots[0]["exif"]["sim_H"]))
    np.testing.assert_allclose(H, synth.camera_homography(NOMINAL, ACTUAL, size=(96, 64)), rtol=1e-9)
    recs = Journal(ws.capture_dir(1) / "r1").records()
    assert recs[0]["event"] == "run_start" and recs[0]["settings"]["aperture"] == "22"
    m = json.loads((ws.capture_dir(1) / "r1" / "manifest.json").read_text())
    assert [(x["region"], x["file"], x["sha256"]) for x in m["shots"]] == [(2, "region_02_a2.jpg", sha2)]


def test_concurrent_clients_are_serialized(served):
    ws, s = served(delay=0.02)
    results, errors = [], []

    def worker(k):
        try:
            with s.client() as c:
                for region in (1, 2, 3):
                    results.append((region, *c.capture(1, region, "c1")))
        except Exception as e:  # pragma: no cover - reported below
            errors.append(e)

    ts = [threading.Thread(target=worker, args=(k,)) for k in range(4)]
    for t in ts:
        t.start()
    for t in ts:
        t.join(60)
    assert errors == []
    assert len(results) == 12 and len({r[1] for r in results}) == 12  # no file name handed out twice
    shots = check_run(ws, "c1")
    assert len(shots) == 12
    for region in (1, 2, 3):
        assert sorted(r["attempt"] for r in shots if r["region"] == region) == [1, 2, 3, 4]
    by_file = {f"capture/part_1/c1/{r['file']}": r["sha256"] for r in shots}
    assert all(by_file[rel] == sha for _, rel, sha in results)


def test_bad_requests_are_refused_and_the_connection_survives(served):
    ws, s = served()
    lines = [
        b"CAPTURE one 1", b"CAPTURE 1 1.5", b"CAPTURE 99 1 r1", b"CAPTURE 1 7 r1", b"CAPTURE 1 1 ../../etc",
        b"CAPTURE 1 1 a/b", b"CAPTURE 1 1 %2e%2e", b"HELLO", b"CAPTURE 1 1 r1 nominal=1,2", b"PING",
    ]
    replies = raw_exchange(s.d.port, b"".join(x + b"\n" for x in lines))
    codes = [r.split()[1] for r in replies]
    assert codes == ["bad_request", "bad_request", "unknown_part", "unknown_region", "bad_run", "bad_run", "bad_run",
                     "unknown_command", "bad_request", "PONG"]
    assert all(r.startswith("ERR ") for r in replies[:-1]) and replies[-1] == "OK PONG"
    # nothing was written anywhere
    assert [p for p in ws.capture.rglob("*")] == []
    assert not (ws.root.parent / "etc").exists()


def test_huge_line_is_refused_and_connection_closed(served):
    ws, s = served()
    replies = raw_exchange(s.d.port, b"CAPTURE 1 1 " + b"r" * 100_000 + b"\nPING\n")
    assert len(replies) == 1 and replies[0].startswith("ERR too_long")
    with s.client() as c:  # the server is fine
        assert c.ping()
    assert list(ws.capture.rglob("*")) == []


def test_partial_line_at_eof_is_never_executed(served):
    ws, s = served()
    assert raw_exchange(s.d.port, b"CAPTURE 1 1 r1") == []
    time.sleep(0.2)
    assert list(ws.capture.rglob("*.jpg")) == []


def test_camera_faults_are_retried_and_journaled(served):
    # shot indices: 0 busy, 1 ok, 2 usb reset, 3 ok, then 4 5 6 all time out (beyond 2 retries)
    ws, s = served(faults={"busy": [0], "usb_reset": [2], "timeout": [4, 5, 6]})
    with s.client() as c:
        c.capture(1, 1, "f1")
        c.capture(1, 2, "f1")
        with pytest.raises(DaemonError) as e:
            c.capture(1, 3, "f1")
        assert e.value.code == "timeout"
        assert c.ping()
    shots = check_run(ws, "f1")
    assert [(r["region"], r["retries"]) for r in shots] == [(1, 1), (2, 1)]
    faults = [(r["region"], r["code"]) for r in Journal(ws.capture_dir(1) / "f1").records("fault")]
    assert faults == [(1, "busy"), (2, "usb"), (3, "timeout"), (3, "timeout"), (3, "timeout")]


def test_wrong_exif_exposure_is_journaled_and_rejected(served):
    ws, s = served(faults={"wrong_exposure": [0]})
    with s.client() as c:
        with pytest.raises(DaemonError) as e:
            c.capture(1, 1, "x1")
        assert e.value.code == "exposure" and "iso" in e.value.message
        rel, sha = c.capture(1, 1, "x1")
    run_dir = ws.capture_dir(1) / "x1"
    recs = Journal(run_dir).records()
    shot0 = [r for r in recs if r["event"] == "shot"][0]
    assert shot0["exif_ok"] is False and shot0["exif"]["iso"] == "6400"
    assert [r["file"] for r in recs if r["event"] == "reject"] == ["region_01.jpg"]
    m = json.loads((run_dir / "manifest.json").read_text())
    assert [(x["file"], x["rejected"]) for x in m["shots"]] == [("region_01_a2.jpg", False)]
    assert rel.endswith("region_01_a2.jpg")


def test_token_required_first(tmp_path):
    ws = make_ws(tmp_path)
    s = InProcess(ws, token="s3cret")
    try:
        assert raw_exchange(s.d.port, b"PING\n") == ["ERR auth expected 'TOKEN <token>' as the first line"]
        assert raw_exchange(s.d.port, b"TOKEN wrong\nPING\n")[0].startswith("ERR auth")
        assert raw_exchange(s.d.port, b"TOKEN s3cret\nPING\n") == ["OK TOKEN", "OK PONG"]
        with s.client(token="s3cret") as c:
            assert c.capture(1, 1, "t1")[0] == "capture/part_1/t1/region_01.jpg"
        with pytest.raises(DaemonError) as e:
            s.client(token="nope").ping()
        assert e.value.code == "auth"
        assert running(ws, token="s3cret") == ("127.0.0.1", s.d.port)
    finally:
        s.stop()
    check_run(ws, "t1")
    assert running(ws, token="s3cret") is None
    assert not (ws.cache / "daemon.json").exists()


def test_capture_into_latest_is_refused_and_the_newest_run_untouched(served):
    ws, s = served()
    with s.client() as c:
        c.capture(1, 1, "r1")
        c.capture(1, 2, "r1")
        (ws.capture_dir(1) / "latest").symlink_to("r1", target_is_directory=True)
        before = (ws.capture_dir(1) / "r1" / "manifest.json").read_bytes()
        with pytest.raises(DaemonError) as e:
            c.capture(1, 3, "latest")
        assert e.value.code == "bad_run"
    assert (ws.capture_dir(1) / "r1" / "manifest.json").read_bytes() == before
    assert [r["region"] for r in check_run(ws, "r1")] == [1, 2]


def _idle_from(addr, port, n):
    """n connections from source address ``addr`` that never send; returns the sockets."""
    return [socket.create_connection(("127.0.0.1", port), timeout=5, source_address=(addr, 0)) for _ in range(n)]


def test_idle_connections_cannot_lock_the_daemon(tmp_path):
    ws = make_ws(tmp_path)
    s = InProcess(ws, first_line_timeout_s=1.0, max_per_address=4)
    idle = []
    try:
        # Sixteen connections from one host that never send: each new one takes the slot of that host's
        # longest-idle one (told why), so the host holds four at most.
        idle = _idle_from("127.0.0.2", s.d.port, 16)
        evicted = [sock.recv(200).decode() for sock in idle[:12]]
        assert all(r.startswith("ERR evicted") and "127.0.0.2 holds 4 connections" in r for r in evicted), evicted
        # Everyone else (the robot, imgpipe capture) is served meanwhile.
        with s.client() as c:
            assert c.ping()
            assert c.capture(1, 1, "i1")[0] == "capture/part_1/i1/region_01.jpg"
        # The silent four are dropped after the first-line deadline: their host may connect again.
        for sock in idle[12:]:
            sock.settimeout(10)
            assert sock.recv(200) == b""  # closed by the daemon, no reply
        again = _idle_from("127.0.0.2", s.d.port, 1)[0]
        again.sendall(b"PING\n")
        assert again.recv(200) == b"OK PONG\n"
        again.close()
    finally:
        for sock in idle:
            sock.close()
        s.stop()
    check_run(ws, "i1")


def _pinged_from(addr, port, n):
    """n connections from ``addr`` that each send PING, read OK PONG, then sit idle (issue 27's attack)."""
    out = []
    for _ in range(n):
        sock = socket.create_connection(("127.0.0.1", port), timeout=10, source_address=(addr, 0))
        sock.sendall(b"PING\n")
        assert sock.recv(200) == b"OK PONG\n"
        out.append(sock)
    return out


def test_idle_clients_that_pinged_cannot_keep_the_capture_client_out(served):
    ws, s = served()
    idle = []
    with s.client() as c:
        assert c.ping()  # the capture client, connected first: the longest idle of 127.0.0.1 below
        try:
            # 8 idle clients from our own address, 8 more each from two others: 24 for 16 slots.
            for addr in ("127.0.0.1", "127.0.0.2", "127.0.0.3"):
                idle += _pinged_from(addr, s.d.port, 8)
            # The capture client's own idle connection went to one of them; it reconnects by itself and shoots.
            assert c.capture(1, 1, "e1")[0] == "capture/part_1/e1/region_01.jpg"
            assert c.capture(1, 2, "e1")[0] == "capture/part_1/e1/region_02.jpg"
            with s.client() as fresh:  # and a new client gets in at once
                assert fresh.ping()
            st = c.status()
            assert st["clients"] <= 16
            # Each idle one either still holds its slot or was told why it lost it.
            told = 0
            for sock in idle:
                sock.setblocking(False)
                try:
                    got = sock.recv(300)
                except BlockingIOError:
                    continue
                assert got.startswith(b"ERR evicted") and b"a new client needed the slot; reconnect" in got, got
                told += 1
            assert told >= len(idle) + 1 - 16  # at least enough freed for the capture client and the fresh one
        finally:
            for sock in idle:
                sock.close()
    assert [r["region"] for r in check_run(ws, "e1")] == [1, 2]


def test_token_holder_keeps_its_idle_slot_over_clients_without_the_token(tmp_path):
    ws = make_ws(tmp_path)
    s = InProcess(ws, token="s3cret", first_line_timeout_s=30.0)
    idle = []
    try:
        with s.client(token="s3cret") as c:
            assert c.ping()
            mine = c._sock
            idle = _idle_from("127.0.0.2", s.d.port, 8) + _idle_from("127.0.0.3", s.d.port, 8)
            # One more answered request: the daemon's accept loop has seen every connection above.
            assert raw_exchange(s.d.port, b"TOKEN s3cret\nPING\n") == ["OK TOKEN", "OK PONG"]
            assert c.capture(1, 1, "k1")[0] == "capture/part_1/k1/region_01.jpg"
            assert c._sock is mine  # never evicted: the ones without the token went first
    finally:
        for sock in idle:
            sock.close()
        s.stop()
    check_run(ws, "k1")


def test_daemon_command_errors_show_toml_tables_verbatim(tmp_path):
    from typer.testing import CliRunner

    from imgpipe.cli import app

    ws = make_ws(tmp_path)
    ws.cell_toml.write_text(ws.cell_toml.read_text().replace("[daemon]\n", '[daemon]\nhost = "0.0.0.0"\n'))
    r = CliRunner().invoke(app, ["daemon", "-w", str(ws.root)])
    assert r.exit_code == 2
    assert "[daemon] host" in r.output and "\\[daemon]" not in r.output, r.output


def test_non_loopback_needs_a_token(tmp_path):
    ws = make_ws(tmp_path)
    with pytest.raises(ConfigError, match="token"):
        CaptureDaemon(ws, host="0.0.0.0", port=0)
    CaptureDaemon(ws, host="0.0.0.0", port=0, token="t0ken")  # accepted (not started)
    cell = ws.cell_toml.read_text().replace("[daemon]\n", '[daemon]\nhost = "0.0.0.0"\ntoken = "t0ken"\n')
    ws.cell_toml.write_text(cell)
    with pytest.raises(ConfigError, match="--host 0.0.0.0"):
        CaptureDaemon(ws, port=0)  # from cell.toml alone: not without an explicit --host


# ---------------------------------------------------------------- separate processes: kill and SIGTERM


def spawn_daemon(ws):
    p = subprocess.Popen([sys.executable, "-m", "imgpipe.capture.daemon", "-w", str(ws.root), "--port", "0"],
                         stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline:
        up = running(ws)
        if up:
            return p, up[1]
        if p.poll() is not None:
            raise AssertionError(p.stderr.read().decode())
        time.sleep(0.1)
    p.kill()
    raise AssertionError("daemon did not come up")


def wait_status(port, pred, timeout=30.0):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        with DaemonClient("127.0.0.1", port) as c:
            st = c.status()
        if pred(st):
            return st
        time.sleep(0.05)
    raise AssertionError(f"status never matched: {st}")


CLIENT = "import sys; from imgpipe.capture.daemon import DaemonClient; print(DaemonClient('127.0.0.1', int(sys.argv[1])).capture(1, 2, 'k1'))"


def test_client_killed_mid_shot_loses_nothing(tmp_path):
    ws = make_ws(tmp_path, delay=1.5)
    p, port = spawn_daemon(ws)
    try:
        client = subprocess.Popen([sys.executable, "-c", CLIENT, str(port)], stdout=subprocess.PIPE)
        wait_status(port, lambda st: st["busy"])
        client.kill()
        client.wait(10)
        st = wait_status(port, lambda st: st["shots"] == 1 and not st["busy"])
        assert st["errors"] == 0
        with DaemonClient("127.0.0.1", port) as c:  # still serving
            assert c.capture(1, 3, "k1")[0] == "capture/part_1/k1/region_03.jpg"
    finally:
        p.send_signal(signal.SIGTERM)
        p.wait(30)
    shots = check_run(ws, "k1")
    assert [r["region"] for r in shots] == [2, 3]


def test_sigterm_mid_shot_finishes_the_shot_then_exits(tmp_path):
    ws = make_ws(tmp_path, delay=3.0)  # long enough that SIGTERM lands inside the first shot even on a busy machine
    p, port = spawn_daemon(ws)
    replies = {}

    def shoot(key, region):
        try:
            replies[key] = DaemonClient("127.0.0.1", port).capture(1, region, "s1")
        except DaemonError as e:
            replies[key] = e.code

    t1 = threading.Thread(target=shoot, args=("first", 1))
    t1.start()
    wait_status(port, lambda st: st["busy"])
    idle = socket.create_connection(("127.0.0.1", port))  # an idle client must not keep it alive
    t2 = threading.Thread(target=shoot, args=("queued", 2))
    t2.start()
    st = wait_status(port, lambda st: st["clients"] >= 4)  # first, idle, queued and this STATUS
    assert st["in_flight"]["region"] == 1
    os.kill(p.pid, signal.SIGTERM)
    assert p.wait(30) == 0
    t1.join(10)
    t2.join(10)
    idle.close()
    rel, sha = replies["first"]
    assert rel == "capture/part_1/s1/region_01.jpg"
    assert hashlib.sha256((ws.root / rel).read_bytes()).hexdigest() == sha
    assert replies["queued"] in ("shutting_down", "unreachable")  # never shot
    shots = check_run(ws, "s1")
    assert [r["region"] for r in shots] == [1]
    assert not (ws.cache / "daemon.json").exists()
    assert running(ws) is None
