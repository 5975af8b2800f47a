"""The gphoto2 backend's own logic, against a stand-in with python-gphoto2's API and a Canon widget tree.

The stand-in (tests/gphoto2_standin.py) behaves as libgphoto2 does (its
docstring names the source of each behaviour) and raises the real library's
error codes. Time is simulated, so backoff and event timeouts are checked
exactly and run instantly. ``-m hardware`` runs the real camera (skips when
none is attached).
"""

import fcntl
import hashlib
import os
import sys
import threading
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).parents[1]))  # the stand-ins live in tests/
import gphoto2_standin as standin  # noqa: E402

import gphoto2 as real_gp  # noqa: E402

from imgpipe.camera import CameraError  # noqa: E402
from imgpipe.camera.exif import exposure_problems  # noqa: E402
from imgpipe.camera import gphoto2 as backend  # noqa: E402
from imgpipe.camera.gphoto2 import PATHS, Gphoto2Camera, list_cameras  # noqa: E402
from imgpipe.config import CameraSettings, Gphoto2Options  # noqa: E402

PART = CameraSettings()  # F/22, 1/100 s, ISO 5000; the body's capture target (Internal RAM unless set)
CARD = CameraSettings(capturetarget="Memory card")
RAW_RAM = CameraSettings(imageformat="RAW + Large Fine JPEG", capturetarget="Internal RAM")


@pytest.fixture
def body():
    return standin.Body()


def make(body, **opts):
    o = {"backoff_s": 0.5, "event_timeout_s": 5.0, "retries": 4, **opts}
    return Gphoto2Camera(Gphoto2Options(**o), gp=standin.make_module(body), sleep=body.sleep, clock=body.clock)


@pytest.fixture
def cam(body):
    c = make(body)
    c.open()
    yield c
    c.close()


def test_standin_uses_the_real_error_codes():
    assert standin.GPhoto2Error is real_gp.GPhoto2Error
    e = standin.GPhoto2Error(real_gp.GP_ERROR_IO_USB_CLAIM)
    assert e.code == -53 and "claim" in str(e).lower()
    assert real_gp.GP_ERROR_CAMERA_BUSY == -110


# ---------------------------------------------------------------- connect


def test_standin_lists_the_model_as_the_real_library_names_it(body):
    # camlibs/ptp2/library.c models[] ("Canon:EOS 6d Mark II"), as the installed libgphoto2's abilities list has it.
    al = real_gp.CameraAbilitiesList()
    al.load()
    assert al[al.lookup_model(body.model)].model == body.model


def test_autodetect_and_pick_by_port_or_model(body):
    gp = standin.make_module(body)
    assert list_cameras(gp) == [(body.model, "usb:001,004")]
    # The body calls itself "Canon EOS 6D Mark II" (its status widget); a user may write that, or part of it.
    for opts in ({}, {"port": "usb:001,004"}, {"model": body.device_model}, {"model": "6d mark ii"}):
        c = make(body, **opts)
        c.open()
        assert (c.model, c.port) == (body.model, "usb:001,004")
        assert "413053001234" in c.describe()
        c.close()


def test_wrong_port_names_what_was_detected(body):
    c = make(body, port="usb:002,009")
    with pytest.raises(CameraError) as e:
        c.open()
    assert e.value.code == "not_found"
    assert "usb:001,004" in str(e.value) and body.model in str(e.value)


def test_no_camera(body):
    body.present = False
    with pytest.raises(CameraError) as e:
        make(body).open()
    assert e.value.code == "not_found" and "cable" in str(e.value)


def test_claimed_by_another_program_says_how_to_free_it(body):
    body.claimed_elsewhere = True
    with pytest.raises(CameraError) as e:
        make(body).open()
    msg = str(e.value)
    assert e.value.code == "claim"
    assert "another program holds the camera" in msg and "gvfs" in msg and "gvfs-gphoto2-volume-monitor" in msg
    assert body.calls["init"] == 1  # not retried: retrying cannot help


def test_io_error_at_init_says_how_to_fix_the_udev_permissions(body):
    # libgphoto2_port/libusb1/libusb1.c gp_libusb1_open: libusb_open's LIBUSB_ERROR_ACCESS (no permission on the
    # device node) falls through translate_libusb_error to GP_ERROR_IO, so -7 at init is a udev problem.
    body.fail("init", real_gp.GP_ERROR_IO, times=10)
    with pytest.raises(CameraError) as e:
        make(body).open()
    msg = str(e.value)
    assert e.value.code == "permission"
    assert "udev" in msg and "/dev/bus/usb/001/004" in msg and "persisted" not in msg
    assert body.calls["init"] < 1 + make(body).options.retries  # not the whole retry budget


