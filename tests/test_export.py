"""Export layouts for the classifier team: ImageFolder tree and anomalib Folder datamodule."""

from __future__ import annotations

import csv
import hashlib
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
