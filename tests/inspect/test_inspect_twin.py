"""imgpipe inspect and the trainer exports on the twin (reduced size), checked against the truth beside each shot.

Five good runs (defects = 0) and one run with defects, each a new visit (landing error, sensor
noise, light drift, albedo) of a part whose grain is pinned to the design's (``individual_share =
0``: five parts' own grain would make the handful of defect checks below depend on which outputs
the detector calls, a figure benchmarks/bench_inspect.py measures). So these tests check the plumbing against the truth (where a
blob is on the part, which defects land in which output, which outputs a good part fills), not the
detector's quality (benchmarks/bench_inspect.py). (Copies of one good run would not do: a model
of identical images has no spread, and every residual misregistration becomes an alarm.)
"""

from __future__ import annotations

import csv
import importlib.util
import json
import subprocess
import sys

import numpy as np
import pytest
from typer.testing import CliRunner

from imgpipe import sim
from imgpipe.config import edit_toml
from imgpipe.workspace import INSPECT_NAME, Workspace

pytest.importorskip("moderngl")
pytest.importorskip("trimesh")
try:
    sim.renderer_info()
except sim.RendererUnavailable as _e:
    pytest.skip(str(_e), allow_module_level=True)

from imgpipe import demo  # noqa: E402
from imgpipe.cli import app  # noqa: E402
from imgpipe.dataset.export import export_dataset  # noqa: E402
from imgpipe.dataset.mvtec import export_mvtec  # noqa: E402
from imgpipe.dataset.records import Status, read_dataset_manifest  # noqa: E402
from imgpipe.dataset.truth_labels import defects_in_outputs  # noqa: E402

# Six CAD runs in the fixture: about 80 s of CPU on a quiet 2-core machine, several times the wall under load.
pytestmark = pytest.mark.timeout(1800)

SIZE = (624, 416)
GOOD = [f"g{i}" for i in range(1, 6)]
AREA = 300.0  # the planner's mm^2 per sample: fewer, larger views than the demo's, to keep six runs short


@pytest.fixture(scope="module")
def cad(tmp_path_factory):
    ws = Workspace(tmp_path_factory.mktemp("inspect_cad"))
    vane = sim.VaneParams(n_chord=64, n_span=32)
    demo.write_cad_workspace(ws.root, size=SIZE, defects=0, vane=vane)
    with edit_toml(ws.cell_toml) as doc:
        doc["sim_camera"]["individual_share"] = 0.0
    for run in GOOD:
        demo.run_cad_demo(ws, size=SIZE, area_per_sample_mm2=AREA, run=run, yes=True, workers=1)
    with edit_toml(ws.cell_toml) as doc:
        doc["sim_camera"]["defects"] = 8
    demo.run_cad_demo(ws, size=SIZE, area_per_sample_mm2=AREA, run="d1", yes=True, workers=1)
    return ws


def _cli(*args):
    return CliRunner().invoke(app, list(args), prog_name="imgpipe")


@pytest.fixture(scope="module")
def trained(cad):
    """``imgpipe inspect train --part 2 g1..g5 --json`` once for the module: its JSON line."""
    r = _cli("inspect", "train", "--part", "2", *GOOD, "-w", str(cad.root), "--json")
    assert r.exit_code == 0, r.output
    return json.loads(r.stdout.strip().splitlines()[-1])


@pytest.fixture(scope="module")
def scored(cad, trained):
    """``imgpipe inspect d1 --part 2 --json`` on the trained models, once for the module: its rows."""
    r = _cli("inspect", "d1", "--part", "2", "-w", str(cad.root), "--json")
    assert r.exit_code in (0, 1), r.output
    return json.loads(r.stdout.strip().splitlines()[-1])["runs"][0]["rows"]