# ---------------------------------------------------------------- exposure


def test_apply_sets_reads_back_and_reports(cam, body):
    wanted = {k: v for k, v in RAW_RAM.model_dump().items() if k in backend.WIDGETS}
    differ = sum(body.value(backend.WIDGETS[k]) != v for k, v in wanted.items())
    got = cam.apply_settings(RAW_RAM)
    assert (body.value("aperture"), body.value("shutterspeed"), body.value("iso")) == ("22", "1/100", "5000")
    assert body.value("imageformat") == "RAW + Large Fine JPEG" and body.value("capturetarget") == "Internal RAM"
    assert got == {"autoexposuremode": "Manual", "aperture": "22", "shutterspeed": "1/100", "iso": "5000",
                   "imageformat": "RAW + Large Fine JPEG", "capturetarget": "Internal RAM"}
    assert body.calls["set_single_config"] == differ  # only what differed was set
    assert body.calls["get_config"] == 0  # single-widget access only


def test_read_back_waits_for_the_property_change_events(cam, body):
    body.lag = True  # values appear only once libgphoto2 has read the body's events
    got = cam.apply_settings(RAW_RAM)
    assert (got["aperture"], got["shutterspeed"], got["iso"], got["capturetarget"]) == ("22", "1/100", "5000",
                                                                                        "Internal RAM")
    assert body.lagging == {}


def test_unchanged_values_are_not_rewritten(cam, body):
    cam.apply_settings(PART)
    n = body.calls["set_single_config"]
    cam.apply_settings(PART)
    assert body.calls["set_single_config"] == n


def test_refuses_when_mode_dial_is_not_manual(cam, body):
    body.widget("autoexposuremode")._value = "AV"
    iso = body.value("iso")
    with pytest.raises(CameraError) as e:
        cam.apply_settings(PART)
    assert e.value.code == "mode" and "'AV'" in str(e.value) and "Manual" in str(e.value)
    assert body.value("iso") == iso  # nothing touched


def test_silent_failure_is_caught_by_read_back(cam, body):
    body.sticky = {"iso"}  # the body answers OK and keeps its ISO
    with pytest.raises(CameraError) as e:
        cam.apply_settings(PART)
    assert e.value.code == "settings"
    assert f"iso: asked '5000', camera reports {body.value('iso')!r}" in str(e.value)
    with pytest.raises(CameraError) as e2:  # and it will not shoot
        cam.capture(Path("/nonexistent"), "x")
    assert e2.value.code == "settings"
    assert body.shots == 0


def test_value_outside_the_lens_range_is_refused(cam, body):
    with pytest.raises(CameraError) as e:
        cam.apply_settings(CameraSettings(aperture="1.4"))
    msg = str(e.value)
    assert e.value.code == "settings" and "'1.4' is not offered" in msg and "2.8" in msg and "32" in msg
    assert "Unknown value" not in msg
    assert body.value("aperture") == "5.6"


def test_choices_are_the_bodys_own_list(cam, body):
    # camlibs/ptp2/cameras/canon-eos6d-mark2.txt (/main/imgsettings/iso): this libgphoto2 has no name for ISO
    # 32000 and 40000 ("Unknown value 008b", "008d"), so a part asking for "32000" is refused, naming the rest.
    with pytest.raises(CameraError) as e:
        cam.apply_settings(CameraSettings(iso="32000"))
    msg = str(e.value)
    assert e.value.code == "settings" and "'32000' is not offered" in msg and "25600" in msg
    assert "Unknown value" not in msg


def test_label_outside_the_bodys_table_is_one_settings_line(cam, body):
    # config.c _put_Generic16Table: a label outside the table is "failed to find value %s in list", GP_ERROR (-1).
    # Here the list shrank (the lens changed) between reading the widget and setting it.
    def lens_swapped(name):
        if name == "aperture":
            body.widget("aperture")._choices = [c for c in standin.APERTURE_EF100_MACRO if float(c) <= 16]

    body.before_set = lens_swapped
    with pytest.raises(CameraError) as e:
        cam.apply_settings(PART)
    msg = str(e.value)
    assert e.value.code == "settings" and "aperture = '22'" in msg and "-1" in msg
    assert "\n" not in msg


