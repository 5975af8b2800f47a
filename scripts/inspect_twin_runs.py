"""Make the detector benchmark's workspace: the CAD demo cell (part 2, the demo vane) with good and defective parts.

Run from the repository root (a few minutes per run at full size; 1/4 size by default)::

    .venv/bin/python scripts/inspect_twin_runs.py OUT [--good 20] [--test 20] [--size 1560x1040]
        [--defects 24] [--repeatability 1.0] [--seed 0] [--aspect stretch|pad]

Good runs ``g01..`` are captured with ``[sim_camera] defects = 0``, test runs ``d01..`` with
``defects = N``; every run is processed live. Then::

    IMGPIPE_BENCH_INSPECT_WS=OUT .venv/bin/pytest benchmarks/bench_inspect.py -k quality --benchmark-only

Each run is a new physical part only on a twin that varies the part per run (issue 30); on an
older twin the good runs are near-identical and any detector looks perfect.
"""

from __future__ import annotations

import argparse
import re
import time
from pathlib import Path


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("out", type=Path)
    ap.add_argument("--good", type=int, default=20)
    ap.add_argument("--test", type=int, default=20)
    ap.add_argument("--size", default="1560x1040", help="sim image size, px (the Canon's is 6240x4160)")
    ap.add_argument("--defects", type=int, default=24, help="seeded defects per defective part")
    ap.add_argument("--repeatability", type=float, default=1.0, help="times the sim robot's repeatability")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--aspect", choices=("stretch", "pad"), default="stretch")
    ap.add_argument("--area-per-sample", type=float, default=100.0, help="planner's mm^2 per sample")
    a = ap.parse_args()

    from imgpipe import demo
    from imgpipe.workspace import Workspace

    size = tuple(int(v) for v in a.size.lower().split("x"))
    ws = Workspace(a.out)
    demo.write_cad_workspace(ws.root, size=size, defects=0, seed=a.seed, repeatability_scale=a.repeatability)
    if a.aspect != "stretch":
        toml = ws.part_toml(demo.CAD_PART)
        text = toml.read_text()
        if "[processing]" not in text:
            toml.write_text(text.rstrip("\n") + f'\n\n[processing]\naspect = "{a.aspect}"\n')

    def set_defects(n: int) -> None:
        text = ws.cell_toml.read_text()
        ws.cell_toml.write_text(re.sub(r"(?m)^defects = \d+$", f"defects = {n}", text))

    for kind, n, defects in (("g", a.good, 0), ("d", a.test, a.defects)):
        set_defects(defects)
        for i in range(1, n + 1):
            run = f"{kind}{i:02d}"
            if ws.dataset_dir(demo.CAD_PART, run).is_dir():
                continue
            t = time.perf_counter()
            r = demo.run_cad_demo(ws, size=size, area_per_sample_mm2=a.area_per_sample, seed=a.seed, run=run, yes=True)
            print(f"{run}: {r.counts} defects in ok outputs {r.defects_ok}/{r.defects_seen} "
                  f"({time.perf_counter() - t:.0f} s)", flush=True)


if __name__ == "__main__":  # the processing pool's forkserver imports this file again
    main()
