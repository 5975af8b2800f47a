"""`imgpipe plan`: JSON output, part.toml regions for replay, refusals and bad input."""

import json
import re
from pathlib import Path

import numpy as np
from typer.testing import CliRunner

from imgpipe.cli import app
from imgpipe.config import load_part

runner = CliRunner()


def test_json_is_written_and_deterministic(disc_stl, tmp_path):
    a, b = tmp_path / "a.json", tmp_path / "b.json"
    r1 = runner.invoke(app, ["plan", str(disc_stl), "--json-out", str(a), "--seed", "2", "-w", str(tmp_path)])
    r2 = runner.invoke(app, ["plan", str(disc_stl), "--json-out", str(b), "--seed", "2", "-w", str(tmp_path)])
    assert r1.exit_code == 0, r1.output
    assert r2.exit_code == 0, r2.output
    assert a.read_bytes() == b.read_bytes()
    d = json.loads(a.read_text())
    assert d["views"] == len(d["waypoints"]) and d["coverage"] >= 0.99
    assert d["method"] == "cover" and d["seed"] == 2
    # The verified figure is printed with its standard error on the fresh samples it counted.
    m = re.search(r"verified\s+([\d.]+)%\s+±\s+([\d.]+)\s+on\s+(\d+)\s+fresh", r1.output)
    assert m, r1.output
    v, n = d["verified_coverage"], d["verified_samples"]
    assert n >= 20_000 and int(m.group(3)) == n and float(m.group(1)) == round(100 * v, 2)
    assert float(m.group(2)) == round(100 * (v * (1 - v) / n) ** 0.5, 2)


def test_thesis_method_and_camera_option(disc_stl, tmp_path):
    out = tmp_path / "t.json"
    r = runner.invoke(app, ["plan", str(disc_stl), "--method", "thesis", "--camera", "focus=400,usable=0.8", "--json-out", str(out), "-w", str(tmp_path)])
    assert r.exit_code in (0, 1), r.output
    d = json.loads(out.read_text())
    assert d["method"] == "thesis" and d["camera"]["focus_mm"] == 400.0
    assert all(w["standoff"] == 400.0 for w in d["waypoints"])
    bad = runner.invoke(app, ["plan", str(disc_stl), "--camera", "zoom=3", "-w", str(tmp_path)])
    assert bad.exit_code == 2 and "unknown key" in bad.output


def test_part_toml_regions_written_loadable_and_protected(disc_stl, tmp_path):
    part_dir = tmp_path / "calibration" / "part_3"
    part_dir.mkdir(parents=True)
    toml = part_dir / "part.toml"
    toml.write_text('# my notes\n[part]\nid = 3\nname = "disc"\n\n[camera]\niso = 5000\n')
    args = ["plan", str(disc_stl), "--part", "3", "--part-pose", "400,0,200,0,0,0", "--tool", "0,0,0.15,0,0,0", "-w", str(tmp_path)]
    r = runner.invoke(app, args)
    assert r.exit_code in (0, 1), r.output
    text = toml.read_text()
    assert "# my notes" in text and "iso = 5000" in text
    p = load_part(toml)
    assert len(p.regions) >= 1
    assert p.pose is not None and p.pose.position_mm == (400.0, 0.0, 200.0)
    for k, reg in enumerate(p.regions, start=1):
        assert reg.id == k and reg.calibration.name == f"region_{k:02d}.jpg"
        assert reg.mask.kind == "circle" and reg.mask.circle[:2] == (3119.5, 2079.5)
        assert reg.waypoint is not None and reg.tcp_pose is not None
    # TCP poses are the camera above the part: z in m well above the table.
    z = np.array([reg.tcp_pose[2] for reg in p.regions])
    assert (z > 0).all()
    again = runner.invoke(app, args)
    assert again.exit_code == 2 and "--force" in again.output
    assert toml.read_text() == text
    forced = runner.invoke(app, args + ["--force", "--seed", "1"])
    assert forced.exit_code in (0, 1), forced.output
    assert "# my notes" in toml.read_text()