def test_exposure_widgets_show_paths_types_and_choices(cam, body):
    w = cam.exposure_widgets()
    assert {k: v["path"] for k, v in w.items()} == PATHS
    assert w["iso"]["type"] == "RADIO" and w["iso"]["choices"] == standin.ISO
    assert w["autoexposuremode"]["value"] == "Manual"
    assert w["shutterspeed"]["choices"] == standin.SHUTTER


# ---------------------------------------------------------------- capture


def _check_files(shot, body, names, shot_no=None):
    assert [f.path.name for f in shot.files] == names
    for f in shot.files:
        data = f.path.read_bytes()
        assert f.sha256 == hashlib.sha256(data).hexdigest() and f.size == len(data)
        if shot_no is None:
            assert data in body.produced.values()  # byte for byte what the body produced
        else:
            assert data == body.produced[(shot_no, f.path.suffix[1:])]


def test_jpeg_to_card_downloaded_intact_and_card_copy_freed(cam, body, tmp_path):
    cam.apply_settings(CARD)
    shot = cam.capture(tmp_path, "region_01")
    _check_files(shot, body, ["region_01.jpg"], shot_no=1)
    assert (shot.exif["aperture"], shot.exif["shutterspeed"], shot.exif["iso"]) == ("22", "1/100", "5000")
    assert exposure_problems(shot.exif, PART) == []
    assert shot.settings["iso"] == "5000" and shot.retries == 0
    assert dict(body.storage[standin.CARD_FOLDER]) == {}
    assert list(tmp_path.glob(".*.tmp")) == []


def test_keep_card_copy_when_configured(body, tmp_path):
    c = make(body, delete_after_download=False)
    c.apply_settings(CARD)
    c.capture(tmp_path, "a")
    assert list(body.storage[standin.CARD_FOLDER]) == ["IMG_0001.JPG"]


def test_raw_plus_jpeg_in_ram_keeps_both_and_frees_the_body(cam, body, tmp_path):
    cam.apply_settings(RAW_RAM)
    for k in (1, 2, 3):  # a RAM-target body stays busy until every file was fetched
        shot = cam.capture(tmp_path, f"region_{k:02d}")
        _check_files(shot, body, [f"region_{k:02d}.jpg", f"region_{k:02d}.cr2"], shot_no=k)
        assert shot.retries == 0
    assert body.ram == [] and body.cached_bytes() == 0
    assert body.calls["trigger_capture"] == 3


def test_ram_copies_are_freed_even_when_camera_copies_are_kept(body, tmp_path):
    # library.c delete_file_func: deleting a Canon capt* file is GP_OK without USB I/O and drops libgphoto2's
    # cached copy; skipped, the cache grows by a shot each time. PART sets no capture target: the body's default
    # is Internal RAM (library.c camera_trigger_capture: "the default is sdram").
    c = make(body, delete_after_download=False)
    c.apply_settings(PART.model_copy(update={"imageformat": "RAW + Large Fine JPEG"}))
    for k in (1, 2, 3):
        _check_files(c.capture(tmp_path, f"r{k}"), body, [f"r{k}.jpg", f"r{k}.cr2"], shot_no=k)
    assert body.cached_bytes() == 0
    assert dict(body.storage[standin.CARD_FOLDER]) == {}


def test_ram_copies_are_freed_when_the_shot_fails_to_save(cam, body, tmp_path):
    # The same cache (library.c camera_wait_for_event keeps each fetched file): a shot that fails after its
    # files were fetched must not leave them in this process.
    cam.apply_settings(RAW_RAM)
    body.fail("file_get", real_gp.GP_ERROR_NOT_SUPPORTED)
    with pytest.raises(CameraError):
        cam.capture(tmp_path, "region_01")
    assert body.cached_bytes() == 0


def test_event_timeout_counts_silence_not_the_ram_download(body, tmp_path):
    # library.c camera_wait_for_event (OBJECTTRANSFER): the whole file is fetched inside the wait that announces
    # it, so a 30 MB CR2 can take longer than the event timeout and still be on time.
    body.usb_rate = 20e6
    c = make(body, event_timeout_s=1.0)
    c.apply_settings(RAW_RAM)
    assert body.raw_size / body.usb_rate > c.options.event_timeout_s
    shot = c.capture(tmp_path, "region_01")
    _check_files(shot, body, ["region_01.jpg", "region_01.cr2"], shot_no=1)
    assert body.calls["trigger_capture"] == 1


