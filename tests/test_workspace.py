"""imgpipe.workspace: finding the workspace, its folders, part listing, run names."""

from __future__ import annotations

import pytest

from imgpipe.config import ConfigError, load_workspace_part
from imgpipe.workspace import (
    RUN_RE,
    SHOT_RE,
    RunRef,
    Workspace,
    check_run_name,
    parse_part_folder,
    parse_shot_name,
    shot_stem,
)

PART = """\
[part]
id = {n}
name = "p{n}"

[[region]]
id = 1
calibration = "region_01.jpg"
mask = {{rect = [0, 0, 10, 10]}}
"""


@pytest.fixture
def dirs(tmp_path, monkeypatch):
    a, b, c = (tmp_path / n for n in ("explicit", "env", "cwd"))
    for d in (a, b, c):
        d.mkdir()
    monkeypatch.chdir(c)
    monkeypatch.delenv("IMGPIPE_WORKSPACE", raising=False)
    return a, b, c


def test_find_precedence(dirs, monkeypatch):
    explicit, env, cwd = dirs
    assert Workspace.find().root == cwd
    monkeypatch.setenv("IMGPIPE_WORKSPACE", str(env))
    assert Workspace.find().root == env
    assert Workspace.find(explicit).root == explicit
    assert Workspace.find(str(explicit)).root == explicit
    # Empty values count as unset.
    assert Workspace.find("").root == env
    monkeypatch.setenv("IMGPIPE_WORKSPACE", "")
    assert Workspace.find().root == cwd


def test_find_makes_root_absolute(dirs, monkeypatch):
    explicit, env, cwd = dirs
    (cwd / "ws").mkdir()
    assert Workspace.find("ws").root == cwd / "ws"
    assert Workspace.find("ws/../ws").root == cwd / "ws"
    monkeypatch.setenv("HOME", str(explicit))
    assert Workspace.find("~").root == explicit


def test_layout(tmp_path):
    ws = Workspace(tmp_path)
    assert ws.part_toml(3) == tmp_path / "calibration" / "part_3" / "part.toml"
    assert ws.masks_dir(3) == tmp_path / "masks" / "part_3"
    assert ws.capture_dir(3) == tmp_path / "capture" / "part_3"
    assert ws.dataset_dir(3, "run1") == tmp_path / "dataset" / "part_3" / "run1"
    assert ws.cell_toml == tmp_path / "cell.toml" and ws.cache == tmp_path / ".imgpipe-cache"


def test_parts_lists_only_defined_parts(tmp_path):
    ws = Workspace(tmp_path)
    assert ws.parts() == []  # no calibration/ at all
    for n in (10, 2, 1):
        d = ws.part_dir(n)
        d.mkdir(parents=True)
        (d / "part.toml").write_text(PART.format(n=n))
    (ws.calibration / "part_7").mkdir()  # no part.toml
    (ws.calibration / "part_01").mkdir()  # not canonical: part_toml(1) is part_1
    (ws.calibration / "part_01" / "part.toml").write_text(PART.format(n=1))
    (ws.calibration / "part_x").mkdir()
    (ws.calibration / "notes.txt").write_text("x")
    assert ws.parts() == [1, 2, 10]
    for n in ws.parts():
        assert load_workspace_part(ws, n).id == n


def test_load_part_uses_workspace_masks(tmp_path):
    ws = Workspace(tmp_path)
    ws.part_dir(2).mkdir(parents=True)
    ws.part_toml(2).write_text(PART.format(n=2).replace("{rect = [0, 0, 10, 10]}", '"m.png"'))
    assert load_workspace_part(ws, 2).regions[0].mask.path == tmp_path / "masks" / "part_2" / "m.png"
    with pytest.raises(ConfigError, match="part definition not found"):
        load_workspace_part(ws, 5)


@pytest.mark.parametrize("name", ["run1", "2026-12-13_a", "A.b-c_d", "x" * 64, "7"])
def test_run_names_accepted(tmp_path, name):
    assert check_run_name(name) == name


@pytest.mark.parametrize(
    "name",
    ["../x", "a/b", "", ".hidden", "x" * 65, "..", ".", "/abs", "a\\b", "run 1", "run1\n", "-rf", "_x", "ré"],
)
def test_run_names_rejected(tmp_path, name):
    with pytest.raises(ConfigError) as e:
        check_run_name(name)
    msg = str(e.value)
    assert repr(name) in msg and "not a path" in msg and "\n" not in msg


def test_regexes_do_not_match_before_a_newline():
    # "$" would match before a trailing newline; the daemon uses RUN_RE directly.
    assert RUN_RE.match("run1") and not RUN_RE.match("run1\n")
    assert SHOT_RE.match("region_01.jpg") and not SHOT_RE.match("region_01.jpg\n")
    assert SHOT_RE.match("region_03_retry1.CR2").group(1) == "03"
    assert not SHOT_RE.match(".region_01.jpg.abc.tmp")


