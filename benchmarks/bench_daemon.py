"""Daemon overhead per shot vs the sim camera's own per-shot time at full size (same run).

Overhead = everything ``CaptureDaemon.capture`` does around the camera for one
request: parsing the line, picking the file name (reads the journal), the
handover of a 25 MB file (hash + temporary file + fsync + rename), the
fsynced journal append, the EXIF check and the atomic manifest rewrite. The
camera there is a stand-in whose "download" is exactly that 25 MB handover.

Reference = ``SimCamera.capture`` at 6240x4160 (render at the actual pose,
sensor noise, JPEG encode, its own handover), median over the same rounds:
each round is one sim shot, then one timed daemon capture, as in operation
(the disk writes the previous file back during the camera's time). Medians,
not minima. Back-to-back handovers, with no camera time between them, are
reported too: they measure the disk, not the daemon.

Target: ratio < 0.05. Run: ``pytest benchmarks/bench_daemon.py -s``.
"""

from __future__ import annotations

import hashlib
import os
import statistics
import time
from pathlib import Path

from imgpipe.camera import Shot, ShotView, save_file
from imgpipe.camera.exif import exif_app1
from imgpipe.camera.sim import SimCamera
from imgpipe.config import CameraSettings, SimCameraOptions
from imgpipe.capture.daemon import CaptureDaemon, parse_request
from imgpipe.imageio import atomic_write_bytes
from imgpipe.workspace import Workspace

NOMINAL = [0.40, -0.10, 0.30, 0.0, 3.1416, 0.0]
ACTUAL = [0.4015, -0.099, 0.3003, 0.001, 3.1410, 0.004]
FILE_BYTES = 25_000_000


class HandoverCamera:
    """A camera whose shot is only the daemon-side handover of a 25 MB file."""

    backend = "bench"

    def __init__(self) -> None:
        app1 = exif_app1(aperture="22", shutterspeed="1/100", iso="5000")
        self.data = b"\xff\xd8" + app1 + os.urandom(FILE_BYTES - len(app1) - 4) + b"\xff\xd9"
        self.exif = {"aperture": "22", "shutterspeed": "1/100", "iso": "5000"}

    def open(self) -> None: ...

    def close(self) -> None: ...

    def describe(self) -> str:
        return "25 MB handover"

    def apply_settings(self, settings: CameraSettings) -> dict[str, str]:
        return {"autoexposuremode": "Manual", **settings.model_dump(exclude_none=True)}

    def read_settings(self) -> dict[str, str]:
        return self.apply_settings(CameraSettings())

    def capture(self, dest_dir: Path, stem: str, *, view: ShotView | None = None) -> Shot:
        sf = save_file(Path(dest_dir) / f"{stem}.jpg", self.data)
        return Shot(files=[sf], settings=self.read_settings(), exif=dict(self.exif))


def _workspace(root: Path) -> Workspace:
    (root / "calibration" / "part_1").mkdir(parents=True)
    (root / "capture").mkdir()
    (root / "cell.toml").write_text('camera = "sim"\nrobot = "sim"\n')
    (root / "calibration" / "part_1" / "part.toml").write_text(
        '[part]\nid = 1\n[camera]\naperture = "22"\nshutterspeed = "1/100"\niso = 5000\n'
        '[[region]]\nid = 1\ncalibration = "region_01.jpg"\nmask = {rect = [0, 0, 10, 10]}\n'
    )
    return Workspace(root)