def test_leftover_ram_files_are_freed_before_the_next_shot(cam, body, tmp_path):
    cam.apply_settings(RAW_RAM)
    body.fire()  # someone pressed the shutter: two files in RAM, the body is busy
    shot = cam.capture(tmp_path, "region_01")
    assert body.shots == 2
    _check_files(shot, body, ["region_01.jpg", "region_01.cr2"], shot_no=2)
    assert body.ram == [] and body.cached_bytes() == 0


def test_busy_is_retried_with_exponential_backoff(cam, body, tmp_path):
    cam.apply_settings(PART)
    body.fail("trigger_capture", real_gp.GP_ERROR_CAMERA_BUSY, times=3)
    body.sleeps.clear()
    shot = cam.capture(tmp_path, "region_01")
    assert body.sleeps == [0.5, 1.0, 2.0]
    assert shot.retries == 3 and body.shots == 1
    _check_files(shot, body, ["region_01.jpg"], shot_no=1)


def test_busy_for_too_long_gives_up(cam, body, tmp_path):
    cam.apply_settings(PART)
    body.fail("trigger_capture", real_gp.GP_ERROR_CAMERA_BUSY, times=10)
    with pytest.raises(CameraError) as e:
        cam.capture(tmp_path, "region_01")
    assert e.value.code == "busy" and "-110" in str(e.value)
    assert body.calls["trigger_capture"] == 5  # 1 + retries
    assert not list(tmp_path.iterdir())


@pytest.mark.parametrize("code", [real_gp.GP_ERROR_IO_READ, real_gp.GP_ERROR_IO])
def test_transient_usb_error_retried_without_reconnect(cam, body, tmp_path, code):
    cam.apply_settings(CARD)  # a card file is downloaded by file_get
    body.fail("file_get", code, times=2)
    shot = cam.capture(tmp_path, "region_01")
    assert cam.reconnects == 0 and body.calls["init"] == 1
    assert shot.retries == 2
    _check_files(shot, body, ["region_01.jpg"], shot_no=1)


@pytest.mark.parametrize("target, where, shots", [
    ("Internal RAM", "trigger_capture", 1),  # the trigger's transfer fails: no shot yet
    ("Internal RAM", "download", 2),  # the shot is lost inside wait_for_event: taken again
    ("Internal RAM", "file_get", 1),  # the file is already in libgphoto2's cache: no I/O, nothing lost
    ("Memory card", "file_get", 1),  # the file waits on the card: downloaded again on the new handle
])
def test_usb_reset_reconnects_and_reverifies(cam, body, tmp_path, target, where, shots):
    # ptp2/usb.c ptp_usb_getdata: the transfer under way fails with -7; libusb1.c translate_libusb_error: the old
    # handle answers -52 from then on. library.c camera_wait_for_event: a RAM capture is fetched inside the wait.
    cam.apply_settings(RAW_RAM.model_copy(update={"capturetarget": target}))
    body.reenumerate_polls = 2  # the body is invisible for two detections after the reset
    inits = body.calls["init"]
    if where == "download":
        body.fault_download("reset", at_mib=5)
    else:
        body.usb_reset_at(where)
    shot = cam.capture(tmp_path, "region_01")
    if where == "file_get" and target == "Internal RAM":
        assert cam.reconnects == 0  # nothing touched the dead handle yet
        shot = cam.capture(tmp_path, "region_01")
        shots += 1
    assert cam.reconnects == 1
    assert cam.port == "usb:001,005" == body.port  # re-detected on its new port
    assert body.calls["init"] == inits + 1
    assert body.shots == shots
    _check_files(shot, body, ["region_01.jpg", "region_01.cr2"], shot_no=shots)
    assert body.cached_bytes() == 0
    # the exposure was proven again on the new handle
    assert cam.read_settings()["iso"] == "5000"


def test_usb_reset_mid_ram_download_retakes_the_shot_promptly(cam, body, tmp_path):
    # library.c camera_wait_for_event: the OBJECTTRANSFER entry is off the queue before the 1 MiB partial reads,
    # so a failed read loses the file. ptp2/usb.c: that read answers -7; libusb1.c: the next request -52.
    cam.apply_settings(RAW_RAM)
    body.fault_download("reset", at_mib=3, skip=1)  # the JPEG's download, after the CR2 came whole
    shot = cam.capture(tmp_path, "region_01")
    assert body.answered == [("wait_for_event", real_gp.GP_ERROR_IO), ("trigger_capture", real_gp.GP_ERROR_IO_USB_FIND)]
    assert cam.reconnects == 1 and body.shots == 2
    _check_files(shot, body, ["region_01.jpg", "region_01.cr2"], shot_no=2)
    assert body.cached_bytes() == 0  # the lost shot's CR2 was freed too


