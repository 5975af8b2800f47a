"""Damaged and oversized shots reach `imgpipe process` and are quarantined there, the batch going on."""

from __future__ import annotations

import shutil
import struct

import numpy as np
import pytest

from imgpipe.dataset.records import Status
from imgpipe.dataset.process import process_run
from imgpipe.workspace import Workspace


@pytest.fixture()
def ws(tmp_path, warm_fixture_workspace):
    root = tmp_path / "ws"
    shutil.copytree(warm_fixture_workspace, root)
    return Workspace(root)


def test_cut_closed_garbage_and_bomb_shots_are_quarantined(ws):
    src = ws.capture_dir(1) / "fixture"
    d = ws.capture_dir(1) / "damaged"
    d.mkdir()
    good = (src / "region_01.jpg").read_bytes()
    (d / "region_01.jpg").write_bytes(good)
    cut = (src / "region_02.jpg").read_bytes()
    (d / "region_02.jpg").write_bytes(cut[: len(cut) * 9 // 10] + b"\xff\xd9")  # cut at 90 %, closed
    g = bytearray((src / "region_03.jpg").read_bytes())
    m = len(g) // 2
    g[m : m + 2000] = np.random.default_rng(5).integers(0, 255, 2000, dtype=np.uint8).tobytes()  # no 0xFF
    (d / "region_03.jpg").write_bytes(bytes(g))
    b = (src / "region_04.jpg").read_bytes()
    i = b.index(b"\xff\xc0")
    (d / "region_04.jpg").write_bytes(b[: i + 5] + struct.pack(">HH", 60000, 60000) + b[i + 9 :])  # bomb
    res = process_run(d, workspace=ws, workers=1, report=False)
    recs = {r.file: r for r in res.records}
    assert recs["region_01.jpg"].status == Status.OK
    expect = {"region_02.jpg": "ends early", "region_03.jpg": "corrupt JPEG", "region_04.jpg": "Mpx limit"}
    for name, word in expect.items():
        r = recs[name]
        assert r.status == Status.QUARANTINED, (name, r)
        assert word in r.reason and name in r.reason and "\n" not in r.reason, (name, r.reason)
    assert sorted(p.name for p in res.out_dir.glob("region_*.png")) == ["region_01.png"]
