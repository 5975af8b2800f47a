"""Export layouts for the classifier team: ImageFolder tree and anomalib Folder datamodule."""

from __future__ import annotations

import csv
import hashlib
import importlib.util
import subprocess
import sys
import json
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from imgpipe.cli import app
from imgpipe.config import ConfigError
from imgpipe.dataset.export import INDEX, INDEX_COLUMNS, export_dataset, load_labels
from imgpipe.imageio import write_png

# (part, run, region, status); outputs exist for ok and flagged shots
SHOTS = [
    (1, "r1", 1, "ok"), (1, "r1", 2, "ok"), (1, "r1", 3, "flagged"), (1, "r1", 4, "quarantined"),
    (1, "r2", 1, "ok"), (1, "r2", 2, "ok"), (1, "r2", 3, "ok"),
    (2, "a", 1, "ok"), (2, "a", 2, "flagged"),
]


def _sha(part: int, run: str, region: int) -> str:
    return hashlib.sha256(f"shot {part} {run} {region}".encode()).hexdigest()


def make_dataset(root: Path) -> Path:
    """A workspace with dataset/part_<N>/<run>/manifest.csv and outputs; returns the workspace root."""
    rng = np.random.default_rng(0)
    for part, run, region, status in SHOTS:
        d = root / "dataset" / f"part_{part}" / run
        d.mkdir(parents=True, exist_ok=True)
        out = ""
        if status != "quarantined":
            out = f"region_{region:02d}.png"
            write_png(d / out, rng.integers(0, 255, (16, 16, 3), dtype=np.uint8), fsync=False)
        m = d / "manifest.csv"
        new = not m.exists()
        with open(m, "a", newline="") as f:
            w = csv.writer(f)
            if new:
                w.writerow(["file", "sha256", "region", "status", "reason", "output"])
            w.writerow([f"region_{region:02d}.jpg", _sha(part, run, region), region, status, "" if status == "ok" else "x", out])
    return root


def _index(out: Path) -> list[dict]:
    with open(out / INDEX, newline="") as f:
        r = csv.DictReader(f)
        assert tuple(r.fieldnames) == INDEX_COLUMNS
        return list(r)


def _labels(path: Path) -> Path:
    path.write_text(
        "part,run,region,sha256,label\n"
        f",,,{_sha(1, 'r1', 1)},scratch\n"   # by the source shot's hash
        "1,r2,1,,dent\n"                       # one run's region
        "1,,2,,good\n"                         # region 2 of part 1 in every run
        "1,r1,2,,pit\n"                        # ... but this run's region 2 is more specific
    )
    return path


def test_folder_layout_with_labels(tmp_path):
    ws = make_dataset(tmp_path / "ws")
    out = tmp_path / "export"
    res = export_dataset(ws / "dataset", out, format="folder", labels=load_labels(_labels(tmp_path / "labels.csv")))
    rows = _index(out)
    ok = [(p, r, k) for p, r, k, s in SHOTS if s == "ok"]
    assert sorted((int(x["part"]), x["run"], int(x["region"])) for x in rows) == sorted(ok)
    expect = {(1, "r1", 1): "scratch", (1, "r1", 2): "pit", (1, "r2", 1): "dent", (1, "r2", 2): "good"}
    for x in rows:
        key = (int(x["part"]), x["run"], int(x["region"]))
        label = expect.get(key, "")
        assert x["label"] == label
        # ImageFolder's root is images/: the unlabelled shots are outside it, not a class of their own
        assert x["image"].rsplit("/", 1)[0] == (f"images/{label}" if label else "unlabelled")
        assert x["sha256"] == _sha(*key)
        src = ws / "dataset" / f"part_{key[0]}" / key[1] / f"region_{key[2]:02d}.png"
        assert (out / x["image"]).read_bytes() == src.read_bytes()
    assert res.counts == {"scratch": 1, "pit": 1, "dent": 1, "good": 1, "unlabelled": 2}
    assert res.skipped == {"flagged": 2, "quarantined": 1}
    assert res.errors == []
    # every file in the tree is listed in the index, and nothing else
    files = {p.relative_to(out).as_posix() for p in out.rglob("*.png")}
    assert files == {x["image"] for x in rows}