@pytest.mark.parametrize("target", ["Memory card", "Internal RAM"])
def test_usb_reset_answered_with_io_errors_only_still_reconnects(cam, body, tmp_path, target):
    # ptp2/usb.c ptp_usb_sendreq (as read): a failed request write is PTP_ERROR_IO too, so a dead handle can answer
    # -7 to everything; that the body left its port (autodetect) tells the reset apart from line noise.
    body.dead_answer = real_gp.GP_ERROR_IO
    cam.apply_settings(RAW_RAM.model_copy(update={"capturetarget": target}))
    body.fault_download("reset", at_mib=2)
    shot = cam.capture(tmp_path, "region_01")
    assert {code for _, code in body.answered} == {real_gp.GP_ERROR_IO}
    assert cam.reconnects == 1 and cam.port == body.port
    _check_files(shot, body, ["region_01.jpg", "region_01.cr2"], shot_no=body.shots)


def test_io_fault_mid_ram_download_reconnects_when_the_body_stays_busy(cam, body, tmp_path):
    # library.c camera_wait_for_event: no transfer-complete after a failed read, so the body keeps the file and
    # camera_trigger_canon_eos_capture answers busy (camerastatus 1); a new session frees it.
    cam.apply_settings(RAW_RAM)
    body.fault_download(real_gp.GP_ERROR_IO, at_mib=7)
    shot = cam.capture(tmp_path, "region_01")
    busy = [a for a in body.answered if a == ("trigger_capture", real_gp.GP_ERROR_CAMERA_BUSY)]
    assert 0 < len(busy) < cam.options.retries  # not the whole busy budget before reconnecting
    assert cam.reconnects == 1 and body.shots == 2 and cam.port == "usb:001,004"
    _check_files(shot, body, ["region_01.jpg", "region_01.cr2"], shot_no=2)


def test_io_error_at_init_while_reconnecting_is_waited_out(cam, body, tmp_path):
    # After a re-enumeration the new device node can exist before udev has applied its rule: the -7 that
    # libusb1.c gp_libusb1_open answers then is retried with the reconnect, not reported as a permission problem.
    cam.apply_settings(PART)
    body.usb_reset_at("trigger_capture")
    body.fail("init", real_gp.GP_ERROR_IO, times=2)
    shot = cam.capture(tmp_path, "region_01")
    assert cam.reconnects == 1 and cam.port == body.port
    _check_files(shot, body, ["region_01.jpg"], shot_no=1)


def test_usb_reset_with_the_port_pinned_finds_the_body_by_model(body, tmp_path):
    c = make(body, port="usb:001,004", model=body.model)
    c.apply_settings(PART)
    body.usb_reset_at("trigger_capture")
    shot = c.capture(tmp_path, "region_01")
    assert c.port == "usb:001,005"
    _check_files(shot, body, ["region_01.jpg"], shot_no=1)


def test_no_file_event_times_out_instead_of_hanging(cam, body, tmp_path):
    cam.apply_settings(PART)
    body.no_file_event = True
    t0 = body.now
    with pytest.raises(CameraError) as e:
        cam.capture(tmp_path, "region_01")
    assert e.value.code == "timeout" and "5 s" in str(e.value)
    assert 5.0 <= body.now - t0 <= 6.1  # waited the configured timeout (simulated clock), no longer


def test_autofocus_failure_at_the_trigger_says_set_the_lens_to_mf(cam, body, tmp_path):
    # library.c camera_trigger_canon_eos_capture: "Canon EOS Capture failed to release: Perhaps no focus?" -> GP_ERROR.
    cam.apply_settings(PART)
    body.focus_found = False
    with pytest.raises(CameraError) as e:
        cam.capture(tmp_path, "region_01")
    assert e.value.code == "focus" and "MF" in str(e.value) and "\n" not in str(e.value)
    assert body.calls["trigger_capture"] == 1 and body.shots == 0
    assert not list(tmp_path.iterdir())


def test_raw_only_shot_reads_the_exif_wherever_the_cr2_keeps_it(cam, body, tmp_path):
    # Where a 6D Mark II puts a CR2's EXIF IFD is not known (no freely licensed CR2 at hand): put it past the
    # first 128 KB; the exposure must still be read from the file.
    body.cr2_exif_at = 300_000
    cam.apply_settings(PART.model_copy(update={"imageformat": "RAW"}))
    shot = cam.capture(tmp_path, "region_01")
    _check_files(shot, body, ["region_01.cr2"], shot_no=1)
    assert exposure_problems(shot.exif, PART) == []