def test_daemon_overhead_vs_sim_camera(benchmark, tmp_path):
    cam = SimCamera(SimCameraOptions())
    cam.open()
    cam.apply_settings(CameraSettings())
    view = ShotView(1, 1, NOMINAL, ACTUAL)
    cam.capture(tmp_path / "warm", "w", view=view)  # first shot builds the surface texture
    ref: list[float] = []

    def sim_shot() -> None:
        t = time.perf_counter()
        cam.capture(tmp_path / "ref", f"r{len(ref)}", view=view)
        ref.append(time.perf_counter() - t)

    ws = _workspace(tmp_path / "ws")
    d = CaptureDaemon(ws, camera=HandoverCamera(), port=0, log=lambda m: None)
    d.camera.open()
    line = b"CAPTURE 1 1 bench actual=p[0.4015, -0.099, 0.3003, 0.001, 3.141, 0.004] nominal=0.4,-0.1,0.3,0,3.1416,0\n"
    d.capture(parse_request(line))  # run_start + first journal line out of the way

    def one() -> None:
        d.capture(parse_request(line))

    # As in operation, every handover follows a camera shot (timed as the reference in the
    # same rounds), so the disk has the camera's time to write back the previous file.
    benchmark.pedantic(one, setup=sim_shot, rounds=15, iterations=1, warmup_rounds=1)
    ref_s = statistics.median(ref[1:])
    over_s = benchmark.stats.stats.median
    ratio = over_s / ref_s
    # Back to back, no camera time between handovers: bounded by the disk's write speed.
    b2b_s = _median(lambda i: one())
    # The floor under the overhead, same run: hashing 25 MB, and writing + fsyncing it.
    data = d.camera.data
    sha_s = _median(lambda i: hashlib.sha256(data).hexdigest())
    writes = []
    for i in range(3):
        sim_shot()  # the same duty cycle as above
        t = time.perf_counter()
        atomic_write_bytes(tmp_path / "floor" / f"w{i}.bin", data)
        writes.append(time.perf_counter() - t)
    write_s = statistics.median(writes)
    direct_s = _direct_write_s(tmp_path / "floor", data)
    benchmark.extra_info.update(
        {"sim_shot_s": round(ref_s, 4), "daemon_overhead_s": round(over_s, 4), "ratio": round(ratio, 4),
         "target_ratio": 0.05, "file_bytes": FILE_BYTES, "size": "6240x4160", "back_to_back_s": round(b2b_s, 4),
         "sha256_alone_s": round(sha_s, 4), "write_fsync_alone_s": round(write_s, 4),
         "o_direct_write_s": None if direct_s is None else round(direct_s, 4)}
    )
    print(f"\nsim camera shot {ref_s * 1000:.0f} ms, daemon overhead {over_s * 1000:.1f} ms per shot "
          f"(25 MB file), ratio {ratio:.3f} (target < 0.05); back to back without camera time "
          f"{b2b_s * 1000:.0f} ms; floor: sha256 {sha_s * 1000:.1f} ms, write+fsync {write_s * 1000:.1f} ms"
          + ("" if direct_s is None else f", the disk itself (O_DIRECT) {direct_s * 1000:.1f} ms"))


