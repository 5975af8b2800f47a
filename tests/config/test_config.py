"""imgpipe.config: part.toml / cell.toml validation and one-line errors, edit_toml round trips."""

from __future__ import annotations

import math
import os

import pytest

from imgpipe import config
from imgpipe.config.messages import toml_key
from imgpipe.config import ConfigError, Limits, edit_toml, load_cell, load_part

PART = """\
# Bracket, left side
[part]
id = 1
name = "bracket"

[camera]
iso = 5000            # numbers are accepted and kept as the camera's strings

[processing]
output_size = [500, 400]
model = "affine"

[processing.limits]
max_rotation_deg = 5.0
max_shift_px = 300

[[region]]
id = 1
calibration = "region_01.jpg"
mask = "region_01.png"
waypoint = [0.0, -1.57, 1.57, -1.57, -1.57, 0.0]

[[region]]
id = 3
calibration = "region_03.jpg"
mask = {rect = [10, 20, 300, 200]}
limits = {max_shift_px = 900}
"""


def _write(tmp_path, text: str, folder: str = "part_1"):
    d = tmp_path / "calibration" / folder
    d.mkdir(parents=True, exist_ok=True)
    p = d / "part.toml"
    p.write_text(text, encoding="utf-8")
    return p


def _error(fn, path) -> str:
    with pytest.raises(ConfigError) as e:
        fn(path)
    msg = str(e.value)
    assert "\n" not in msg, msg
    assert msg.startswith(f"{path}: "), msg
    return msg


def test_valid_part(tmp_path):
    p = load_part(_write(tmp_path, PART))
    assert p.id == 1 and p.name == "bracket"
    assert p.camera.iso == "5000" and p.camera.aperture == "22"
    assert p.processing.output_size == (500, 400) and p.processing.model == "affine"
    r1, r3 = p.regions
    assert r1.calibration == tmp_path / "calibration" / "part_1" / "region_01.jpg"
    assert r1.mask.kind == "image" and r1.mask.path == tmp_path / "masks" / "part_1" / "region_01.png"
    assert r3.mask.kind == "rect" and r3.mask.rect == (10, 20, 300, 200)
    assert r1.waypoint[1] == pytest.approx(-1.57)
    assert p.masks_dir == tmp_path / "masks" / "part_1" and p.source.name == "part.toml"


def test_region_limits_override_single_keys(tmp_path):
    p = load_part(_write(tmp_path, PART))
    default = Limits()
    part_level = p.limits_for(1)
    assert (part_level.max_rotation_deg, part_level.max_shift_px) == (5.0, 300)
    assert part_level.min_inliers == default.min_inliers
    region = p.limits_for(3)
    # The region's key wins; the keys it leaves out come from [processing.limits], not the defaults.
    assert region.max_shift_px == 900 and region.max_rotation_deg == 5.0
    assert region.max_rmse_px == default.max_rmse_px
    # Without [processing.limits] the region overrides the defaults.
    text = PART.replace("[processing.limits]\nmax_rotation_deg = 5.0\nmax_shift_px = 300\n", "")
    p2 = load_part(_write(tmp_path, text))
    assert p2.limits_for(3) == Limits(max_shift_px=900) and p2.limits_for(1) == default


def _sub(old: str, new: str):
    def f(text: str) -> str:
        assert old in text, old
        return text.replace(old, new)

    return f


R3 = "region[2] (id 3)"

