"""One shot path: one ShotTask, one worker (shot.run_shot) for live, batch and cluster; one manifest.csv writer.

Live processing puts each result in manifest.csv before the engine hears of it,
so the file grows row by row during a capture; the worker gets the region's
fingerprint and calibration pose as values (it hashes no calibration image and
reads no cell.toml or journal); the batch trusts the shot list's SHA-256.
"""

from __future__ import annotations

import concurrent.futures as cf
import shutil
from pathlib import Path
from types import SimpleNamespace

import cv2
import pytest
from typer.testing import CliRunner

from simcell import flat_ws

from imgpipe.camera.sim import SimCamera
from imgpipe.capture import engine as cap
from imgpipe.capture.events import Verdict
from imgpipe.capture.shots import ShotService
from imgpipe.cli import app
from imgpipe.config import load_workspace_cell, load_workspace_part
from imgpipe.dataset import batch, cluster, live, records, regions, shot, twin
from imgpipe.dataset.process import process_run, process_runs
from imgpipe.dataset.records import ManifestWriter, ShotRecord, Status, read_dataset_manifest
from imgpipe.robot.sim import SimRobot
from imgpipe.workspace import Workspace

SIZE = (390, 260)


@pytest.fixture()
def ws(tmp_path, warm_fixture_workspace):
    root = tmp_path / "ws"
    shutil.copytree(warm_fixture_workspace, root)
    return Workspace(root)


def _fixture_run(ws: Workspace) -> Path:
    return ws.capture_dir(1) / "fixture"


@pytest.fixture()
def sim_cell(tmp_path):
    """A calibrated three-region sim cell: a live capture with processing registers real shots."""
    ws = flat_ws(tmp_path / "cell", [1, 2, 3], size=SIZE)
    r = CliRunner().invoke(app, ["calibrate", "--part", "1", "-w", str(ws.root)])
    assert r.exit_code == 0, r.output
    return ws


def _capture(ws: Workspace, run: str, *subscribers) -> tuple:
    """A live capture with processing (as ``capture --process``, no re-shoot): its result and the subscriber."""
    cell = load_workspace_cell(ws)
    plan = cap.plan_capture(ws, 1, cell=cell, run=run)
    robot = SimRobot(cell.sim_robot)
    robot.connect()
    camera = SimCamera(cell.sim_camera)
    camera.open()
    engine = cap.CaptureEngine(plan, robot=robot, shooter=ShotService(camera), options=cap.RunOptions())
    processing = live.attach(engine, workspace=ws, reshoot=0, report=False)
    for s in subscribers:
        engine.subscribe(s)
    return engine.run(), processing