def test_part_needs_a_pose(disc_stl, tmp_path):
    r = runner.invoke(app, ["plan", str(disc_stl), "--part", "4", "-w", str(tmp_path)])
    assert r.exit_code == 2 and "part pose" in r.output.lower()
    # The TOML table names come through as written (they were escaped twice, printing "\\[part.pose]").
    assert "set [part.pose] in part.toml" in " ".join(r.output.split())


def test_bad_mesh_exits_2_with_one_line(tmp_path):
    empty = tmp_path / "e.stl"
    empty.write_bytes(b"")
    r = runner.invoke(app, ["plan", str(empty), "-w", str(tmp_path)])
    assert r.exit_code == 2 and "e.stl: the file is empty" in r.output
    r = runner.invoke(app, ["plan", str(empty), "--method", "nope", "-w", str(tmp_path)])
    assert r.exit_code == 2 and "'cover', 'thesis'" in r.output
    r = runner.invoke(app, ["plan", str(empty), "--units", "furlong", "-w", str(tmp_path)])
    assert r.exit_code == 2 and "'mm', 'cm', 'm', 'um', 'in'" in r.output


def test_plan_choices_need_no_planner():
    """The CLI builds --method/--units from imgpipe.plan.choices, which loads neither trimesh nor numpy."""
    import subprocess
    import sys

    from imgpipe.plan import METHODS
    from imgpipe.geometry.mesh import UNITS
    from imgpipe.plan.choices import Method, Units

    assert METHODS == tuple(m.value for m in Method) == ("cover", "thesis")
    assert tuple(UNITS) == tuple(u.value for u in Units) and UNITS["in"] == 25.4
    code = "import sys, imgpipe.plan.choices; print(sorted({'trimesh', 'numpy', 'scipy'} & set(sys.modules)))"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip() == "[]"