def test_anomalib_layout(tmp_path):
    ws = make_dataset(tmp_path / "ws")
    out = tmp_path / "anomalib"
    export_dataset(ws / "dataset", out, format="anomalib", labels=load_labels(_labels(tmp_path / "labels.csv")))
    rows = _index(out)
    dirs = {x["image"].rsplit("/", 1)[0] for x in rows}
    assert dirs == {"normal", "abnormal/scratch", "abnormal/pit", "abnormal/dent", "unlabelled"}
    assert [x["label"] for x in rows if x["image"].startswith("normal/")] == ["good"]
    yml = (out / "folder_datamodule.yaml").read_text()
    assert "class_path: anomalib.data.Folder" in yml
    args = _yaml_args(yml)
    assert args["root"] == "."  # relative: the export can move to the training machine
    assert sorted(args["abnormal_dir"]) == ["abnormal/dent", "abnormal/pit", "abnormal/scratch"]
    assert args["normal_dir"] == "normal" and "mask_dir" not in args and "normal_test_dir" not in args
    for d in args["abnormal_dir"] + [args["normal_dir"]]:
        assert any((out / d).iterdir())
    _anomalib_loads(out)


def _anomalib_loads(out: Path, yaml_name: str = "folder_datamodule.yaml") -> None:
    """Where anomalib is installed (an optional extra, never required), its Folder datamodule reads the tree as
    written: every normal and abnormal image becomes one sample, abnormal ones labelled 1, each mask paired.
    In a process of its own, as a trainer would run (torch's triton crashes when imported beside the renderer)."""
    if importlib.util.find_spec("anomalib") is None:
        return
    args = _yaml_args((out / yaml_name).read_text())
    root = out / args["root"]
    code = ("import sys, json\nfrom anomalib.data import Folder\n"
            "args = json.loads(sys.argv[1])\ndm = Folder(**args)\ndm.setup()\n"
            "ds = [d for d in (dm.train_data, dm.test_data, getattr(dm, 'val_data', None)) if d is not None]\n"
            "print(json.dumps([s for d in ds for s in d.samples[['image_path', 'label_index', 'mask_path']]"
            ".astype(str).to_dict('records')]))")
    got = subprocess.run([sys.executable, "-c", code, json.dumps({**args, "root": str(root)})],
                         capture_output=True, text=True, timeout=600)
    assert got.returncode == 0, got.stderr[-2000:]
    samples = json.loads(got.stdout.strip().splitlines()[-1])
    abnormal = args.get("abnormal_dir", [])
    dirs = [args["normal_dir"], *([abnormal] if isinstance(abnormal, str) else abnormal)]
    if args.get("test_split_mode") != "none":
        dirs += [args["normal_test_dir"]] if "normal_test_dir" in args else []
    want = {str(p) for d in dirs for p in (root / d).iterdir()}
    assert {s["image_path"] for s in samples} == want and len(samples) == len(want)
    for s in samples:
        assert int(s["label_index"]) == (0 if Path(s["image_path"]).parent.parent != root / "abnormal" else 1)
        if int(s["label_index"]) == 1 and "mask_dir" in args:
            assert Path(s["mask_path"]).stem == Path(s["image_path"]).stem

def _yaml_args(text: str) -> dict:
    """init_args of the datamodule YAML (scalars and lists of JSON strings, as the export writes them)."""
    args, key = {}, None
    body = text.split("init_args:\n", 1)[1]
    for line in body.splitlines():
        if line.strip().startswith("#") or not line.strip():
            continue
        if line.startswith("    - "):
            args[key].append(json.loads(line[6:]))
        else:
            key, _, v = line.strip().partition(":")
            args[key] = json.loads(v) if v.strip() else []
    return args


def test_reexport_replaces_and_refuses_foreign_folder(tmp_path):
    ws = make_dataset(tmp_path / "ws")
    out = tmp_path / "export"
    export_dataset(ws / "dataset", out, format="anomalib", labels=load_labels(_labels(tmp_path / "labels.csv")))
    export_dataset(ws / "dataset", out, format="folder", parts=[2])
    rows = _index(out)
    assert [(x["part"], x["run"], x["region"]) for x in rows] == [("2", "a", "1")]
    assert {p.relative_to(out).as_posix() for p in out.rglob("*") if p.is_file()} == {INDEX, rows[0]["image"]}
    foreign = tmp_path / "foreign"
    foreign.mkdir()
    (foreign / "thesis.txt").write_text("keep me")
    with pytest.raises(ConfigError, match="not empty"):
        export_dataset(ws / "dataset", foreign)
    assert (foreign / "thesis.txt").read_text() == "keep me"


def test_filters_and_missing_outputs(tmp_path):
    ws = make_dataset(tmp_path / "ws")
    (ws / "dataset" / "part_1" / "r2" / "region_03.png").unlink()
    res = export_dataset(ws / "dataset", tmp_path / "out", runs=["r2"])
    assert [(x["run"], x["region"]) for x in res.rows] == [("r2", "1"), ("r2", "2")]
    assert len(res.errors) == 1 and "region 3" in res.errors[0] and "manifest.csv" in res.errors[0]
    with pytest.raises(ConfigError, match="no processed runs"):
        export_dataset(ws / "dataset", tmp_path / "out2", parts=[9])


