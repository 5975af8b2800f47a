"""Bad meshes: each gets one clear line; safe repairs are made and reported."""

import os

import numpy as np
import pytest
import trimesh

from imgpipe.geometry import mesh as meshmod
from imgpipe.plan import plan_mesh
from imgpipe.geometry.mesh import MeshError, load_mesh


def _box(size=100.0):
    return trimesh.creation.box(extents=(size, size, size))


def test_empty_missing_garbage_and_wrong_format(tmp_path):
    empty = tmp_path / "empty.stl"
    empty.write_bytes(b"")
    with pytest.raises(MeshError, match=r"empty\.stl: the file is empty"):
        load_mesh(empty)
    with pytest.raises(MeshError, match="not found"):
        load_mesh(tmp_path / "nope.stl")
    junk = tmp_path / "junk.stl"
    junk.write_text("solid x\nthis is not a mesh\n")
    with pytest.raises(MeshError, match=r"junk\.stl: .*(no triangles|cannot read)"):
        load_mesh(junk)
    other = tmp_path / "part.step"
    other.write_text("ISO-10303-21;")
    with pytest.raises(MeshError, match="unsupported format"):
        load_mesh(other)


def test_wrong_units_are_refused_with_advice(tmp_path):
    small = _box(0.1)  # a 100 mm part saved in metres
    small.export(tmp_path / "m.stl")
    with pytest.raises(MeshError, match=r"0\.1 mm across.*--units m"):
        load_mesh(tmp_path / "m.stl")
    lm = load_mesh(tmp_path / "m.stl", units="m")
    assert np.allclose(lm.mesh.extents, 100.0)
    assert any("converted from m" in n for n in lm.notes)
    big = _box(100_000.0)  # 1000x too big
    big.export(tmp_path / "big.obj")
    with pytest.raises(MeshError, match=r"1e\+05 mm across.*--units"):
        load_mesh(tmp_path / "big.obj")


def test_zero_area_faces_removed_and_reported(tmp_path):
    b = _box()
    v = np.vstack([b.vertices, [[0, 0, 0]]])
    f = np.vstack([b.faces, [[0, 0, 1]], [[8, 8, 8]]])
    trimesh.Trimesh(v, f, process=False).export(tmp_path / "degen.ply")
    lm = load_mesh(tmp_path / "degen.ply")
    assert len(lm.mesh.faces) == 12 and lm.mesh.is_watertight
    assert any("removed 2 zero-area" in n for n in lm.notes)


def test_small_hole_filled_and_reported(tmp_path):
    b = _box()
    b.update_faces(np.arange(len(b.faces)) != 0)
    b.export(tmp_path / "open.stl")
    lm = load_mesh(tmp_path / "open.stl")
    assert lm.mesh.is_watertight
    assert any("filled holes" in n for n in lm.notes)


# trimesh computes a (meaningless) centre of mass for the open sheet while exporting it.
@pytest.mark.filterwarnings("ignore:invalid value encountered in divide:RuntimeWarning")
def test_a_hole_that_cannot_be_filled_is_refused(tmp_path):
    # Issue 27 item 7: a cylinder without its top cap (a 32-edge hole) was planned with only a warning, while
    # the docs say holes are refused; the inside tests and outward normals of an open mesh are guesses.
    c = trimesh.creation.cylinder(radius=50, height=100, sections=32)
    trimesh.Trimesh(c.vertices, c.faces[c.face_normals[:, 2] < 0.9], process=False).export(tmp_path / "cap.stl")
    with pytest.raises(MeshError, match=r"cap\.stl: the mesh is not closed: 32 open edge\(s\) in 1 hole\(s\) "
                                         r"\(the largest, 32 edges, near 0\.0, 0\.0, 50\.0 mm\).*re-export") as e:
        load_mesh(tmp_path / "cap.stl")
    assert "\n" not in str(e.value)
    with pytest.raises(MeshError, match="not closed"):
        plan_mesh(tmp_path / "cap.stl", order=False)
    # A single-sided sheet (no volume) cannot be closed either.
    sheet = trimesh.creation.box(extents=(200, 200, 10))
    sheet.update_faces(sheet.face_normals[:, 2] > 0.9)
    sheet.remove_unreferenced_vertices()
    trimesh.Trimesh(sheet.vertices, sheet.faces).export(tmp_path / "sheet.stl")
    with pytest.raises(MeshError, match=r"sheet\.stl: the mesh is not closed: 4 open edge"):
        load_mesh(tmp_path / "sheet.stl")