#: name -> (edit of PART, key the message must name, words that say what is expected)
BAD_PARTS = {
    "no [part]": (_sub("[part]", "[parts]"), "part", ["missing table [part]", "id"]),
    "iso = true": (_sub("iso = 5000 ", "iso = true "), "camera.iso", ["expected", 'iso = "5000"', "got true"]),
    "output_size [0, 5]": (_sub("[500, 400]", "[0, 5]"), "processing.output_size", ["[width, height]", "8..8192", "got [0, 5]"]),
    "output_size 3 items": (_sub("[500, 400]", "[500, 400, 3]"), "processing.output_size", ["[width, height]"]),
    "output_size bool": (_sub("[500, 400]", "[true, 400]"), "processing.output_size", ["[width, height]", "got [true, 400]"]),
    "rect bool": (_sub("[10, 20, 300, 200]", "[10, 20, true, 200]"), f"{R3}.mask.rect", ["[x, y, w, h]"]),
    "output_size text": (_sub("[500, 400]", '"500x400"'), "processing.output_size", ["[width, height]", 'got "500x400"']),
    "typo in [part]": (_sub('name = "bracket"', 'nmae = "bracket"'), "part.nmae", ["unknown key", "did you mean 'name'"]),
    "typo table": (_sub("[processing]\n", "[procesing]\n"), "procesing", ["unknown table", "did you mean 'processing'"]),
    "typo nested": (_sub("max_shift_px = 300", "max_shift = 300"), "processing.limits.max_shift", ["did you mean 'max_shift_px'"]),
    "typo region key": (_sub('calibration = "region_03.jpg"', 'calibraton = "region_03.jpg"'), f"{R3}.calibraton", ["did you mean 'calibration'"]),
    "typo camera key": (_sub("iso = 5000 ", "isso = 5000 "), "camera.isso", ["did you mean 'iso'", "aperture, shutterspeed, iso"]),
    "bad model": (_sub('model = "affine"', 'model = "perspective"'), "processing.model", ["'auto', 'similarity', 'affine' or 'homography'", 'got "perspective"']),
    "bad aspect": (_sub('model = "affine"', 'aspect = "crop"'), "processing.aspect", ["'stretch' or 'pad'", 'got "crop"']),
    "limit <= 0": (_sub("max_rotation_deg = 5.0", "max_rotation_deg = -1"), "processing.limits.max_rotation_deg", ["a number > 0", "got -1"]),
    "ratio > 1": (_sub("max_shift_px = 300", "min_inlier_ratio = 2"), "processing.limits.min_inlier_ratio", [">= 0 and <= 1"]),
    "region limits bad": (_sub("{max_shift_px = 900}", '{max_shift_px = "big"}'), f"{R3}.limits.max_shift_px", ["a number > 0", 'got "big"']),
    "empty calibration": (_sub('calibration = "region_03.jpg"', 'calibration = ""'), f"{R3}.calibration", ["expected the calibration image file name", 'got ""']),
    "two mask kinds": (
        _sub("{rect = [10, 20, 300, 200]}", "{rect = [10, 20, 300, 200], circle = [5, 5, 3]}"),
        f"{R3}.mask",
        ["expected a file name or {rect|circle|polygon = ...}", "got {rect = [10, 20, 300, 200], circle = [5, 5, 3]}"],
    ),
    "empty mask table": (_sub("{rect = [10, 20, 300, 200]}", "{}"), f"{R3}.mask", ["expected a file name or {rect|circle|polygon = ...}", "got {}"]),
    "unknown mask kind": (_sub("{rect = [10, 20, 300, 200]}", "{square = [1, 2, 3]}"), f"{R3}.mask", ["{rect|circle|polygon = ...}"]),
    "mask number": (_sub("{rect = [10, 20, 300, 200]}", "5"), f"{R3}.mask", ["{rect|circle|polygon = ...}", "got 5"]),
    "polygon 2 points": (_sub("{rect = [10, 20, 300, 200]}", "{polygon = [[0, 0], [10, 10]]}"), f"{R3}.mask", ["at least 3"]),
    "polygon 3-d point": (_sub("{rect = [10, 20, 300, 200]}", "{polygon = [[0, 0], [10, 10, 1], [3, 4]]}"), f"{R3}.mask.polygon", ["[[x, y], ...]"]),
    "rect w = 0": (_sub("[10, 20, 300, 200]", "[10, 20, 0, 200]"), f"{R3}.mask", ["w > 0 and h > 0", "got {rect = [10, 20, 0, 200]}"]),
    "rect h < 0": (_sub("[10, 20, 300, 200]", "[10, 20, 300, -1]"), f"{R3}.mask", ["w > 0 and h > 0"]),
    "rect 3 values": (_sub("[10, 20, 300, 200]", "[10, 20, 300]"), f"{R3}.mask.rect", ["[x, y, w, h]", "got [10, 20, 300]"]),
    "circle r = 0": (_sub("{rect = [10, 20, 300, 200]}", "{circle = [50, 50, 0]}"), f"{R3}.mask", ["r > 0"]),
    "duplicate region id": (_sub("id = 3", "id = 1"), "region[2] (id 1).id", ["already used by region[1]", "unique"]),
    "region id 0": (_sub("id = 3", "id = 0"), "region[2] (id 0).id", ["integer >= 1", "got 0"]),
    "part id vs folder": (_sub("id = 1\nname", "id = 2\nname"), "part.id", ["does not match the folder part_1", "id = 1"]),
    "part id text": (_sub("id = 1\nname", 'id = "one"\nname'), "part.id", ["integer >= 1", 'got "one"']),
    "part id missing": (_sub("id = 1\nname", "name"), "part.id", ["missing", "part number"]),
    "joint beyond limit": (
        _sub("[0.0, -1.57, 1.57, -1.57, -1.57, 0.0]", "[0.0, -1.57, 7.0, -1.57, -1.57, 0.0]"),
        "region[1] (id 1).waypoint",
        ["+-2*pi", "joint 3 is 7.0 rad"],
    ),
    "waypoint 5 joints": (_sub("[0.0, -1.57, 1.57, -1.57, -1.57, 0.0]", "[0.0, -1.57, 1.57, -1.57, -1.57]"), "region[1] (id 1).waypoint", ["6 joint angles", "rad"]),
    "no regions": (lambda t: t.split("[[region]]")[0], "region", ["[[region]]"]),
    "qa out of range": (lambda t: t + "\n[qa]\nmax_clipped_dark = 2\n", "qa.max_clipped_dark", ["<= 1", "got 2"]),
    # issue 14 item 6: every float finite and in a sane range
    "rect nan": (_sub("[10, 20, 300, 200]", "[nan, 20, 300, 200]"), f"{R3}.mask.rect", ["expected finite numbers", "got [nan, 20, 300, 200]"]),
    "circle r inf": (_sub("{rect = [10, 20, 300, 200]}", "{circle = [50, 50, inf]}"), f"{R3}.mask.circle", ["finite numbers", "got [50, 50, inf]"]),
    "polygon -inf": (_sub("{rect = [10, 20, 300, 200]}", "{polygon = [[0, 0], [10, -inf], [3, 4]]}"), f"{R3}.mask.polygon", ["finite numbers", "got [[0, 0], [10, -inf], [3, 4]]"]),
    "limit inf": (_sub("max_shift_px = 300", "max_shift_px = inf"), "processing.limits.max_shift_px", ["expected a finite number", "got inf"]),
    "region limit nan": (_sub("{max_shift_px = 900}", "{max_shift_px = nan}"), f"{R3}.limits.max_shift_px", ["a finite number", "got nan"]),
    "waypoint nan": (_sub("[0.0, -1.57, 1.57, -1.57, -1.57, 0.0]", "[0.0, -1.57, nan, -1.57, -1.57, 0.0]"), "region[1] (id 1).waypoint", ["finite numbers"]),
    "mask far away": (_sub("[10, 20, 300, 200]", "[1e9, 20, 300, 200]"), f"{R3}.mask", ["finite and within +-100000 px", "got {rect = [1000000000.0, 20, 300, 200]}"]),
    "rotation limit 400": (_sub("max_rotation_deg = 5.0", "max_rotation_deg = 400"), "processing.limits.max_rotation_deg", ["a number > 0 and <= 180", "got 400"]),
    "rmse limit huge": (_sub("max_shift_px = 300", "max_rmse_px = 1e12"), "processing.limits.max_rmse_px", ["<= 1000"]),
    "tcp_pose in mm": (_sub("waypoint = [0.0, -1.57, 1.57, -1.57, -1.57, 0.0]", "tcp_pose = [450, 0, 300, 0, 0, 0]"), "region[1] (id 1).tcp_pose", ["within +-10 m", "got [450, 0, 300, 0, 0, 0]"]),
    "part pose nan": (_sub('name = "bracket"', 'name = "bracket"\npose = {position_mm = [nan, 0, 0]}'), "part.pose.position_mm", ["finite numbers", "got [nan, 0, 0]"]),
    "part pose in m": (_sub('name = "bracket"', 'name = "bracket"\npose = {position_mm = [0, 0, 1e7]}'), "part.pose.position_mm", ["within +-10000 mm"]),
    # issue 14 item 12: file names stay inside the part's own folders
    "calibration ../..": (_sub('"region_03.jpg"', '"../../etc/passwd"'), f"{R3}.calibration", ['"../../etc/passwd" leaves calibration/part_1/', "inside calibration/part_1/", "no '..'"]),
    "calibration absolute": (_sub('"region_03.jpg"', '"/etc/passwd"'), f"{R3}.calibration", ["leaves calibration/part_1/"]),
    "calibration sneaky ..": (_sub('"region_03.jpg"', '"sub/../../part_2/region_03.jpg"'), f"{R3}.calibration", ["leaves calibration/part_1/"]),
    "calibration the folder": (_sub('"region_03.jpg"', '"."'), f"{R3}.calibration", ["leaves"]),
    "mask ../": (_sub('mask = "region_01.png"', 'mask = "../part_2/region_01.png"'), "region[1] (id 1).mask", ["leaves masks/part_1/", "a mask image file name"]),
    "mask absolute": (_sub('mask = "region_01.png"', 'mask = "/tmp/m.png"'), "region[1] (id 1).mask", ["leaves masks/part_1/"]),
    "qa level inf": (lambda t: t + "\n[qa]\nmin_median_luma = -inf\n", "qa.min_median_luma", ["a finite number", "got -inf"]),
}