class ManifestAtVerdicts:
    """At each verdict the engine hears, what manifest.csv holds (file names)."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self.seen: list[tuple[str, list[str]]] = []

    def __call__(self, ev) -> None:
        if isinstance(ev, Verdict):
            self.seen.append((ev.file, [r.file for r in read_dataset_manifest(self.path, missing_ok=True)]))


def test_the_live_manifest_gains_a_row_with_each_result(sim_cell, monkeypatch):
    ws = sim_cell
    path = ws.dataset_dir(1, "rows") / "manifest.csv"
    writes: list[int] = []
    write = records.atomic_write_bytes

    def counted(p, data, **kw):
        if Path(p) == path:
            writes.append(data.count(b"\n") - 1)  # rows
        return write(p, data, **kw)

    monkeypatch.setattr(records, "atomic_write_bytes", counted)
    watch = ManifestAtVerdicts(path)
    res, processing = _capture(ws, "rows", watch)
    assert res.ok, res
    # each verdict finds its own row already written, beside those before it: one row per result, not all at the end
    assert [len(rows) for _, rows in watch.seen] == [1, 2, 3]
    assert all(file in rows for file, rows in watch.seen)
    assert processing.processed is not None and processing.processed.reused == 3
    # one write per result, and none after the last: completing the dataset changed no row
    assert writes == [1, 2, 3]
    assert [r.file for r in read_dataset_manifest(ws.dataset_dir(1, "rows"))] == [f for f, _ in watch.seen]


class _Engine:
    """What LiveProcessing needs of the engine; each verdict notes the rows manifest.csv holds then."""

    def __init__(self, plan, path: Path) -> None:
        self.plan, self.path, self.rows, self.warnings = plan, path, [], []

    def subscribe(self, _fn) -> None:
        pass

    def verdict(self, region, attempt, file, status, reason=None) -> None:
        self.rows.append(len(read_dataset_manifest(self.path, missing_ok=True)))

    def warn(self, text) -> None:
        self.warnings.append(text)


def test_results_that_land_together_are_written_one_by_one(tmp_path):
    """The end of a pass waits for every shot still processing: each result is written as it is taken
    (the workbench sees them one by one), never all at once after the last one."""

    plan = SimpleNamespace(part=SimpleNamespace(id=1), run="held", kind="capture", run_dir=tmp_path / "run")
    ws = Workspace(tmp_path / "ws")
    engine = _Engine(plan, ws.dataset_dir(1, "held") / "manifest.csv")
    processing = live.LiveProcessing(engine, workspace=ws, processor=object())
    processing._own = True  # as with its own ShotProcessor: it writes manifest.csv
    for k in (1, 2, 3):
        f: cf.Future = cf.Future()
        f.set_result(ShotRecord(file=f"region_0{k}.jpg", region=k, status=Status.OK))
        processing.pending[f] = (k, 1, f"region_0{k}.jpg")
    processing._collect(block=True)
    assert engine.rows == [1, 2, 3] and not engine.warnings


def test_the_writer_skips_a_rewrite_of_what_it_wrote_last(tmp_path):
    path = tmp_path / "manifest.csv"
    w = ManifestWriter(path)
    w.put(ShotRecord(file="region_01.jpg", region=1, status=Status.OK))
    first = path.stat().st_mtime_ns
    path.write_bytes(path.read_bytes())  # the same bytes, from elsewhere
    touched = path.stat().st_mtime_ns
    w.replace(list(w.records.values()))
    assert path.stat().st_mtime_ns == touched >= first  # nothing to write
    w.put(ShotRecord(file="region_02.jpg", region=2, status=Status.FLAGGED, reason="glare"))
    assert [r.file for r in read_dataset_manifest(path)] == ["region_01.jpg", "region_02.jpg"]
    assert [r.file for r in ManifestWriter.resume(path).records.values()] == ["region_01.jpg", "region_02.jpg"]


class _Inline(cf.Executor):
    def submit(self, fn, /, *args, **kwargs):
        f: cf.Future = cf.Future()
        f.set_result(fn(*args, **kwargs))
        return f


class _DaskFuture:
    def __init__(self, value) -> None:
        self.value = value

    def result(self):
        return self.value

    def cancel(self) -> None:
        pass

    def add_done_callback(self, fn) -> None:
        fn(self)


class _Client:
    """A dask client that runs each task here, as a worker would: what ClusterPool sends, unpickled."""

    status = "running"

    def submit(self, fn, *args, key, pure):
        return _DaskFuture(fn(*args))

    def close(self) -> None:
        pass


def test_one_worker_function_runs_every_shot_live_in_the_batch_and_on_a_cluster(sim_cell, monkeypatch):
    pytest.importorskip("cloudpickle", reason="the dask extra (pip install 'imgpipe[dask]')")
    ws = sim_cell
    calls: list[tuple[str, shot.ShotTask]] = []
    route = ["live"]
    real = shot.run_shot

    def spy(task):
        calls.append((route[0], task))
        return real(task)

    # the cluster's worker looks the function up by its name: it must find this one there too
    spy.__module__, spy.__qualname__ = real.__module__, real.__qualname__
    monkeypatch.setattr(shot, "run_shot", spy)
    monkeypatch.setattr(live, "get_pool", lambda workers: _Inline())  # the live pool, in this process
    threads = cv2.getNumThreads()
    try:
        res, processing = _capture(ws, "one")
        assert res.ok and processing.processed.reused == 3
        route[0] = "batch"
        assert process_run(ws.capture_dir(1) / "one", workspace=ws, workers=1, force=True, report=False).ok
        route[0] = "cluster"
        pool = cluster.ClusterPool(_Client(), "tcp://127.0.0.1:1")
        out = process_runs([ws.capture_dir(1) / "one"], workspace=ws, executor=pool, force=True, report=False)
        assert out.ok and out.counts()["ok"] + out.counts()["flagged"] == 3
    finally:
        cv2.setNumThreads(threads)
    by_route = {r: sorted(t.shot.name for rr, t in calls if rr == r) for r in ("live", "batch", "cluster")}
    assert by_route == {r: ["region_01.jpg", "region_02.jpg", "region_03.jpg"] for r in by_route}
    assert all(isinstance(t, shot.ShotTask) and t.params for _, t in calls)


def _mark_scored(task: shot.ShotTask, record: ShotRecord) -> ShotRecord:
    # a stand-in for a later per-shot step (defect scoring): module level, so that it pickles by reference
    assert task.out_path is not None and (task.out_path.parent / record.output).is_file()
    return record.replace(reason=(record.reason + "; " if record.reason else "") + "scored")


def test_the_worker_gets_values_and_runs_a_step_after_the_output(ws, monkeypatch):
    part = load_workspace_part(ws, 1)
    out_dir = ws.dataset_dir(1, "fixture")
    out_dir.mkdir(parents=True)
    tasks = shot.ShotTasks(part, workspace=ws, cache_dir=ws.feature_cache, after=_mark_scored)
    task = tasks.task(_fixture_run(ws) / "region_01.jpg", 1, out_dir / "region_01.png")
    assert task.params == regions.region_params(part, 1) and task.calibration_pose is None  # no mesh: no pose
    assert task == tasks.task(_fixture_run(ws) / "region_01.jpg", 1, out_dir / "region_01.png") and hash(task)  # a value

    def climbed(*a, **k):
        raise AssertionError("the worker climbed to the workspace, the cell or the calibration image's hash")

    regions._worker_regions.clear()  # prepared here, from the task's values: as in a fresh worker
    monkeypatch.setattr(regions, "sha256_file", climbed)
    monkeypatch.setattr(twin, "calibration_pose", climbed)
    monkeypatch.setattr(Workspace, "of_part_folder", climbed)
    record = shot.run_shot(task)
    assert record.status.written and record.output == "region_01.png", record.reason
    assert record.reason.endswith("scored")


def test_a_rerun_trusts_the_shot_lists_sha256(ws, monkeypatch):
    first = process_run(_fixture_run(ws), workspace=ws, workers=1, report=False)

    def hashed(path):
        raise AssertionError(f"{path}: hashed again; the run's shot list has its SHA-256")

    monkeypatch.setattr(batch, "sha256_file", hashed)
    again = process_run(_fixture_run(ws), workspace=ws, workers=1, report=False)
    assert again.reused == len(first.records) == 6