def test_folders_devices_and_fifos_are_named_not_missing(tmp_path):
    # Issue 27 item 7: each said "mesh file not found" (and a FIFO must not be opened: it would wait for a writer).
    (tmp_path / "part.stl").mkdir()
    with pytest.raises(MeshError, match=r"part\.stl: is a folder, not a mesh file; name the STL"):
        load_mesh(tmp_path / "part.stl")
    with pytest.raises(MeshError, match=r"^/dev/zero: is a character device, not a mesh file"):
        load_mesh("/dev/zero")
    fifo = tmp_path / "pipe.stl"
    os.mkfifo(fifo)
    with pytest.raises(MeshError, match=r"pipe\.stl: is a FIFO \(named pipe\), not a mesh file"):
        load_mesh(fifo)
    with pytest.raises(MeshError, match=r"nope\.stl: mesh file not found"):
        load_mesh(tmp_path / "nope.stl")


@pytest.mark.parametrize("bad", [1e30, np.inf, np.nan, -2e7])
def test_out_of_range_coordinates_are_named(tmp_path, bad):
    # Issue 27 item 7: a box with one vertex at 1e30 was "every face has zero area" (the zero-area threshold
    # scales with the mesh's size).
    b = _box()
    v = b.vertices.copy()
    v[3, 1] = bad
    trimesh.Trimesh(v, b.faces, process=False).export(tmp_path / "far.ply")
    with pytest.raises(MeshError, match=r"far\.ply: non-finite or out-of-range vertex coordinates \(a vertex at "
                                        r"-?50, \S+, -?50 mm; each coordinate must be finite and within \+-1e\+07 mm\)") as e:
        load_mesh(tmp_path / "far.ply")
    assert "zero area" not in str(e.value)
    # In range, far from the origin, is a part (a mesh in a cell's frame).
    v[3, 1] = 50.0
    trimesh.Trimesh(v + 9e6, b.faces, process=False).export(tmp_path / "offset.ply")
    assert len(load_mesh(tmp_path / "offset.ply").mesh.faces) == 12


def test_a_sample_area_above_a_footprint_is_refused():
    # Issue 27 item 7: a 4 m cube at 1e6 mm^2 per sample ended in an IndexError in lattice_views (more cells than
    # samples); with that fixed it used 22 GB (dense check samples per footprint). A sample that stands for more
    # than a view's footprint cannot tell a gap from covered surface.
    from imgpipe.geometry.camera import CameraModel

    cube = trimesh.creation.box(extents=(4000.0,) * 3)
    a = CameraModel().usable_area_mm2
    with pytest.raises(MeshError, match=rf"--sample-area 1e\+06 mm\^2 is more than a view's usable footprint \({a:.0f} mm\^2\)"):
        plan_mesh(cube, area_per_sample_mm2=1e6, order=False)


def test_a_lattice_has_no_more_cells_than_samples():
    # Issue 27 item 7: k > samples left cells without a sample, and the mask of live cells no longer matched
    # the centres (IndexError). Each sample then gets a view of its own.
    from imgpipe.geometry.camera import CameraModel
    from imgpipe.plan.cover._lattice import lattice_views
    from imgpipe.plan.sample import poisson_disk

    s = poisson_disk(_box(400.0), 4000.0, seed=0)
    n = len(s)
    assert 10 < n < 500
    pos, dirs, src = lattice_views(s, CameraModel(), 3 * n, seed=0, iters=4, subset=np.ones(n, bool))
    assert len(pos) == len(dirs) == len(src) <= n
    assert np.allclose(np.linalg.norm(dirs, axis=1), 1.0)