@pytest.mark.parametrize("name", list(BAD_PARTS))
def test_part_errors_name_file_key_and_expectation(tmp_path, name):
    edit, key, words = BAD_PARTS[name]
    path = _write(tmp_path, edit(PART))
    msg = _error(load_part, path)
    assert msg.startswith(f"{path}: key '{key}': "), msg
    for w in words:
        assert w in msg, (w, msg)


def test_file_names_in_subfolders_of_the_part_folders_are_fine(tmp_path):
    p = load_part(_write(tmp_path, PART.replace('"region_03.jpg"', '"v2/./region_03.jpg"').replace('"region_01.png"', '"set_b/region_01.png"')))
    assert p.region(3).calibration == tmp_path / "calibration" / "part_1" / "v2" / "region_03.jpg"
    assert p.region(1).mask.path == tmp_path / "masks" / "part_1" / "set_b" / "region_01.png"


def test_regions_without_calibration_or_mask_yet_load_and_say_what_is_missing(tmp_path):
    # A part built step by step (issue 13): regions are added before their images and masks exist.
    text = PART.replace('calibration = "region_03.jpg"\n', "").replace('mask = "region_01.png"\n', "")
    text += "\n[[region]]\nid = 5\n"
    path = _write(tmp_path, text)
    p = load_part(path)
    r1, r3, r5 = p.regions
    assert r1.calibration == path.parent / "region_01.jpg" and r1.mask is None and r1.missing == ("mask",)
    assert r3.calibration is None and r3.mask.kind == "rect" and r3.missing == ("calibration",)
    assert r5.missing == ("calibration", "mask") and not r5.ready
    assert p.ready_regions() == ()
    assert p.not_ready(1) == (
        f"{path}: key 'region[1] (id 1).mask': not set yet; "
        "draw the region's mask (imgpipe ui) or set mask = \"<file>.png\" | {rect|circle|polygon = ...}"
    )
    assert p.not_ready(3).startswith(f"{path}: key 'region[2] (id 3).calibration': not set yet; name the region's calibration image")
    assert "calibration/part_1/" in p.not_ready(3)
    assert p.not_ready(5).startswith(f"{path}: key 'region[3] (id 5).calibration': not set yet (and mask); ")
    # where calibrate writes an image the region does not name yet: the workspace's default name
    assert p.calibration_target(3) == path.parent / "region_03.jpg" and p.calibration_target(5) == path.parent / "region_05.jpg"
    assert p.calibration_target(1) == r1.calibration
    full = load_part(_write(tmp_path, PART))
    assert [r.id for r in full.ready_regions()] == [1, 3] and full.not_ready(3) is None


