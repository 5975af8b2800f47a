"""The CAD cell end to end on the twin (reduced size), and the MVTec export of its runs, against the truth."""

import csv
import json

import cv2
import numpy as np
import pytest

from imgpipe import sim
from imgpipe.config import load_workspace_part
from imgpipe.core.masks import rasterize
from imgpipe.core.output import output_geometry, render_output
from imgpipe.dataset.mvtec import export_mvtec
from imgpipe.dataset.records import Status, read_dataset_manifest
from imgpipe.workspace import DATASET_MANIFEST_NAME, Workspace

pytest.importorskip("moderngl")
pytest.importorskip("trimesh")
try:  # like the browser test without Chromium: skip, saying what to install (scripts/setup.sh does, as root)
    sim.renderer_info()
except sim.RendererUnavailable as _e:
    pytest.skip(str(_e), allow_module_level=True)

from imgpipe import demo  # noqa: E402  (needs the twin's extras, checked above)

SIZE = (624, 416)


@pytest.fixture(scope="module")
def cad(tmp_path_factory):
    ws = Workspace(tmp_path_factory.mktemp("cad"))
    # 4 defects: the 18 views of this small vane overlap so much that 6 touched every ok output of r1,
    # and the export's train/good side went unexercised; with 4 both runs have good and defective outputs.
    demo.write_cad_workspace(ws.root, size=SIZE, defects=4, vane=sim.VaneParams(n_chord=64, n_span=32))
    # Across parts: the default individual_share (each run's part and the calibration part their own grain).
    r1 = demo.run_cad_demo(ws, size=SIZE, area_per_sample_mm2=200.0, run="r1", yes=True)
    r2 = demo.run_cad_demo(ws, size=SIZE, area_per_sample_mm2=200.0, run="r2", yes=True)
    return ws, r1, r2


def _defects_by_label_masks(ws, run):
    """Defects (ids) with at least one pixel in an ok output: each shot's label mask re-rendered
    from its truth and taken through the output warp of its manifest matrix (homography only)."""
    part = load_workspace_part(ws, demo.CAD_PART)
    surf = sim.surface_mesh(sim.make_vane(sim.VaneParams(n_chord=64, n_span=32)))
    landed = set()
    for rec in read_dataset_manifest(ws.dataset_dir(2, run)):
        if rec.status != Status.OK:
            continue
        truth = sim.read_truth(ws.capture_dir(2) / run / rec.file)
        g = sim.render_geometry(surf, truth["K"], truth["T_camera_part"], SIZE, defects=sim.truth_defects(truth))
        reg = part.region(rec.region)
        img = cv2.imread(str(reg.mask.path), cv2.IMREAD_GRAYSCALE) if reg.mask.kind == "image" else None
        geom = output_geometry(rasterize(reg.mask, SIZE, image=img))
        H = rec.matrix
        for d in np.unique(g.labels[g.labels > 0]):
            out = render_output((g.labels == d).astype(np.uint8) * 255, H, geom)
            if (out >= 128).any():
                landed.add(int(d))
    return landed


def test_the_cad_demo_runs_and_measures_itself_against_the_truth(cad):
    ws, r1, _ = cad
    assert r1.views >= 6 and r1.coverage > 0.8
    assert r1.counts.get("ok", 0) >= r1.views // 2, r1.counts
    ok_regions = {r.region for r in r1.processed.records if r.status == Status.OK}
    assert ok_regions <= set(r1.true_error_px)  # every ok simulated shot carries its true error
    p95 = [r1.true_error_px[k][1] for k in ok_regions]
    assert np.median(p95) < 0.5, r1.true_error_px
    # The defects-in-ok count is what the truth says.
    landed = _defects_by_label_masks(ws, "r1")
    assert r1.defects_ok == len(landed) and r1.defects_ok > 0
    assert r1.defects_seen >= r1.defects_ok


def test_mvtec_export_splits_by_run_with_masks_on_the_defects(cad, tmp_path):
    ws, _, _ = cad
    out = tmp_path / "mvtec"
    res = export_mvtec(ws, out)
    rows = list(csv.DictReader(open(out / "index.csv")))
    # Which outputs show a defect depends on where the seeded defects fall (4 here: see the fixture);
    # every ok output of r1 is either train/good or counted as left out (checked below).
    assert rows and "test" in {r["split"] for r in rows} <= {"train", "test"}
    train_runs = {r["run"] for r in rows if r["split"] == "train"}
    test_runs = {r["run"] for r in rows if r["split"] == "test"}
    assert train_runs <= {"r1"} and test_runs == {"r2"}  # no run on both sides
    assert all(r["label"] == "good" for r in rows if r["split"] == "train")
    # one MVTec category per region
    assert all(r["category"] == f"part_2_region_{int(r['region']):02d}" and r["image"].startswith(r["category"] + "/")
               for r in rows)
    assert any((out / r["category"] / "train" / "good").is_dir() for r in rows)
    defective = [r for r in rows if r["label"] != "good"]
    assert defective and all(r["split"] == "test" for r in defective)
    truth_landed = _defects_by_label_masks(ws, "r2")
    assert len(truth_landed) > 0
    for r in defective:
        img = cv2.imread(str(out / r["image"]))
        m = cv2.imread(str(out / r["mask"]), cv2.IMREAD_GRAYSCALE)
        cat = r["category"]
        assert r["image"].startswith(f"{cat}/test/{r['label']}/") and r["mask"] == f"{cat}/ground_truth/{r['label']}/{r['image'][-7:-4]}_mask.png"
        assert m.shape == img.shape[:2] and 0 < (m > 0).mean() < 0.05  # ~11x11 px defects on 500x500
    # One image per region of the test run; the train run's defective outputs were left out, not leaked.
    assert len({r["region"] for r in rows if r["split"] == "test"}) == len([r for r in rows if r["split"] == "test"])
    assert res.skipped.get("defect_in_train_run", 0) + len([r for r in rows if r["split"] == "train"]) == \
        sum(1 for r in read_dataset_manifest(ws.dataset_dir(2, "r1")) if r.status == Status.OK)