def test_standin_view_is_invalid_once_its_camerafile_is_gone():
    # python-gphoto2 README (get_data_and_size): the memoryview points into the CameraFile; once the file is deleted
    # or its data replaced, "you will probably get a segmentation fault". A view kept too long must fail here too.
    data = bytes(range(256)) * 64
    f = standin.CameraFile("capt0000.jpg", data)
    view = f.get_data_and_size()
    assert bytes(view) == data
    del f
    assert bytes(view) != data
    g = standin.CameraFile("capt0001.jpg", data)
    view = g.get_data_and_size()
    g.set_data_and_size(b"other")
    assert bytes(view) != data


def test_exif_records_the_exposure_actually_used(cam, body, tmp_path):
    cam.apply_settings(PART)
    body.exif_override = {"iso": "6400"}
    shot = cam.capture(tmp_path, "region_01")
    assert shot.exif["iso"] == "6400"
    problems = exposure_problems(shot.exif, PART)
    assert len(problems) == 1 and problems[0].startswith("iso")


def test_settings_changed_after_apply_refuses_to_shoot(cam, body, tmp_path):
    cam.apply_settings(PART)
    body.widget("autoexposuremode")._value = "TV"  # someone turned the dial
    with pytest.raises(CameraError) as e:
        cam.capture(tmp_path, "region_01")
    assert e.value.code == "settings" and "'TV'" in str(e.value)
    assert body.shots == 0


def test_capture_before_apply_refused(cam, body, tmp_path):
    with pytest.raises(CameraError) as e:
        cam.capture(tmp_path, "x")
    assert e.value.code == "settings" and body.shots == 0


# ---------------------------------------------------------------- the real thing


def _real_camera() -> Gphoto2Camera:
    try:
        cams = list_cameras(real_gp)
    except CameraError as e:
        pytest.skip(f"libgphoto2 cannot detect cameras here: {e}")
    if not cams:
        pytest.skip("no camera attached")
    return Gphoto2Camera(Gphoto2Options(), gp=real_gp)


@pytest.mark.hardware
def test_real_camera_shot(tmp_path):
    c = _real_camera()
    c.open()
    try:
        got = c.apply_settings(PART)
        assert (got["aperture"], got["shutterspeed"], got["iso"]) == ("22", "1/100", "5000")
        shot = c.capture(tmp_path, "hw")
    finally:
        c.close()
    data = shot.primary.path.read_bytes()
    assert hashlib.sha256(data).hexdigest() == shot.primary.sha256
    assert exposure_problems(shot.exif, PART) == []


#: linux/usbdevice_fs.h USBDEVFS_RESET = _IO('U', 20): what the 'usbreset' tool sends.
_USBDEVFS_RESET = (ord("U") << 8) | 20


@pytest.mark.hardware
def test_real_camera_usb_reset_mid_shot(tmp_path):
    """Resets the camera's USB device while a RAW+JPEG shot is fetched from its RAM; the shot must come whole.

    The reset fires IMGPIPE_HW_RESET_DELAY_S (default 0.8 s) after the trigger returned: about when the
    30 MB CR2 is on the wire over USB 2.0. Needs write access to the device node (as libgphoto2 has).
    """
    c = _real_camera()
    c.open()
    node = backend._device_node(c.port)
    try:
        fd = os.open(node, os.O_WRONLY)
    except OSError as e:
        c.close()
        pytest.skip(f"cannot open {node} to reset it: {e}")
    delay = float(os.environ.get("IMGPIPE_HW_RESET_DELAY_S", "0.8"))
    trigger = c._trigger

    timers = []

    def trigger_then_reset():
        c._trigger = trigger  # only the first shot
        trigger()
        timers.append(threading.Timer(delay, lambda: fcntl.ioctl(fd, _USBDEVFS_RESET, 0)))
        timers[-1].start()

    try:
        c.apply_settings(RAW_RAM)
        c._trigger = trigger_then_reset
        shot = c.capture(tmp_path, "hw_reset")
    finally:
        for t in timers:
            t.join()
        os.close(fd)
        c.close()
    assert [f.path.suffix for f in shot.files] == [".jpg", ".cr2"]
    for f in shot.files:
        assert hashlib.sha256(f.path.read_bytes()).hexdigest() == f.sha256
    assert exposure_problems(shot.exif, RAW_RAM) == []