def test_light_plan_modules_load_no_trimesh():
    """imgpipe.plan only hands names on (lazily): a light submodule does not load the planner through it."""
    import subprocess
    import sys

    code = ("import sys, imgpipe.plan.optics, imgpipe.plan.choices, imgpipe.plan.surface, imgpipe.geometry.camera; "
            "print(sorted({'trimesh', 'imgpipe.plan.planner', 'imgpipe.plan.cover'} & set(sys.modules)))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip() == "[]"
    code = "import sys, imgpipe.plan; imgpipe.plan.plan_mesh; print('imgpipe.plan.planner' in sys.modules, 'plan_mesh' in dir(imgpipe.plan))"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.split() == ["True", "True"]


def test_figure(disc_stl, tmp_path):
    fig = tmp_path / "plan.png"
    r = runner.invoke(app, ["plan", str(disc_stl), "--figure", str(fig), "-w", str(tmp_path)])
    assert r.exit_code == 0, r.output
    import cv2

    img = cv2.imread(str(fig))
    assert img is not None and img.shape[0] > 300 and img.std() > 5


def test_cover_plan_does_not_import_sklearn():
    """scikit-learn (about a second of start-up) is for --method thesis only."""
    import subprocess
    import sys

    code = (f"import sys; sys.path.insert(0, {str(Path(__file__).parents[1])!r}); import shapes; "
            "from imgpipe.plan import plan_mesh; r = plan_mesh(shapes.cube(1e5), area_per_sample_mm2=400.0); "
            "print(r.n_views > 0, 'sklearn' in sys.modules)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.split() == ["True", "False"]


def test_json_prints_the_plan_on_stdout_and_json_out_writes_it(disc_stl, tmp_path):
    # Issue 27 item 12: `plan MESH --json` failed (--json took a path); --json prints on stdout as everywhere.
    f = tmp_path / "p.json"
    r = runner.invoke(app, ["plan", str(disc_stl), "--json", "--json-out", str(f), "-w", str(tmp_path)])
    assert r.exit_code == 0, r.output
    printed = json.loads(r.stdout)  # the one object on stdout; the summary is on stderr
    assert printed == json.loads(f.read_text()) and printed["views"] == len(printed["waypoints"]) >= 1
    assert "views" in r.stderr and "wrote" in r.stderr
    # The old form still writes the file, with a deprecation warning naming the new option.
    old = tmp_path / "old.json"
    r = runner.invoke(app, ["plan", str(disc_stl), "--json", str(old), "-w", str(tmp_path)])
    assert r.exit_code == 0, r.output
    assert r.stdout == "" and json.loads(old.read_text()) == printed
    assert f"--json {old} is deprecated" in " ".join(r.stderr.split()) and f"--json-out {old}" in " ".join(r.stderr.split())


def test_bad_mesh_under_json_prints_the_error_as_json(tmp_path):
    empty = tmp_path / "e.stl"
    empty.write_bytes(b"")
    r = runner.invoke(app, ["plan", str(empty), "--json", "-w", str(tmp_path)])
    assert r.exit_code == 2
    doc = json.loads(r.stdout)
    assert doc["ok"] is False and doc["exit_code"] == 2 and doc["error"].endswith("e.stl: the file is empty; re-export the mesh")


def test_part_number_out_of_range_creates_nothing(disc_stl, tmp_path):
    # Issue 27 item 7: --part 99999999999999999999 created calibration/part_99999999999999999999/.
    for n, bound in (("99999999999999999999", "9999"), ("10000", "9999"), ("0", "1")):
        r = runner.invoke(app, ["plan", str(disc_stl), "--part", n, "--part-pose", "400,0,200,0,0,0", "-w", str(tmp_path)])
        assert r.exit_code == 2, r.output
        assert "Invalid value for '--part'" in r.output and r.output.rstrip().endswith(bound), r.output
    assert not (tmp_path / "calibration").exists()


def test_selection_files_are_bounded_regular_files(disc_stl, tmp_path):
    # Issue 27 item 7: --select /dev/zero read until the OOM killer stopped it; a FIFO hung.
    import os

    from imgpipe.plan.surface import max_selection_bytes

    fifo = tmp_path / "sel.fifo"
    os.mkfifo(fifo)
    (tmp_path / "folder.json").mkdir()
    n_faces = len(__import__("trimesh").load(disc_stl).faces)
    huge = tmp_path / "huge.json"
    huge.write_bytes(b"[" + b" " * max_selection_bytes(n_faces) + b"0]")
    cases = {"/dev/zero": "/dev/zero: not a regular file", str(fifo): "sel.fifo: not a regular file",
             str(tmp_path / "folder.json"): "folder.json: is a folder",
             str(huge): f"huge.json: {huge.stat().st_size:,} bytes is more than a selection of this mesh's {n_faces:,} faces"}
    for opt in ("--select", "--exclude"):
        for path, msg in cases.items():
            r = runner.invoke(app, ["plan", str(disc_stl), opt, path, "-w", str(tmp_path)])
            assert r.exit_code == 2 and msg in " ".join(r.output.split()), (opt, path, r.output)
    # A selection of every face, pretty-printed (one index per line, indented), is within the bound.
    ok = tmp_path / "all.json"
    ok.write_text(json.dumps({"faces": list(range(n_faces)), "exclude": [0]}, indent=4))
    assert ok.stat().st_size <= max_selection_bytes(n_faces)
    from imgpipe.plan.surface import read_selection

    sel, exc = read_selection(ok, n_faces)
    assert len(sel) == n_faces and list(exc) == [0]


def test_no_thin_edge_keeps_the_views_a_cell_plan_refuses(tmp_path):
    """``imgpipe plan`` is a cell plan: it refuses thin-edge views by default; --no-thin-edge keeps them."""
    import shapes

    mesh = tmp_path / "rim.stl"
    shapes.disc(thickness_mm=2.0, radius_mm=60.0, sections=64).export(mesh)
    docs = {}
    for flag in ("--thin-edge", "--no-thin-edge"):
        out = tmp_path / f"{flag}.json"
        r = runner.invoke(app, ["plan", str(mesh), flag, "--sample-area", "25", "--json-out", str(out), "-w", str(tmp_path)])
        assert r.exit_code in (0, 1), r.output
        docs[flag] = json.loads(out.read_text())
    on, off = docs["--thin-edge"], docs["--no-thin-edge"]
    assert on["info"]["thin_edge_candidates"] > 0
    assert off["info"]["thin_edge_candidates"] == 0
    # The rim views it refused cover the rim in fewer views; both plans cover the part.
    assert off["views"] < on["views"] and off["lp_bound"] < on["lp_bound"]
    assert min(on["verified_coverage"], off["verified_coverage"]) >= 0.99