def test_blobs_sit_on_the_truths_defects_in_the_part_frame(cad, trained, scored):
    ws, j, rows = cad, trained, scored
    ok = {run: {rec.region for rec in read_dataset_manifest(ws.dataset_dir(2, run)) if rec.status == Status.OK} for run in GOOD}
    everywhere = set.intersection(*ok.values())
    assert everywhere and sorted(map(int, j["trained"])) == sorted(everywhere)  # 5 good parts: exactly the minimum
    assert {int(k) for k in j["too_few"]} == set.union(*ok.values()) - everywhere
    assert (ws.dataset_dir(2, "d1") / INSPECT_NAME).is_file()
    near, located, blobs = 0, 0, 0
    for row in rows:
        truth = sim.read_truth(ws.capture_dir(2) / "d1" / row["file"])
        centres = np.array([d["centre_mm"] for d in truth["defects"]]).reshape(-1, 3)
        for b in row["defects"]:
            blobs += 1
            if b["centre_mm"] is None:  # off the part's surface (the calibration pose and the mesh are known here)
                continue
            located += 1
            near += bool(len(centres)) and float(np.linalg.norm(centres - b["centre_mm"], axis=1).min()) < 1.5
    assert blobs > 0 and located >= 0.9 * blobs and near >= 0.8 * blobs, (near, located, blobs)


def test_evaluate_counts_the_defects_the_truth_puts_in_the_outputs(cad, trained):
    ws = cad
    r = _cli("inspect", "evaluate", "--part", "2", "d1", "-w", str(ws.root), "--json")
    assert r.exit_code in (0, 1), r.output
    j = json.loads(r.stdout.strip().splitlines()[-1])
    landed, _ = defects_in_outputs(ws, 2, "d1")
    # the same defects, counted two ways: through the output warp here, through the mask in calibration px there
    assert landed > 0 and abs(j["defects_visible"] - landed) <= 1, (j, landed)
    assert sum(v["visible"] for v in j["by_kind"].values()) == j["defects_visible"]
    assert 0 < j["defective_images"] <= j["images"]
    assert j["detection_rate"] >= 0.8 and j["false_alarms_per_image"] <= 0.5  # plumbing, not quality: see the docstring
    # on good parts' outputs (the training run itself) nothing is defective: image AUROC undefined, pixel AUROC too
    r = _cli("inspect", "evaluate", "--part", "2", "g1", "-w", str(ws.root), "--json")
    j = json.loads(r.stdout.strip().splitlines()[-1])
    assert j["defective_images"] == 0 and j["image_auroc"] is None and j["false_alarms"] == 0


def test_mvtec_export_trains_on_the_good_parts_one_category_per_region(cad, tmp_path):
    ws = cad
    out = tmp_path / "mvtec"
    res = export_mvtec(ws, out, progress=lambda d, t, w: None)
    rows = list(csv.DictReader(open(out / "index.csv")))
    assert {r["run"] for r in rows if r["split"] == "train"} == set(GOOD)
    assert {r["run"] for r in rows if r["split"] == "test"} == {"d1"}
    assert res.skipped.get("defect_in_train_run", 0) == 0
    assert all(r["label"] == "good" and not r["mask"] for r in rows if r["split"] == "train")
    for r in rows:
        cat = f"part_2_region_{int(r['region']):02d}"
        assert r["category"] == cat and r["image"].startswith(f"{cat}/{r['split']}/{r['label']}/")
        if r["label"] != "good":
            assert r["mask"] == f"{cat}/ground_truth/{r['label']}/{r['image'][-7:-4]}_mask.png"
    # the labels are the truth's: an output is defective exactly when evaluate finds truth px in it
    defective = {(r["region"]) for r in rows if r["split"] == "test" and r["label"] != "good"}
    assert defective
    if importlib.util.find_spec("anomalib") is not None:  # optional: the tree as anomalib's MVTecAD datamodule reads it
        # in a process of its own, as a trainer would run: torch's triton crashes when imported beside the renderer
        cat = next(iter(rows))["category"]
        code = ("import sys, json\nfrom anomalib import data\n"
                "dm = (getattr(data, 'MVTecAD', None) or data.MVTec)(root=sys.argv[1], category=sys.argv[2])\n"
                "dm.setup()\nprint(json.dumps([len(dm.train_data), len(dm.test_data)]))")
        got = subprocess.run([sys.executable, "-c", code, str(out), cat], capture_output=True, text=True, timeout=600)
        assert got.returncode == 0, got.stderr[-2000:]
        n_train, n_test = json.loads(got.stdout.strip().splitlines()[-1])
        assert n_train == sum(1 for r in rows if r["split"] == "train" and r["category"] == cat)
        assert n_test == sum(1 for r in rows if r["split"] == "test" and r["category"] == cat)