def _jpeg(path, size):
    import cv2
    import numpy as np

    path.parent.mkdir(parents=True, exist_ok=True)
    cv2.imwrite(str(path), np.full((size[1], size[0], 3), 128, np.uint8))


@pytest.mark.parametrize(
    "mask, words",
    [
        ("{rect = [400, 10, 20, 20]}", ["the rect lies outside the 400x300 px calibration image region_03.jpg", "0..399 x 0..299", "got {rect = [400, 10, 20, 20]}"]),
        ("{rect = [-30, 10, 30, 20]}", ["the rect lies outside"]),
        ("{circle = [-100, -100, 20]}", ["the circle lies outside", "got {circle = [-100, -100, 20]}"]),
        ("{polygon = [[500, 0], [600, 0], [550, 80]]}", ["the polygon lies outside"]),
    ],
)
def test_masks_outside_the_calibration_image_are_caught_when_the_part_loads(tmp_path, mask, words):
    # issue 14 item 11: processing found these per shot (exit 1); now the part does not load (exit 2)
    path = _write(tmp_path, PART.replace("{rect = [10, 20, 300, 200]}", mask))
    _jpeg(path.parent / "region_03.jpg", (400, 300))
    msg = _error(load_part, path)
    assert msg.startswith(f"{path}: key '{R3}.mask': "), msg
    for w in words:
        assert w in msg, (w, msg)