def _direct_write_s(folder: Path, data: bytes, n: int = 3) -> float | None:
    """Median seconds to write ``data`` with O_DIRECT (no page cache: what the device sustains),
    or None where the file system refuses O_DIRECT (tmpfs)."""
    import mmap

    size = -(-len(data) // 4096) * 4096
    buf = mmap.mmap(-1, size)  # page-aligned, as O_DIRECT needs
    buf[: len(data)] = data
    view = memoryview(buf)
    ts = []
    try:
        for i in range(n):
            try:
                fd = os.open(folder / f"direct{i}.bin", os.O_WRONLY | os.O_CREAT | getattr(os, "O_DIRECT", 0), 0o644)
            except OSError:
                return None
            try:
                t = time.perf_counter()
                for off in range(0, size, 1 << 20):
                    os.write(fd, view[off : off + (1 << 20)])
                os.fsync(fd)
                ts.append(time.perf_counter() - t)
            except OSError:
                return None
            finally:
                os.close(fd)
    finally:
        view.release()
        buf.close()
    return statistics.median(ts)


def _median(fn, n: int = 5) -> float:
    ts = []
    for i in range(n):
        t = time.perf_counter()
        fn(i)
        ts.append(time.perf_counter() - t)
    return statistics.median(ts)


class InstantCamera(HandoverCamera):
    """A camera whose shot is a 64 KB file: what is left is the daemon's own bookkeeping."""

    def __init__(self) -> None:
        super().__init__()
        self.data = self.data[:65534] + b"\xff\xd9"


def test_daemon_bookkeeping_per_shot(benchmark, tmp_path):
    """Parsing, part lookup, file naming, the fsynced journal append, the EXIF check and the
    manifest, without the file handover: the part of the overhead that is the daemon's design."""
    ws = _workspace(tmp_path / "ws")
    d = CaptureDaemon(ws, camera=InstantCamera(), port=0, log=lambda m: None)
    d.camera.open()
    line = b"CAPTURE 1 1 bench actual=0.4015,-0.099,0.3003,0.001,3.141,0.004 nominal=0.4,-0.1,0.3,0,3.1416,0\n"
    d.capture(parse_request(line))
    benchmark.pedantic(lambda: d.capture(parse_request(line)), rounds=23, iterations=1, warmup_rounds=2)
    med = benchmark.stats.stats.median
    benchmark.extra_info.update({"bookkeeping_s": round(med, 5), "shots_in_journal": d.stats["shots"]})
    print(f"\ndaemon bookkeeping per shot (no file handover): {med * 1000:.2f} ms median over a 26-shot run")


def _churn(port: int, addr: str, stop: "threading.Event") -> None:
    """An attacker that keeps 8 idle connections from ``addr`` (each sent PING), reopening each one it loses at once."""
    import socket

    mine: list = []
    while not stop.is_set():
        for x in list(mine):
            x.setblocking(False)
            try:
                x.recv(300)  # anything (the eviction notice) or EOF: this one is gone
                x.close()
                mine.remove(x)
            except BlockingIOError:
                pass
            except OSError:
                x.close()
                mine.remove(x)
        while len(mine) < 8 and not stop.is_set():
            try:
                x = socket.create_connection(("127.0.0.1", port), timeout=5, source_address=(addr, 0))
                x.sendall(b"PING\n")
                if x.recv(200).startswith(b"OK"):
                    mine.append(x)
                else:
                    x.close()
            except OSError:
                pass
        stop.wait(0.01)
    for x in mine:
        x.close()


def test_requests_get_through_idle_clients_that_reconnect(tmp_path):
    """Issue 27 item 1, as measured to choose the remedy: 3 x 8 idle clients (127.0.0.1-3) that reconnect at
    once whenever dropped, against 20 captures on one kept connection and 20 fresh connections' PINGs.

    A short idle limit would not help here (they reconnect); taking the longest-idle slot for a newcomer does.
    Prints how many got through and their latency (median, max); asserts only that all did.
    """
    import threading

    from imgpipe.capture.daemon import DaemonClient, DaemonError

    ws = _workspace(tmp_path / "ws")
    ws.part_toml(1).write_text(ws.part_toml(1).read_text() + "".join(
        f'[[region]]\nid = {r}\ncalibration = "region_{r:02d}.jpg"\nmask = {{rect = [0, 0, 10, 10]}}\n' for r in (2, 3)))
    ws.cell_toml.write_text('camera = "sim"\nrobot = "sim"\n[sim_camera]\nwidth = 96\nheight = 64\n')  # small shots: the slots are measured
    d = CaptureDaemon(ws, port=0, log=lambda m: None)
    d.start()
    server = threading.Thread(target=d.serve_forever)
    server.start()
    stop = threading.Event()
    attackers = [threading.Thread(target=_churn, args=(d.port, a, stop)) for a in ("127.0.0.1", "127.0.0.2", "127.0.0.3")]
    lat, failed = [], []
    try:
        for t in attackers:
            t.start()
        stop.wait(2.0)  # let them take every slot
        with DaemonClient("127.0.0.1", d.port) as c:
            for i in range(20):
                t0 = time.perf_counter()
                try:
                    c.capture(1, 1 + i % 3, "churn")
                    lat.append(time.perf_counter() - t0)
                except DaemonError as e:
                    failed.append(str(e))
        for _ in range(20):
            t0 = time.perf_counter()
            try:
                with DaemonClient("127.0.0.1", d.port) as f:
                    f.ping()
                lat.append(time.perf_counter() - t0)
            except DaemonError as e:
                failed.append(str(e))
    finally:
        stop.set()
        for t in attackers:
            t.join()
        d.request_stop()
        server.join(30)
    times = f"; median {statistics.median(lat) * 1000:.1f} ms, max {max(lat) * 1000:.1f} ms" if lat else ""
    print(f"\n{len(lat)} of 40 requests through 24 churning idle clients{times}" + (f"; refused: {failed[0]}" if failed else ""))
    assert not failed, failed[:3]
