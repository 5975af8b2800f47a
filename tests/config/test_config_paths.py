"""File names in part.toml that would read something the part's folders do not hold (issue 27 items 2, 3).

Symbolic links out of calibration/part_<N>/ or masks/part_<N>/ (the file, or a linked subfolder), a twin
mesh linked elsewhere, and a NUL in a file name are each refused when the part loads, in one keyed line
that never shows the outside file's bytes; `imgpipe process` then stops with exit 2 before reading a shot.
"""

from __future__ import annotations

import shutil
from pathlib import Path

import pytest
from typer.testing import CliRunner

from imgpipe.cli import app
from imgpipe.config import ConfigError, load_workspace_part, read_part_plan_keys
from imgpipe.imageio import ImageError, read_image
from imgpipe.workspace import Workspace

FIXTURE = Path(__file__).resolve().parents[2] / "fixtures" / "workspace"
SECRET = "root:x:0:0:secret-line-from-outside\n"


@pytest.fixture
def ws(tmp_path) -> Workspace:
    root = tmp_path / "ws"
    shutil.copytree(FIXTURE, root)
    (tmp_path / "outside").mkdir()
    (tmp_path / "outside" / "passwd").write_text(SECRET)
    return Workspace(root)


def _set(ws: Workspace, old: str, new: str) -> None:
    p = ws.part_toml(1)
    text = p.read_text()
    assert old in text
    p.write_text(text.replace(old, new, 1))


def _refused(ws: Workspace, *words: str) -> str:
    with pytest.raises(ConfigError) as e:
        load_workspace_part(ws, 1)
    msg = str(e.value)
    assert "\n" not in msg and msg.startswith(f"{ws.part_toml(1)}: key '"), msg
    for w in words:
        assert w in msg, msg
    assert "secret-line" not in msg
    return msg


def test_calibration_image_linked_outside_is_refused(ws, tmp_path):
    (ws.part_dir(1) / "link.jpg").symlink_to(tmp_path / "outside" / "passwd")
    _set(ws, 'calibration = "region_01.jpg"', 'calibration = "link.jpg"')
    msg = _refused(ws, "region[1] (id 1).calibration", '"link.jpg" is a symbolic link', "leading out of calibration/part_1/",
                   str(tmp_path / "outside" / "passwd"), "copy it there instead of linking")
    # The CLI: one line, exit 2, before any shot is read; the outside file's bytes appear nowhere.
    r = CliRunner().invoke(app, ["process", str(ws.capture_dir(1) / "fixture"), "-j", "1", "-w", str(ws.root)])
    assert r.exit_code == 2, r.output
    assert "symbolic link" in r.output and "secret-line" not in r.output
    assert not any("secret-line" in p.read_text(errors="replace") for p in ws.root.rglob("*") if p.is_file() and p.suffix in (".csv", ".html", ".json"))
    assert msg


def test_calibration_in_a_subfolder_linked_outside_is_refused(ws, tmp_path):
    (ws.part_dir(1) / "sub").symlink_to(tmp_path / "outside", target_is_directory=True)
    _set(ws, 'calibration = "region_01.jpg"', 'calibration = "sub/passwd"')
    _refused(ws, "region[1] (id 1).calibration", "linked folder")


def test_mask_image_linked_outside_is_refused(ws, tmp_path):
    text = ws.part_toml(1).read_text()
    mask = next(line.split('"')[1] for line in text.splitlines() if line.startswith("mask = \""))
    target = ws.masks_dir(1) / mask
    (tmp_path / "outside" / "m.png").write_bytes(target.read_bytes())
    target.unlink()
    target.symlink_to(tmp_path / "outside" / "m.png")
    _refused(ws, ".mask", "leading out of masks/part_1/")


def test_twin_mesh_linked_outside_is_refused(ws, tmp_path):
    import trimesh

    trimesh.creation.box(extents=(10, 10, 10)).export(tmp_path / "outside" / "box.stl")
    (ws.part_dir(1) / "mesh.stl").symlink_to(tmp_path / "outside" / "box.stl")
    _set(ws, "[part]\n", '[part]\nmesh = "mesh.stl"\n')
    _refused(ws, "part.mesh", "leading out of calibration/part_1/")
    with pytest.raises(ConfigError, match="part.mesh.*symbolic link"):
        read_part_plan_keys(ws.part_toml(1))  # what `imgpipe plan --part` reads


def test_links_that_stay_inside_are_fine(ws):
    (ws.part_dir(1) / "alias.jpg").symlink_to("region_01.jpg")
    _set(ws, 'calibration = "region_01.jpg"', 'calibration = "alias.jpg"')
    assert load_workspace_part(ws, 1).region(1).calibration == ws.part_dir(1) / "alias.jpg"


def test_not_an_image_never_echoes_the_files_bytes(tmp_path):
    for name, data, kind in [("t.jpg", SECRET.encode(), "(text)"), ("h.png", b"<html>token=abc123secret</html>", "(markup"),
                             ("b.jpg", b"\x00\x01secret\x02\x03" * 10, "(data of no image format)")]:
        p = tmp_path / name
        p.write_bytes(data)
        with pytest.raises(ImageError) as e:
            read_image(p)
        assert "not an image " + kind in str(e.value) and "secret" not in str(e.value).replace(str(tmp_path), ""), str(e.value)


@pytest.mark.parametrize("old,new,key", [
    ('calibration = "region_01.jpg"', 'calibration = "region_01.jpg\\u0000x"', "region[1] (id 1).calibration"),
    ('mask = "', 'mask = "nul\\u0000', ".mask"),
    ("[part]\n", '[part]\nmesh = "mesh.stl\\u0000.png"\n', "part.mesh"),
])
def test_nul_in_a_file_name_is_refused_when_the_part_loads(ws, old, new, key):
    _set(ws, old, new)
    msg = _refused(ws, key, "contains a NUL character", "\\u0000", "remove the \\u0000")
    assert "\0" not in msg


@pytest.mark.parametrize("cmd", [["process", "capture/part_1/fixture", "-j", "1"], ["masks", "preview", "--part", "1"],
                                 ["calibrate", "--part", "1", "--dry-run"], ["capture", "--part", "1", "--yes"]])
def test_nul_in_a_file_name_is_one_line_in_every_command(ws, cmd, monkeypatch):
    _set(ws, 'calibration = "region_01.jpg"', 'calibration = "region_01.jpg\\u0000x"')
    monkeypatch.chdir(ws.root)
    r = CliRunner().invoke(app, [*cmd, "-w", str(ws.root)], terminal_width=400)
    assert r.exit_code == 2, (r.exit_code, r.output, r.exception)
    assert "contains a NUL character" in r.output and "Traceback" not in r.output and "embedded null byte" not in r.output, r.output