def test_folder_and_anomalib_exports_take_labels_from_the_truth(cad, tmp_path):
    ws = cad
    res = export_dataset(ws.dataset, tmp_path / "f", format="folder", runs=["g1", "d1"])
    labels = {(r["run"], r["region"]): r["label"] for r in res.rows}
    assert all(labels[("g1", k)] == "good" for (run, k) in labels if run == "g1")
    mv = export_mvtec(ws, tmp_path / "m", runs=["g1", "d1"])
    want = {r["region"]: r["label"] for r in mv.rows if r["run"] == "d1"}
    assert {k: v for (run, k), v in labels.items() if run == "d1"} == want
    res = export_dataset(ws.dataset, tmp_path / "a", format="anomalib", runs=["g1", "d1"], test_runs=["d1"])
    abnormal = [r for r in res.rows if r["image"].startswith("abnormal/")]
    assert abnormal and all(r["mask"] and (tmp_path / "a" / r["mask"]).is_file() for r in abnormal)
    assert (tmp_path / "a" / "folder_datamodule.yaml").is_file() and not res.warnings


def test_the_workbench_marks_a_scored_runs_blobs_on_the_part(cad, scored, tmp_path):
    """The real path to the workbench's defect marks: train, score the defect run, open the page, pick the run:
    one mark per blob whose centre_mm inspect.csv gives, at that centre (the part's mesh frame, mm)."""
    import shutil
    from pathlib import Path

    pytest.importorskip("fastapi")
    sync_api = pytest.importorskip("playwright.sync_api")
    exe = "/usr/bin/chromium" if Path("/usr/bin/chromium").exists() else shutil.which("chromium")
    if exe is None:
        pytest.skip("chromium not installed")
    from imgpipe.dataset.scores import read_inspect_csv
    from imgpipe.ui.server import background_server

    ws = cad
    rows = read_inspect_csv(ws.dataset_dir(2, "d1") / INSPECT_NAME)
    located = [b["centre_mm"] for row in rows for b in row["defects"] if b["centre_mm"] is not None]
    assert located
    errors: list = []
    with background_server(ws) as url, sync_api.sync_playwright() as p:
        ctx = p.chromium.launch_persistent_context(str(tmp_path / "profile"), executable_path=exe, headless=True,
                                                   args=["--headless", "--no-sandbox", "--disable-gpu", "--no-first-run"],
                                                   viewport={"width": 1280, "height": 800})
        try:
            pg = ctx.new_page()
            pg.on("pageerror", lambda e: errors.append(str(e)))
            pg.goto(f"{url}/?part=2")
            pg.wait_for_function("window.wb && window.wb.ready && wb.faces > 0", timeout=60000)
            pg.locator("#runs li", has_text="d1").locator("button.defects").click()
            pg.wait_for_function("wb.defects !== null && wb.defects !== undefined", timeout=30000)
            marks = pg.evaluate("wb.defectGroup.children.map((m) => [m.position.x, m.position.y, m.position.z])")
        finally:
            ctx.close()
    assert errors == []
    assert len(marks) == len(located)
    assert np.allclose(marks, located, atol=1e-3)