@pytest.mark.parametrize(
    "text, match",
    [
        ("part,region\n1,2\n", "header"),
        ("part,region,label\n1,x,scratch\n", "line 2"),
        ("part,region,label\n1,2,../etc\n", "line 2"),
        ("part,region,label\n1,2,unlabelled\n", "not a usable folder name"),
    ],
)
def test_bad_labels_csv(tmp_path, text, match):
    p = tmp_path / "labels.csv"
    p.write_text(text)
    with pytest.raises(ConfigError, match=match) as e:
        load_labels(p)
    assert str(p) in str(e.value)


def test_export_cli(tmp_path):
    ws = make_dataset(tmp_path / "ws")
    out = tmp_path / "cli_out"
    labels = _labels(tmp_path / "labels.csv")
    r = CliRunner().invoke(app, ["export", "--format", "anomalib", str(out), "--labels", str(labels), "-w", str(ws), "--json"])
    assert r.exit_code == 0, r.output
    summary = json.loads(r.stdout.strip().splitlines()[-1])
    assert summary["images"] == len(_index(out)) == sum(1 for *_, s in SHOTS if s == "ok")
    assert CliRunner().invoke(app, ["export", "--format", "coco", str(out), "-w", str(ws)]).exit_code == 2
    assert CliRunner().invoke(app, ["export", str(out), "-w", str(tmp_path / "nowhere")]).exit_code == 2


def test_folder_layout_keeps_unlabelled_out_of_the_imagefolder_root(tmp_path):
    """torchvision's ImageFolder makes a class of every folder under its root: unlabelled/ must not be one."""
    ws = make_dataset(tmp_path / "ws")
    out = tmp_path / "export"
    export_dataset(ws / "dataset", out, format="folder", labels=load_labels(_labels(tmp_path / "labels.csv")))
    classes = sorted(d.name for d in (out / "images").iterdir() if d.is_dir())
    assert classes == ["dent", "good", "pit", "scratch"]
    assert (out / "unlabelled").is_dir() and len(list((out / "unlabelled").iterdir())) == 2


def test_anomalib_without_normal_shots_writes_no_datamodule_naming_missing_folders(tmp_path):
    ws = make_dataset(tmp_path / "ws")
    out = tmp_path / "nolabels"
    res = export_dataset(ws / "dataset", out, format="anomalib")
    assert not (out / "folder_datamodule.yaml").exists() and not (out / "normal").exists()
    assert len(res.warnings) == 1 and "--labels" in res.warnings[0]
    only_defects = tmp_path / "defects.csv"
    only_defects.write_text(f"sha256,label\n{_sha(1, 'r1', 1)},scratch\n")
    res = export_dataset(ws / "dataset", tmp_path / "defects", format="anomalib", labels=load_labels(only_defects))
    assert not (tmp_path / "defects" / "folder_datamodule.yaml").exists()
    assert any("no shot labelled 'good'" in w for w in res.warnings)


def test_anomalib_mask_dir_from_the_labels_masks(tmp_path):
    ws = make_dataset(tmp_path / "ws")
    for name in ("m1.png", "m2.png"):
        m = np.zeros((16, 16), np.uint8)
        m[4:8, 4:8] = 255
        write_png(tmp_path / name, m, fsync=False)
    labels = tmp_path / "labels.csv"
    labels.write_text(
        "part,run,region,sha256,label,mask\n"
        f",,,{_sha(1, 'r1', 1)},scratch,m1.png\n"
        f",,,{_sha(1, 'r2', 1)},dent,m2.png\n"
        "1,,2,,good,\n"
    )
    out = tmp_path / "anomalib"
    res = export_dataset(ws / "dataset", out, format="anomalib", labels=load_labels(labels))
    assert res.errors == [] and res.warnings == []
    args = _yaml_args((out / "folder_datamodule.yaml").read_text())
    assert sorted(args["mask_dir"]) == ["mask/dent", "mask/scratch"]
    _anomalib_loads(out)
    rows = {x["image"]: x for x in _index(out)}
    for img, x in rows.items():
        if img.startswith("abnormal/"):
            # anomalib pairs a mask with its image by file name
            assert Path(x["mask"]).stem == Path(img).stem and (out / x["mask"]).read_bytes() == (tmp_path / ("m1.png" if "scratch" in img else "m2.png")).read_bytes()
        else:
            assert x["mask"] == ""
    # a defect without a mask: mask_dir is left out rather than mispaired
    labels.write_text(labels.read_text().replace("dent,m2.png", "dent,"))
    res = export_dataset(ws / "dataset", out, format="anomalib", labels=load_labels(labels))
    assert "mask_dir" not in _yaml_args((out / "folder_datamodule.yaml").read_text())
    assert any("mask_dir left out" in w for w in res.warnings)
    bad = tmp_path / "bad.csv"
    bad.write_text(f"sha256,label,mask\n{_sha(1, 'r1', 1)},scratch,nowhere.png\n")
    with pytest.raises(ConfigError, match="line 2: mask 'nowhere.png' not found"):
        load_labels(bad)