def test_too_big_for_memory(tmp_path, monkeypatch):
    _box().export(tmp_path / "b.stl")
    monkeypatch.setattr(meshmod, "_available_ram", lambda: 1000)
    with pytest.raises(MeshError, match="too big for memory"):
        load_mesh(tmp_path / "b.stl")
    monkeypatch.undo()
    with pytest.raises(MeshError, match="limit"):
        load_mesh(tmp_path / "b.stl", max_faces=5)
    # Too many samples for the planner: one line with what to change.
    with pytest.raises(MeshError, match="--sample-area"):
        plan_mesh(tmp_path / "b.stl", area_per_sample_mm2=1e-5)


def test_fast_topology_check_agrees_with_trimesh():
    from imgpipe.geometry.mesh import _closed_and_consistent

    box = trimesh.creation.box()
    flipped = trimesh.creation.icosphere(2)
    f = flipped.faces.copy()
    f[3] = f[3][::-1]
    meshes = {
        "sphere": trimesh.creation.icosphere(3),
        "torus": trimesh.creation.torus(10, 3),
        "open": trimesh.Trimesh(box.vertices, box.faces[1:], process=False),
        "one face flipped": trimesh.Trimesh(flipped.vertices, f, process=False),
        "unmerged": trimesh.Trimesh(box.vertices[box.faces].reshape(-1, 3), np.arange(36).reshape(-1, 3), process=False),
        "duplicate face": trimesh.Trimesh(box.vertices, np.vstack([box.faces, box.faces[:1]]), process=False),
    }
    for name, m in meshes.items():
        assert _closed_and_consistent(m) == bool(m.is_watertight and m.is_winding_consistent), name


def test_random_bytes_stl_is_not_a_mesh(tmp_path):
    # Issue 14 item 14: trimesh guessed an ASCII encoding and failed on a missing module.
    junk = tmp_path / "noise.stl"
    junk.write_bytes(np.random.default_rng(0).integers(0, 256, 5000, dtype=np.uint8).tobytes())
    with pytest.raises(MeshError, match=r"noise\.stl: not a mesh") as e:
        load_mesh(junk)
    assert "\n" not in str(e.value) and "ModuleNotFound" not in str(e.value)
    # Binary STL whose triangle count matches its size, and ASCII STL, still load.
    _box().export(tmp_path / "bin.stl")
    _box().export(tmp_path / "asc.stl", file_type="stl_ascii")
    assert len(load_mesh(tmp_path / "bin.stl").mesh.faces) == 12
    assert len(load_mesh(tmp_path / "asc.stl").mesh.faces) == 12


def test_box_missing_two_faces_is_refused_not_cut(tmp_path):
    # Two triangles from adjacent sides leave one 4-edge hole whose corners are not coplanar:
    # trimesh filled it across the other diagonal (a corner cut off: volume 5/6 of the box).
    b = _box()
    keep = np.ones(12, bool)
    keep[[0, 1]] = False
    assert not np.allclose(b.face_normals[0], b.face_normals[1])
    b.update_faces(keep)
    b.export(tmp_path / "cut.stl")
    with pytest.raises(MeshError, match=r"cut\.stl: .*not in one plane.*re-export"):
        load_mesh(tmp_path / "cut.stl")
    # Both triangles of one side: a planar hole, filled exactly (the volume is the box's).
    b = _box()
    b.update_faces(~np.isin(np.arange(12), np.flatnonzero(b.face_normals[:, 0] > 0.9)))
    b.export(tmp_path / "side.stl")
    lm = load_mesh(tmp_path / "side.stl")
    assert lm.mesh.is_watertight and lm.mesh.volume == pytest.approx(1e6)
    assert any("filled holes with 2 face(s), 10000.0 mm^2" in n for n in lm.notes)


def test_the_workbench_plan_of_a_coarse_sampled_large_part_is_refused_too():
    # Issue 27 item 7: the workbench's plan job failed with the IndexError too (it plans through the same planner).
    from imgpipe.config import cell_geometry
    from imgpipe.ui.planjob import plan_selection

    cube = trimesh.creation.box(extents=(4000.0,) * 3)
    with pytest.raises(MeshError, match=r"--sample-area 1e\+06 mm\^2 is more than a view's usable footprint"):
        plan_selection(cube, np.arange(len(cube.faces)), cell_geometry(None), area_per_sample_mm2=1e6, check_reach=False)