def test_masks_that_keep_some_pixels_or_have_no_image_yet_load(tmp_path):
    from imgpipe.core.masks import rasterize

    path = _write(tmp_path, PART.replace("{rect = [10, 20, 300, 200]}", "{circle = [-10, -10, 12]}"))
    assert load_part(path).region(3).mask.circle == (-10, -10, 12)  # no calibration image yet: not checked
    _jpeg(path.parent / "region_03.jpg", (400, 300))
    assert "circle lies outside" in _error(load_part, path)  # 14.1 px from pixel (0, 0): no pixel kept
    path.write_text(PART.replace("{rect = [10, 20, 300, 200]}", "{circle = [-10, -10, 16]}"))
    spec = load_part(path).region(3).mask  # a few corner pixels are inside: clipped, as processing does
    assert 0 < rasterize(spec, (400, 300)).sum() < 20
    path.write_text(PART.replace("{rect = [10, 20, 300, 200]}", "{rect = [390, 290, 500, 500]}"))
    assert load_part(path).region(3).mask.rect == (390, 290, 500, 500)


def test_the_size_comes_from_the_header_even_past_a_megabyte_of_app_segments(tmp_path):
    # the check reads only the file's head; a frame header past it (e.g. long maker notes) still counts
    path = _write(tmp_path, PART.replace("{rect = [10, 20, 300, 200]}", "{rect = [400, 10, 20, 20]}"))
    cal = path.parent / "region_03.jpg"
    _jpeg(cal, (400, 300))
    jpg = cal.read_bytes()
    app = b"\xff\xe9" + (65535).to_bytes(2, "big") + bytes(65533)
    cal.write_bytes(jpg[:2] + app * 20 + jpg[2:])  # 1.3 MB of APP9 segments before the frame header
    assert "outside the 400x300 px calibration image" in _error(load_part, path)


def test_process_exits_2_on_a_mask_outside_the_image(tmp_path):
    import shutil
    import subprocess
    import sys
    from pathlib import Path

    ws = tmp_path / "ws"
    shutil.copytree(Path(__file__).resolve().parents[2] / "fixtures" / "workspace", ws)
    toml = ws / "calibration" / "part_1" / "part.toml"
    toml.write_text(toml.read_text().replace("rect = [156, 125, 1248, 780]", "rect = [1600, 125, 1248, 780]"))
    r = subprocess.run([sys.executable, "-m", "imgpipe", "process", str(ws / "capture/part_1/fixture"), "-w", str(ws)],
                       capture_output=True, text=True, timeout=300)
    assert r.returncode == 2, (r.returncode, r.stderr)
    assert "key 'region[1] (id 1).mask': the rect lies outside the 1560x1040 px calibration image" in r.stderr
    assert "Traceback" not in r.stderr and not (ws / "dataset").exists()


def test_missing_and_unparsable_part_toml(tmp_path):
    missing = tmp_path / "calibration" / "part_4" / "part.toml"
    msg = _error(load_part, missing)
    assert "not found" in msg and "--workspace" in msg
    bad = _write(tmp_path, PART.replace("model = \"affine\"", "model = affine"))
    msg = _error(load_part, bad)
    assert "not valid TOML" in msg and "line 11" in msg and "fix the syntax" in msg
    binary = _write(tmp_path, "")
    binary.write_bytes(b"\xff\xfe\x00garbage")
    assert "UTF-8" in _error(load_part, binary)
    folder = tmp_path / "calibration" / "part_5" / "part.toml"
    folder.mkdir(parents=True)
    assert "is a folder" in _error(load_part, folder)


def test_several_errors_are_counted_with_their_keys(tmp_path):
    text = PART.replace("max_rotation_deg = 5.0", "max_rotation_deg = -1").replace('model = "affine"', 'model = "x"')
    msg = _error(load_part, _write(tmp_path, text))
    # pydantic reports in field order; the rest are listed by key.
    assert "key 'processing.model'" in msg and "(+1 more: processing.limits.max_rotation_deg)" in msg


def test_a_typo_is_not_also_reported_as_missing(tmp_path):
    msg = _error(load_part, _write(tmp_path, BAD_PARTS["typo region key"][0](PART)))
    assert "more" not in msg