def test_per_region_classes(tmp_path):
    ws = make_dataset(tmp_path / "ws")
    res = export_dataset(ws / "dataset", tmp_path / "f", format="folder", classes="region")
    ok = [(p, r, k) for p, r, k, s in SHOTS if s == "ok"]
    assert res.counts == {"region_01": 3, "region_02": 2, "region_03": 1}
    for x in res.rows:
        assert x["image"].startswith(f"images/region_{int(x['region']):02d}/")
    assert len(res.rows) == len(ok)
    # anomalib: one datamodule per region, each with its own normal folder
    labels = tmp_path / "labels.csv"
    labels.write_text("part,region,label\n1,1,good\n1,2,good\n2,1,good\n1,3,pit\n")
    out = tmp_path / "a"
    export_dataset(ws / "dataset", out, format="anomalib", classes="region", labels=load_labels(labels))
    ymls = sorted(p.name for p in out.glob("folder_datamodule*.yaml"))
    assert ymls == ["folder_datamodule_region_01.yaml", "folder_datamodule_region_02.yaml"]  # region 3 has no normal shot
    a1 = _yaml_args((out / ymls[0]).read_text())
    assert a1["root"] == "region_01" and a1["normal_dir"] == "normal"
    assert len(list((out / "region_01" / "normal").iterdir())) == 3
    _anomalib_loads(out, ymls[0])
    assert (out / "region_03" / "abnormal" / "pit").is_dir()


def test_train_test_split_by_run_never_splits_a_run(tmp_path):
    ws = make_dataset(tmp_path / "ws")
    out = tmp_path / "split"
    res = export_dataset(ws / "dataset", out, format="folder", labels=load_labels(_labels(tmp_path / "labels.csv")), test_runs=["r2"])
    sides = {}
    for x in _index(out):
        sides.setdefault((x["part"], x["run"]), set()).add(x["split"])
        if x["label"]:
            assert x["image"].startswith(f"{x['split']}/{x['label']}/")
    assert sides == {("1", "r1"): {"train"}, ("1", "r2"): {"test"}, ("2", "a"): {"train"}}
    assert res.split == {(1, "r1"): "train", (1, "r2"): "test", (2, "a"): "train"}
    # by fraction: whole runs, the last by name (the newest capture runs) to test, at least one left to train
    res = export_dataset(ws / "dataset", out, test_fraction=0.5)
    assert sorted(k for k, v in res.split.items() if v == "test") == [(1, "r1"), (1, "r2")]
    res = export_dataset(ws / "dataset", out, test_fraction=0.99)
    assert list(res.split.values()).count("train") == 1
    with pytest.raises(ConfigError, match="--test-run 'r9'"):
        export_dataset(ws / "dataset", out, test_runs=["r9"])
    with pytest.raises(ConfigError, match="at least one for training"):
        export_dataset(ws / "dataset", out, test_runs=["r1", "r2", "a"])
    # anomalib: the test runs' normal shots are normal_test_dir, and defects of training runs stay out of the datamodule
    out = tmp_path / "asplit"
    labels = tmp_path / "split_labels.csv"
    labels.write_text("part,run,region,label\n1,,1,good\n1,,2,good\n1,r1,2,pit\n1,r2,3,dent\n2,,1,good\n")
    export_dataset(ws / "dataset", out, format="anomalib", labels=load_labels(labels), test_runs=["r2"])
    args = _yaml_args((out / "folder_datamodule.yaml").read_text())
    assert args["normal_dir"] == "normal" and args["normal_test_dir"] == "normal_test" and args["abnormal_dir"] == "abnormal/dent"
    _anomalib_loads(out)
    rows = _index(out)
    assert {x["run"] for x in rows if x["image"].startswith(("normal/", "train_abnormal/"))} == {"r1", "a"}
    assert [x["run"] for x in rows if x["image"].startswith("train_abnormal/pit/")] == ["r1"]
    assert {x["run"] for x in rows if x["image"].startswith(("normal_test/", "abnormal/"))} == {"r2"}