def test_latest_is_reserved(tmp_path):
    with pytest.raises(ConfigError, match="reserved"):
        check_run_name("latest")
    with pytest.raises(ConfigError, match="no latest run"):
        Workspace(tmp_path).run(1, "latest")


@pytest.mark.parametrize("name", ["LATEST", "Latest", "lAtEsT"])
def test_latest_in_any_case_is_reserved(tmp_path, name):
    # On macOS, Windows and SMB shares these are the folder of the `latest` pointer itself.
    with pytest.raises(ConfigError, match=r"reserved \(on macOS, Windows and SMB shares the same name as 'latest'\)"):
        check_run_name(name)
    with pytest.raises(ConfigError, match="reserved"):
        Workspace(tmp_path).run(1, name)
    assert check_run_name("latest2") == "latest2" and check_run_name("my-latest") == "my-latest"


@pytest.mark.parametrize("name", ["LATEST", "Latest"])
def test_a_capture_named_latest_in_another_case_is_refused_and_no_folder_is_made(tmp_path, name):
    from simcell import tiny_ws
    from typer.testing import CliRunner

    from imgpipe.cli import app

    ws = tiny_ws(tmp_path, 2)
    r = CliRunner().invoke(app, ["capture", "--part", "1", "--run", name, "--yes", "-w", str(ws.root)], terminal_width=300)
    assert r.exit_code == 2 and f"run name {name!r}: reserved" in r.output, r.output
    assert not ws.capture_dir(1).exists() or not any(ws.capture_dir(1).iterdir())


def test_names_round_trip(tmp_path):
    for region, attempt in [(1, 1), (7, 2), (23, 11), (120, 1)]:
        for ext in (".jpg", ".CR2", ".png"):
            assert parse_shot_name(shot_stem(region, attempt) + ext) == (region, attempt)
    assert parse_shot_name("notes.jpg") is None
    assert [parse_part_folder(n) for n in ("part_3", "part_03", "part_x", "part_")] == [3, 3, None, None]
    assert parse_part_folder("part_03", canonical=True) is None


def test_run_ref_from_folder_both_ways(tmp_path):
    ws = Workspace(tmp_path)
    ws.calibration.mkdir()
    ref = ws.run(4, "r1")
    assert ref.capture_dir == tmp_path / "capture" / "part_4" / "r1"
    assert ref.journal_path.name == "journal.jsonl" and ref.run_manifest_path.name == "manifest.json"
    assert ref.shot_path(3, 2) == ref.capture_dir / "region_03_a2.jpg"
    assert ref.output_path(3) == tmp_path / "dataset" / "part_4" / "r1" / "region_03.png"
    for folder in (ref.capture_dir, ref.dataset_dir):
        assert RunRef.from_folder(folder) == ref
    with pytest.raises(ConfigError, match="cannot tell the part"):
        RunRef.from_folder(tmp_path / "elsewhere" / "r1")
    assert RunRef.from_folder(tmp_path / "elsewhere" / "r1", part=2, workspace=ws) == ws.run(2, "r1")
    ref.capture_dir.mkdir(parents=True)
    ref.set_latest()
    assert ws.run(4, "latest") == ref


def test_a_part_built_step_by_step_is_calibrated_and_previewed_region_by_region(tmp_path):
    # issue 13: regions exist in part.toml before their calibration image and mask do
    from simcell import flat_ws

    from imgpipe import preview
    from imgpipe.camera.sim import SimCamera
    from imgpipe.capture import calibrate
    from imgpipe.config import edit_toml, load_workspace_cell
    from imgpipe.robot.sim import SimRobot

    ws = flat_ws(tmp_path, [1, 2])
    with edit_toml(ws.part_toml(1)) as doc:
        del doc["region"][1]["calibration"]
        del doc["region"][1]["mask"]
    part = load_workspace_part(ws, 1)
    assert [r.id for r in part.ready_regions()] == [1] and part.region(2).missing == ("calibration", "mask")
    assert calibrate.missing_calibration(ws, 1) == [1, 2]
    cell = load_workspace_cell(ws)
    robot, cam = SimRobot(cell.sim_robot), SimCamera(cell.sim_camera)
    robot.connect()
    cam.open()
    res = calibrate.run_calibration(ws, 1, robot=robot, camera=cam, cell=cell)
    assert res.installed == [1, 2] and not res.fault
    part = load_workspace_part(ws, 1)
    # the calibration run named region 2's image itself (the workspace's default name) in part.toml
    assert part.region(2).calibration == ws.part_dir(1) / "region_02.jpg" and part.region(2).calibration.is_file()
    assert part.region(2).missing == ("mask",)
    rows = {r.region: r for r in preview.preview_masks(ws, 1, out=tmp_path / "pv")}
    assert rows[1].problem is None and rows[1].output.is_file()
    assert rows[2].problem == part.not_ready(2) and "(id 2).mask': not set yet" in rows[2].problem