def test_part_outside_a_part_folder_skips_folder_check(tmp_path):
    p = tmp_path / "elsewhere.toml"
    p.write_text(PART.replace("id = 1\nname", "id = 7\nname"))
    assert load_part(p, masks_dir=tmp_path / "m").id == 7


def test_loc_rendering():
    doc = {"part": {"id": 1}, "region": [{"id": 1}, {"id": 3}]}
    assert toml_key(("processing", "limits", "max_shift_px"), doc) == "processing.limits.max_shift_px"
    assert toml_key(("regions", 1, "mask", "rect", 2), doc) == "region[2] (id 3).mask.rect[3]"
    assert toml_key(("regions", 0, "mask", "path"), doc) == "region[1] (id 1).mask"
    assert toml_key(("regions", 5, "id"), doc) == "region[6] (id ?).id"
    assert toml_key(("id",), doc) == "part.id"
    assert toml_key(("pose", "position_mm", 0), doc) == "part.pose.position_mm[1]"
    assert toml_key((), doc) == "(top level)"
    cell = {"camera": "sim"}
    assert toml_key(("sim_camera", "faults", "usb", 0), cell) == "sim_camera.faults.usb[1]"
    assert toml_key(("daemon", "tagged-union", "port"), cell) == "daemon.port"


def test_loc_skips_pydantic_tags():
    doc = {"part": {"id": 1}, "region": [{"id": 4}]}
    assert toml_key(("regions", 0, "function-after[_check(), MaskSpec]", "rect"), doc) == "region[1] (id 4).rect"


# --------------------------------------------------------------------------- cell.toml

CELL = 'camera = "sim"\nrobot = "sim"\n\n[motion]\nspeed_rad_s = 0.2\n'


@pytest.mark.parametrize(
    "text, key, words",
    [
        ('camera = "gphoto"\nrobot = "sim"\n', "camera", ["'sim' or 'gphoto2'", 'got "gphoto"', "did you mean 'gphoto2'"]),
        ('camera = "sim"\nrobot = "ur-rtde"\n', "robot", ["'sim' or 'ur_rtde'", "did you mean 'ur_rtde'"]),
        ('camera = "sim"\nrobot = "ur_rtde"\n', "ur_rtde.host", ["missing", 'host = "<robot IP>"']),
        ('camera = "sim"\nrobot = "ur_rtde"\n[ur_rtde]\nhost = ""\n', "ur_rtde.host", ["robot IP"]),
        ('robot = "sim"\n', "camera", ["missing", "'sim' or 'gphoto2'"]),
        (CELL + "[sim_camra]\nseed = 1\n", "sim_camra", ["did you mean 'sim_camera'"]),
        (CELL + "[daemon]\nprot = 5077\n", "daemon.prot", ["did you mean 'port'"]),
        (CELL + "[daemon]\nport = 70000\n", "daemon.port", ["<= 65535", "got 70000"]),
        (CELL.replace("0.2", "5"), "motion.speed_rad_s", ["<= 3.14", "got 5"]),
        (CELL.replace("0.2", "true"), "motion.speed_rad_s", ["a number"]),
        # issue 14 item 6: finite, and in a range the cell can live with
        (CELL + "settle_s = inf\n", "motion.settle_s", ["expected a finite number", "got inf"]),
        (CELL + "settle_s = 1e6\n", "motion.settle_s", ["<= 60", "got 1000000.0"]),
        (CELL + "[sim_camera]\ndelay_s = inf\n", "sim_camera.delay_s", ["a finite number", "got inf"]),
        (CELL + "[sim_camera]\nwidth = 100000\n", "sim_camera.width", ["an integer >= 64 and <= 12480", "got 100000"]),
        (CELL + "[sim_camera]\nheight = 100000\n", "sim_camera.height", ["<= 8320", "got 100000"]),
        (CELL + "[sim_robot]\nrepeatability_mm = [1, nan, 1]\n", "sim_robot.repeatability_mm", ["finite numbers", "got [1, nan, 1]"]),
        (CELL + "[sim_robot]\nrepeatability_deg = [0.1, 0.1, 90]\n", "sim_robot.repeatability_deg", ["<= 10"]),
        (CELL + "[gphoto2]\nevent_timeout_s = 1e9\n", "gphoto2.event_timeout_s", ["<= 600"]),
        (CELL + "tcp_offset = [0, 0, 150, 0, 0, 0]\n", "motion.tcp_offset", ["within +-2 m"]),
        (CELL + "[daemon]\nbackoff_s = nan\n", "daemon.backoff_s", ["a finite number", "got nan"]),
        (CELL + "[part_pose]\nrotvec_rad = [0, 0, inf]\n", "part_pose.rotvec_rad", ["finite numbers"]),
        # issue 14 item 13: an unknown sim fault is a keyed error, not a traceback from the camera
        (CELL + "[sim_camera]\nfaults = {bussy = [2]}\n", "sim_camera.faults", ["unknown fault 'bussy'", "busy, usb_reset, timeout", "got {bussy = [2]}"]),
        (CELL + "[sim_camera]\nfaults = {busy = [-1]}\n", "sim_camera.faults", ["0-based shot indices >= 0"]),
        (CELL + "[sim_robot]\nfaults = {protective_stop = [-2]}\n", "sim_robot.faults", ["0-based move indices >= 0"]),
    ],
)
def test_cell_errors(tmp_path, text, key, words):
    p = tmp_path / "cell.toml"
    p.write_text(text)
    msg = _error(load_cell, p)
    assert msg.startswith(f"{p}: key '{key}': "), msg
    for w in words:
        assert w in msg, (w, msg)


def test_every_sim_camera_fault_name_the_config_accepts_is_one_the_camera_injects(tmp_path):
    from imgpipe.camera import sim

    p = tmp_path / "cell.toml"
    p.write_text(CELL + "[sim_camera]\nfaults = {" + ", ".join(f"{k} = [{i}]" for i, k in enumerate(config.SIM_CAMERA_FAULTS)) + "}\n")
    cell = load_cell(p)
    assert set(cell.sim_camera.faults) == set(sim.FAULTS) == set(config.SIM_CAMERA_FAULTS)
    sim.SimCamera(cell.sim_camera)  # the camera takes each of them


def test_valid_cells(tmp_path):
    p = tmp_path / "cell.toml"
    p.write_text(CELL)
    c = load_cell(p)
    assert (c.camera, c.robot, c.motion.speed_rad_s, c.source) == ("sim", "sim", 0.2, p)
    p.write_text('camera = "gphoto2"\nrobot = "ur_rtde"\n[ur_rtde]\nhost = "192.168.0.10"\n')
    c = load_cell(p)
    assert c.ur_rtde.host == "192.168.0.10" and c.daemon.host == "127.0.0.1"
    assert "not found" in _error(load_cell, tmp_path / "nope.toml")


# --------------------------------------------------------------------------- edit_toml


def test_edit_toml_keeps_comments_and_layout(tmp_path):
    path = _write(tmp_path, PART)
    with edit_toml(path) as doc:
        doc["region"][1]["waypoint"] = [0.1, -1.2, 1.3, -1.4, -1.5, 0.6]
        doc["processing"]["limits"]["max_shift_px"] = 350
    text = path.read_text()
    old_lines, new_lines = PART.splitlines(), text.splitlines()
    # Every original line is still there, in order, except the one value changed...
    assert [ln for ln in old_lines if ln != "max_shift_px = 300"] == [ln for ln in new_lines if ln not in ("max_shift_px = 350",) and "waypoint = [0.1" not in ln]
    # ... including comments and the inline tables.
    assert "# Bracket, left side" in text and "# numbers are accepted" in text and "mask = {rect = [10, 20, 300, 200]}" in text
    p = load_part(path)
    assert p.region(3).waypoint == (0.1, -1.2, 1.3, -1.4, -1.5, 0.6)
    assert p.limits_for(1).max_shift_px == 350


def test_edit_toml_is_atomic(tmp_path, monkeypatch):
    path = _write(tmp_path, PART)
    path.chmod(0o640)
    before = path.read_bytes()
    # An exception inside the block: nothing written.
    with pytest.raises(RuntimeError):
        with edit_toml(path) as doc:
            doc["part"]["name"] = "changed"
            raise RuntimeError("operator aborted")
    assert path.read_bytes() == before
    # A failure at the rename: the old file stays whole, no temporary file is left.
    real_replace = os.replace

    def boom(src, dst):
        raise OSError(5, "Input/output error")

    monkeypatch.setattr(os, "replace", boom)
    with pytest.raises(OSError):
        with edit_toml(path) as doc:
            doc["part"]["name"] = "changed"
    assert path.read_bytes() == before
    assert sorted(x.name for x in path.parent.iterdir()) == ["part.toml"]
    monkeypatch.setattr(os, "replace", real_replace)
    # A successful edit keeps the file's permissions.
    with edit_toml(path) as doc:
        doc["part"]["name"] = "changed"
    assert load_part(path).name == "changed" and path.stat().st_mode & 0o777 == 0o640


def test_edit_toml_without_change_does_not_rewrite(tmp_path):
    path = _write(tmp_path, PART)
    os.utime(path, ns=(10**18, 10**18))
    ino = path.stat().st_ino
    with edit_toml(path) as doc:
        assert doc["part"]["id"] == 1
    assert path.stat().st_mtime_ns == 10**18 and path.stat().st_ino == ino


def test_edit_toml_errors(tmp_path):
    msg = _error(lambda p: edit_toml(p).__enter__(), tmp_path / "missing.toml")
    assert "not found" in msg
    bad = tmp_path / "bad.toml"
    bad.write_text("a = [1,\n")
    assert "not valid TOML" in _error(lambda p: edit_toml(p).__enter__(), bad)


def test_joint_limit_constant():
    assert config.UR5E_JOINT_LIMIT_RAD == pytest.approx(2 * math.pi)


# --------------------------------------------------------------------------- the core's options


def test_part_settings_are_the_cores_own_dataclasses(tmp_path):
    from imgpipe.core import masks, qa, register

    p = load_part(_write(tmp_path, PART))
    # what config hands to the core is the core's type itself: no conversion, nothing to keep in step
    assert type(p.limits_for(3)) is register.Limits and type(p.qa) is qa.QAThresholds
    assert type(p.region(3).mask) is masks.MaskSpec and type(p.processing.limits) is register.Limits
    assert config.Limits is register.Limits and config.QAThresholds is qa.QAThresholds and config.MaskSpec is masks.MaskSpec
    assert p.limits_for(3) == register.Limits(max_rotation_deg=5.0, max_shift_px=900)
    assert config.jsonable(p.region(3).mask) == {"kind": "rect", "path": None, "rect": [10, 20, 300, 200], "circle": None, "polygon": None}
    assert config.jsonable(p.processing)["limits"]["max_shift_px"] == 300


def test_the_core_imports_nothing_from_the_edges():
    import ast
    from pathlib import Path

    import imgpipe.core

    core_dir = Path(imgpipe.core.__file__).parent
    seen = {}
    for f in sorted(core_dir.glob("*.py")):
        for node in ast.walk(ast.parse(f.read_text())):
            names = [a.name for a in node.names] if isinstance(node, ast.Import) else [node.module or ""] if isinstance(node, ast.ImportFrom) else []
            for n in names:
                if n.startswith("imgpipe"):
                    seen.setdefault(f.name, set()).add(n)
    assert seen, "the scan found no imgpipe import at all: it is not looking at the core"
    # the error vocabulary is shared by every layer, and itself imports nothing of imgpipe
    outside = {f: sorted(n for n in ns if not n.startswith("imgpipe.core") and n != "imgpipe.errors") for f, ns in seen.items()}
    assert all(not v for v in outside.values()), outside
    errors = Path(imgpipe.core.__file__).parent.parent / "errors.py"
    assert "import imgpipe" not in errors.read_text() and "from imgpipe" not in errors.read_text()


def test_requires_python_covers_the_standard_library_the_package_imports():
    # issue 14: requires-python said >=3.10 while config imports tomllib (new in 3.11)
    import ast
    import re
    import tomllib
    from pathlib import Path

    root = Path(__file__).resolve().parents[2]
    spec = tomllib.loads((root / "pyproject.toml").read_text())["project"]["requires-python"]
    m = re.fullmatch(r">=\s*3\.(\d+)", spec)
    assert m, spec
    minimum = (3, int(m.group(1)))
    added = {"tomllib": (3, 11), "zoneinfo": (3, 9), "graphlib": (3, 9)}  # stdlib modules newer than 3.8
    used = set()
    for f in (root / "imgpipe").rglob("*.py"):
        for node in ast.walk(ast.parse(f.read_text())):
            if isinstance(node, ast.Import):
                used |= {a.name.split(".")[0] for a in node.names}
            elif isinstance(node, ast.ImportFrom) and node.module and not node.level:
                used.add(node.module.split(".")[0])
    assert "tomllib" in used
    too_new = {mod: v for mod, v in added.items() if mod in used and v > minimum}
    assert not too_new, f"requires-python {spec} but the package imports {too_new}"

