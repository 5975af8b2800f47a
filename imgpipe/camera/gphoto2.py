"""The real camera: a Canon EOS body (6D Mark II in the cell) over libgphoto2.

Driven through the ``gphoto2`` Python package (python-gphoto2), which is
passed in as a dependency so that tests can hand in a stand-in with the same
API shape (``tests/gphoto2_standin.py``).

Exposure uses single-widget get/set on the Canon EOS widgets
(``gphoto2 --list-all-config`` paths):

=================  ======================================  =========================
setting            widget                                  example choice
=================  ======================================  =========================
aperture           /main/capturesettings/aperture          "22"
shutterspeed       /main/capturesettings/shutterspeed      "1/100"
iso                /main/imgsettings/iso                   "5000"
imageformat        /main/imgsettings/imageformat           "RAW + Large Fine JPEG"
capturetarget      /main/settings/capturetarget            "Internal RAM"
(mode dial)        /main/capturesettings/autoexposuremode  "Manual"
=================  ======================================  =========================

Every value is read back after setting, once the body's property-change
events were processed (libgphoto2 learns new values from them): a Canon body
can accept a set and keep the old value (no lens, lens locked, value outside
the lens's range).
The mode dial is physical on the 6D Mark II: imgpipe reads it and refuses
to shoot unless it is on M.

Capture: trigger, wait for GP_EVENT_FILE_ADDED (two with RAW+JPEG), download
each file (temporary file, fsync, rename), then free the camera's copy.

Capture target "Internal RAM" (libgphoto2's default when none was set):
libgphoto2 fetches each file inside ``wait_for_event`` (1 MiB partial reads,
25-55 MB a shot over USB 2.0) and keeps it in its in-process filesystem;
``file_get`` only copies it from there. So the event timeout counts silence
between files, not the transfer; a fault during that wait loses the shot (its
event is gone, and the body stays busy without the transfer-complete), so the
shot is taken again, reconnecting first when the body stays busy. The cached
``capt*`` files are always freed (no USB I/O), even with
``delete_after_download = false``, or the cache would grow by a shot's size
each time. With "Memory card" the files stay on the card until downloaded,
and ``delete_after_download`` decides whether they are deleted there.

Faults: -110 (busy, I/O in progress) and transient USB errors are retried
with exponential backoff; a USB reset (the device re-enumerates; the transfer
under way fails with -7, then the old handle answers -52, "could not find the
USB device") closes, re-detects, re-opens and re-verifies the exposure; -53
(could not claim the USB device) is reported plainly: another program holds
the camera; -7 at ``init`` is what libgphoto2 answers when it may not open the
device node (udev permissions), and is reported so; -1 at the trigger is a
Canon autofocus failure ("Perhaps no focus?"): set the lens to MF.

EXIF: the exposure is read from the whole EXIF block of the file (a JPEG's
APP1 segment; a CR2's TIFF IFDs wherever they lie), not from a fixed prefix.
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any, Callable, Optional

from imgpipe.camera.base import CameraError, Shot, ShotFile, ShotView
from imgpipe.camera.exif import read_exposure
from imgpipe.camera.transfer import save_file
from imgpipe.config import CameraSettings, Gphoto2Options
from imgpipe.extras import missing_extra

__all__ = ["Gphoto2Camera", "WIDGETS", "MODE_WIDGET", "FOCUS_WIDGET", "MANUAL_FOCUS", "CLAIM_HELP", "UDEV_HELP",
           "list_cameras", "load_gphoto2"]

#: setting -> Canon EOS widget (single-config name; its full path in the comment).
WIDGETS = {
    "aperture": "aperture",  # /main/capturesettings/aperture
    "shutterspeed": "shutterspeed",  # /main/capturesettings/shutterspeed
    "iso": "iso",  # /main/imgsettings/iso
    "imageformat": "imageformat",  # /main/imgsettings/imageformat
    "capturetarget": "capturetarget",  # /main/settings/capturetarget
}
MODE_WIDGET = "autoexposuremode"  # /main/capturesettings/autoexposuremode
#: Full paths as ``gphoto2 --list-all-config`` prints them on Canon EOS bodies.
PATHS = {
    "aperture": "/main/capturesettings/aperture",
    "shutterspeed": "/main/capturesettings/shutterspeed",
    "iso": "/main/imgsettings/iso",
    "imageformat": "/main/imgsettings/imageformat",
    "capturetarget": "/main/settings/capturetarget",
    "autoexposuremode": "/main/capturesettings/autoexposuremode",
}
#: Newer libgphoto2 reports the physical dial here when autoexposuremode is absent.
MODE_WIDGET_DIAL = "autoexposuremodedial"
FOCUS_WIDGET = "focusmode"  # /main/capturesettings/focusmode
#: What the focus mode reads with the lens's switch on MF (config.c eos_focusmodes; older tables lack 0x0003).
MANUAL_FOCUS = ("Manual", "Unknown value 0003")
MANUAL = "Manual"
RAM_TARGET = "Internal RAM"
#: Busy answers to a trigger after a fault before the session is renewed (a reconnect): a RAM download that
#: failed never sent its transfer-complete, and the body stays busy until a new session.
_BUSY_AFTER_FAULT = 2
#: -7 answers to init before reporting a permission problem: a body that has just re-enumerated can
#: answer once before udev has applied its rule to the new device node.
_INIT_IO_RETRIES = 1
#: Read-backs after a set (each after processing the body's events) before a value counts as not taken.
_READBACK_TRIES = 3

CLAIM_HELP = (
    "could not claim the USB device (-53): another program holds the camera. On a desktop this is "
    "usually gvfs's gphoto2 volume monitor, which grabs every camera that is plugged in. Free it with "
    "'gio mount -s gphoto2' and 'systemctl --user stop gvfs-gphoto2-volume-monitor' (to stop it for good: "
    "'systemctl --user mask gvfs-gphoto2-volume-monitor'), close Shotwell/digiKam/darktable tethering and any "
    "other gphoto2 process or running 'imgpipe daemon', then try again"
)

UDEV_HELP = (
    "this user may not open the USB device node, which libgphoto2 reports as an I/O error (-7) at init. Install "
    "libgphoto2's udev rules (Debian/Ubuntu: package libgphoto2-6, /lib/udev/rules.d/60-libgphoto2-6.rules; "
    "elsewhere write them with 'print-camera-list udev-rules version 201 group plugdev mode 0660'), add this user "
    "to that group (plugdev), replug the camera and log in again; check with 'ls -l {node}'"
)


def load_gphoto2() -> Any:
    try:
        import gphoto2 as gp
    except ImportError as e:  # the 'camera' extra is not installed
        raise CameraError("not_found", str(missing_extra("camera", e, what="the gphoto2 camera backend"))) from None
    return gp


def list_cameras(gp: Any = None) -> list[tuple[str, str]]:
    """[(model, port)] of every camera libgphoto2 auto-detects, e.g. ("Canon EOS 6d Mark II", "usb:001,004")."""
    gp = gp or load_gphoto2()
    try:
        cl = gp.Camera.autodetect()
        return sorted((str(cl.get_name(i)), str(cl.get_value(i))) for i in range(cl.count()))
    except gp.GPhoto2Error as e:
        raise CameraError("usb", f"camera auto-detection failed: {e}") from None


class Gphoto2Camera:
    """A Canon EOS body over libgphoto2 (see module docstring)."""

    backend = "gphoto2"

    def __init__(
        self,
        options: Gphoto2Options = Gphoto2Options(),
        *,
        gp: Any = None,
        sleep: Callable[[float], None] = time.sleep,
        clock: Callable[[], float] = time.monotonic,
    ):
        self.options = options
        self.gp = gp or load_gphoto2()
        self._sleep = sleep
        self._clock = clock
        self._cam: Any = None
        self.model = ""
        self.port = ""
        self._applied: Optional[CameraSettings] = None
        #: Retries and reconnects of the shot in progress (reported in Shot.retries).
        self._retries = 0
        self.reconnects = 0
        self._reconnecting = False
        #: Files the body announced outside a shot (freed before the next one).
        self._stray: list[tuple[str, str]] = []
        #: A fault since the last whole shot: the body may stay busy until a new session.
        self._fault = False

    # ------------------------------------------------------------------ connection
    def _pick(self) -> tuple[str, str]:
        cams = list_cameras(self.gp)
        o = self.options
        if o.port:
            hits = [c for c in cams if c[1] == o.port]
            # After a USB reset the port number changes; the model still identifies the body.
            if not hits and o.model:
                hits = [c for c in cams if c[0].lower() == o.model.lower()]
            want = f"port {o.port!r}"
        elif o.model:
            hits = [c for c in cams if c[0].lower() == o.model.lower()] or [
                c for c in cams if o.model.lower() in c[0].lower()
            ]
            want = f"model {o.model!r}"
        else:
            hits, want = cams, "any camera"
        if not hits:
            seen = ", ".join(f"{n} at {a}" for n, a in cams) or "none"
            raise CameraError(
                "not_found",
                f"no camera found for {want} (detected: {seen}); check the USB cable, that the camera is on and "
                "not asleep (auto power off), and [gphoto2] model/port in cell.toml",
            )
        if len(hits) > 1:
            raise CameraError(
                "not_found",
                f"{len(hits)} cameras match {want}: " + ", ".join(f"{n} at {a}" for n, a in hits)
                + "; set [gphoto2] model or port in cell.toml",
            )
        return hits[0]

    def open(self) -> None:
        gp = self.gp
        name, addr = self._pick()
        cam = gp.Camera()
        try:
            ports = gp.PortInfoList()
            ports.load()
            cam.set_port_info(ports[ports.lookup_path(addr)])
            abilities = gp.CameraAbilitiesList()
            abilities.load()
            cam.set_abilities(abilities[abilities.lookup_model(name)])
            self._with_retries(cam.init, reconnect=False, io_retries=_INIT_IO_RETRIES)
        except gp.GPhoto2Error as e:
            if e.code == gp.GP_ERROR_IO:
                raise CameraError("permission", f"cannot open {name} at {addr}: "
                                                + UDEV_HELP.format(node=_device_node(addr))) from None
            raise self._error(e, f"cannot open {name} at {addr}") from None
        self._cam, self.model, self.port = cam, name, addr
        if self._applied is not None:  # re-opened (USB reset): prove the exposure again
            self.apply_settings(self._applied)

    def close(self) -> None:
        cam, self._cam = self._cam, None
        if cam is not None:
            try:
                cam.exit()
            except self.gp.GPhoto2Error:
                pass  # the device may already be gone (USB reset)

    def describe(self) -> str:
        serial = ""
        if self._cam is not None:
            try:
                serial = self._get("eosserialnumber").get_value()
            except (CameraError, self.gp.GPhoto2Error):
                serial = ""
        s = f" serial {serial}" if serial else ""
        return f"gphoto2 {self.model or '(not open)'} at {self.port or '?'}{s}"

    # ------------------------------------------------------------------ errors and retries
    def _error(self, e: Any, what: str) -> CameraError:
        gp = self.gp
        code = getattr(e, "code", None)
        if code == gp.GP_ERROR_IO_USB_CLAIM:
            return CameraError("claim", f"{what}: {CLAIM_HELP}")
        if code == gp.GP_ERROR_CAMERA_BUSY:
            return CameraError("busy", f"{what}: camera still busy (-110, I/O in progress) after "
                                       f"{self.options.retries} retries; is a card write or review stuck?")
        if code in _reset_codes(gp):
            return CameraError("usb", f"{what}: camera gone from USB ({e}); check the cable and power, it is "
                                      "re-detected on the next attempt")
        if code is not None and code in _transient(gp):
            return CameraError("usb", f"{what}: USB I/O error ({e}) persisted over {self.options.retries} retries")
        return CameraError("io", f"{what}: {e}")

    def _with_retries(self, fn: Callable[[], Any], *, reconnect: bool = True, busy_retries: Optional[int] = None,
                      io_retries: Optional[int] = None) -> Any:
        """Call one libgphoto2 operation with the retry policy of the module docstring.

        ``fn`` takes no arguments and looks the handle up on ``self._cam`` at
        each call, so that it reaches the new handle after a reconnect.
        ``busy_retries`` / ``io_retries`` cap the retries of -110 (busy) /
        of -7 (GP_ERROR_IO) below ``options.retries``; the last error is
        raised as it came.
        """
        gp = self.gp
        o = self.options
        attempt = busy = io = 0
        pending_reset = False
        while True:
            try:
                if pending_reset:
                    self._reconnect()
                    pending_reset = False
                return fn()
            except CameraError as e:
                # The body is still re-enumerating after a reset (or gone for good).
                if e.code == "claim" or attempt >= o.retries:
                    raise
            except gp.GPhoto2Error as e:
                code = e.code
                reset = code in _reset_codes(gp)
                if code == gp.GP_ERROR_CAMERA_BUSY:
                    busy += 1
                    retry = busy_retries is None or busy <= busy_retries
                elif code == gp.GP_ERROR_IO:
                    io += 1
                    retry = io_retries is None or io <= io_retries
                    # ptp2/usb.c makes every failed transfer -7, and some versions also the requests on a handle
                    # whose device re-enumerated: a second -7 in a row asks autodetect whether it is still there.
                    if retry and io >= 2 and reconnect and not self._reconnecting and not self._still_there():
                        reset = True
                elif code in _transient(gp):
                    retry = True
                else:
                    retry = reset and reconnect and not self._reconnecting
                if not retry or attempt >= o.retries:
                    raise
                pending_reset = reset
            self._sleep(o.backoff_s * (2**attempt))
            attempt += 1
            self._retries += 1

    def _still_there(self) -> bool:
        """Whether autodetect still lists the body on the port it was opened on (True when it cannot tell)."""
        try:
            return any(port == self.port for _, port in list_cameras(self.gp))
        except CameraError:
            return True

    def _reconnect(self) -> None:
        self._reconnecting = True
        try:
            self.close()
            self.open()
            self.reconnects += 1
        finally:
            self._reconnecting = False

    def _need_open(self) -> Any:
        if self._cam is None:
            self.open()
        return self._cam

    # ------------------------------------------------------------------ exposure
    def _get(self, name: str) -> Any:
        self._need_open()
        return self._with_retries(lambda: self._cam.get_single_config(name))

    def _mode(self) -> str:
        gp = self.gp
        for name in (MODE_WIDGET, MODE_WIDGET_DIAL):
            try:
                return str(self._get(name).get_value())
            except gp.GPhoto2Error as e:
                if e.code not in (gp.GP_ERROR_BAD_PARAMETERS, gp.GP_ERROR_NOT_SUPPORTED):
                    raise self._error(e, f"reading {name}") from None
        raise CameraError("mode", f"{self.model}: no {MODE_WIDGET} widget; cannot prove the body is in Manual mode")

    def exposure_widgets(self) -> dict[str, dict[str, Any]]:
        """The exposure widgets as the body reports them: path, label, type, value, choices."""
        gp = self.gp
        out: dict[str, dict[str, Any]] = {}
        types = {getattr(gp, k): k.removeprefix("GP_WIDGET_") for k in dir(gp) if k.startswith("GP_WIDGET_")}
        for key, name in {**WIDGETS, "autoexposuremode": MODE_WIDGET}.items():
            try:
                w = self._get(name)
            except gp.GPhoto2Error as e:
                out[key] = {"path": PATHS[key], "error": str(e)}
                continue
            t = w.get_type()
            choices = list(w.get_choices()) if t in (gp.GP_WIDGET_RADIO, gp.GP_WIDGET_MENU) else None
            out[key] = {"path": PATHS[key], "label": w.get_label(), "type": types.get(t, str(t)),
                        "value": w.get_value(), "choices": choices}
        return out

    def focus_mode(self) -> Optional[str]:
        """The body's focus mode (/main/capturesettings/focusmode), e.g. "One Shot"; None without the widget.

        A Canon EOS reports the lens's AF/MF switch here: MF reads "Manual" (config.c eos_focusmodes,
        0x0003), or "Unknown value 0003" from a libgphoto2 whose table lacks it.
        """
        gp = self.gp
        try:
            return str(self._get(FOCUS_WIDGET).get_value())
        except gp.GPhoto2Error as e:
            if e.code in (gp.GP_ERROR_BAD_PARAMETERS, gp.GP_ERROR_NOT_SUPPORTED):
                return None
            raise self._error(e, f"reading {FOCUS_WIDGET}") from None

    def available_shots(self) -> Optional[int]:
        """Shots the memory card still holds at the current image format (/main/status/availableshots); None unknown."""
        gp = self.gp
        try:
            return int(str(self._get("availableshots").get_value()).strip())
        except ValueError:
            return None
        except gp.GPhoto2Error as e:
            if e.code in (gp.GP_ERROR_BAD_PARAMETERS, gp.GP_ERROR_NOT_SUPPORTED):
                return None
            raise self._error(e, "reading availableshots") from None

    def read_settings(self) -> dict[str, str]:
        gp = self.gp
        out = {"autoexposuremode": self._mode()}
        for key, name in WIDGETS.items():
            try:
                out[key] = str(self._get(name).get_value())
            except gp.GPhoto2Error as e:
                if e.code not in (gp.GP_ERROR_BAD_PARAMETERS, gp.GP_ERROR_NOT_SUPPORTED):
                    raise self._error(e, f"reading {name}") from None
        return out

    def apply_settings(self, settings: CameraSettings) -> dict[str, str]:
        """Set the part's exposure widget by widget, read every one back, refuse if one did not take."""
        gp = self.gp
        self._need_open()
        mode = self._mode()
        if mode != MANUAL:
            raise CameraError(
                "mode",
                f"{self.model}: the mode dial is on {mode!r}, not Manual; turn it to M. imgpipe shoots only at the "
                f"part's fixed exposure (f/{settings.aperture}, {settings.shutterspeed} s, ISO {settings.iso})",
            )
        wanted = {k: v for k, v in settings.model_dump().items() if k in WIDGETS and v is not None}
        changed = False
        for key, value in wanted.items():
            name = WIDGETS[key]
            try:
                w = self._get(name)
            except gp.GPhoto2Error as e:
                raise self._error(e, f"reading {name}") from None
            if w.get_type() in (gp.GP_WIDGET_RADIO, gp.GP_WIDGET_MENU):
                choices = [str(c) for c in w.get_choices()]
                if value not in choices:
                    near = [c for c in choices if not c.startswith("Unknown value")]
                    raise CameraError(
                        "settings",
                        f"{self.model}: {key} = {value!r} is not offered (lens/body choices: {', '.join(near)}); "
                        "fix [camera] in part.toml or fit the lens the part was calibrated with",
                    )
            if str(w.get_value()) == value:
                continue
            w.set_value(value)
            try:
                self._with_retries(lambda: self._cam.set_single_config(name, w))
            except gp.GPhoto2Error as e:
                # config.c _put_Generic16Table: "failed to find value %s in list" -> GP_ERROR.
                if e.code == gp.GP_ERROR:
                    raise CameraError(
                        "settings",
                        f"{self.model}: libgphoto2 refused {key} = {value!r} (-1: not a label in its table for this "
                        "setting); list the choices again with 'imgpipe camera config' (was the lens changed?) and "
                        "fix [camera] in part.toml",
                    ) from None
                raise self._error(e, f"setting {key} = {value!r}") from None
            changed = True
        for attempt in range(_READBACK_TRIES if changed else 1):
            if changed:
                # Canon EOS: libgphoto2 learns the new values from the body's property-change events,
                # so read back only after the event queue was processed.
                self._stray += self._drain()
            got = self.read_settings()
            bad = [f"{k}: asked {v!r}, camera reports {got.get(k)!r}" for k, v in wanted.items() if got.get(k) != v]
            if not bad:
                break
            if attempt + 1 < _READBACK_TRIES and changed:
                self._sleep(0.2)
        if bad:
            raise CameraError(
                "settings",
                f"{self.model}: exposure did not take ({'; '.join(bad)}). Refusing to shoot. Check that a lens is "
                "attached and unlocked, the value is in its range, and the body is not in a menu or review",
            )
        self._applied = settings
        return got

    # ------------------------------------------------------------------ capture
    def _drain(self) -> list[tuple[str, str]]:
        """Empty the event queue; return files the camera announced outside a shot."""
        gp = self.gp
        stray = []
        for _ in range(100):
            t, data = self._with_retries(lambda: self._cam.wait_for_event(10))
            if t == gp.GP_EVENT_TIMEOUT:
                break
            if t == gp.GP_EVENT_FILE_ADDED:
                stray.append((data.folder, data.name))
        return stray

    def capture(self, dest_dir: Path, stem: str, *, view: Optional[ShotView] = None) -> Shot:
        gp = self.gp
        o = self.options
        dest_dir = Path(dest_dir)
        self._need_open()
        self._retries = 0
        if self._applied is None:
            raise CameraError("settings", "exposure not applied: call apply_settings(part.camera) before capture")
        before = self.read_settings()
        want = {k: v for k, v in self._applied.model_dump().items() if k in WIDGETS and v is not None}
        drift = [f"{k}: {v!r} -> {before.get(k)!r}" for k, v in want.items() if before.get(k) != v]
        if before.get("autoexposuremode") != MANUAL:
            drift.append(f"mode dial: Manual -> {before.get('autoexposuremode')!r}")
        if drift:
            raise CameraError("settings", f"{self.model}: exposure changed since it was applied ({'; '.join(drift)}); "
                                          "refusing to shoot. Set the body back (mode dial on M) and apply again")
        expected = 2 if "RAW +" in before.get("imageformat", "") else 1
        ram = before.get("capturetarget") == RAM_TARGET
        # Files left from an earlier interrupted shot keep a RAM-target body busy: free them first.
        stray, self._stray = self._stray + self._drain(), []
        for folder, name in stray:
            self._delete(folder, name, force=True)
        added = self._shoot(expected, ram)
        files: list[ShotFile] = []
        exif: dict[str, str] = {}
        for i, (folder, name) in enumerate(added):
            try:
                sf, got = self._download(dest_dir, stem, folder, name)
            except BaseException:
                for f, n in added[i:]:  # libgphoto2's RAM copies of this shot would stay in memory otherwise
                    if f == "/" and n.startswith("capt"):
                        try:
                            self._delete(f, n)
                        except (CameraError, gp.GPhoto2Error):
                            pass
                raise
            files.append(sf)
            if sf.path.suffix in (".jpg", ".jpeg") or not exif:
                exif = got or exif
            self._delete(folder, name)
        files.sort(key=lambda f: f.path.suffix.lower() not in (".jpg", ".jpeg"))
        self._fault = False
        return Shot(files=files, settings=before, exif=exif, retries=self._retries)

    def _shoot(self, expected: int, ram: bool) -> list[tuple[str, str]]:
        """Trigger and wait for the shot's ``expected`` files; [(folder, name)].

        To RAM, the files are fetched during the wait, and a fault there loses
        the shot: it is taken again (up to ``options.retries`` times).
        """
        o = self.options
        lost = 0
        while True:
            self._trigger()
            try:
                return self._wait_files(expected, ram)
            except _ShotLost as e:
                self._fault = True
                for folder, name in e.announced:  # the shot's other file is useless now: free libgphoto2's copy
                    self._delete(folder, name, force=True)
                if lost >= o.retries:
                    raise CameraError(
                        "usb",
                        f"{self.model}: the shot was lost {lost + 1} times while libgphoto2 fetched it from the "
                        f"camera's RAM (last: {e.error}); check the USB cable, hub and the camera's power, then "
                        "capture again",
                    ) from None
                lost += 1
                self._retries += 1

    def _trigger(self) -> None:
        gp = self.gp
        try:
            self._with_retries(lambda: self._cam.trigger_capture(),
                               busy_retries=_BUSY_AFTER_FAULT if self._fault else None)
            return
        except gp.GPhoto2Error as e:
            if e.code == gp.GP_ERROR:
                raise CameraError(
                    "focus",
                    f"{self.model}: the body did not release the shutter (libgphoto2 -1; Canon answers so when "
                    "autofocus finds nothing, 'Perhaps no focus?'); set the lens's focus switch to MF (AF cannot be "
                    "relied on over bare metal) and focus it for the part",
                ) from None
            if not (e.code == gp.GP_ERROR_CAMERA_BUSY and self._fault):
                raise self._error(e, "triggering the shot") from None
        # library.c camera_trigger_canon_eos_capture answers busy while the body's status is busy; after a RAM
        # download failed that lasts until a new session.
        self._reconnect()
        self._retries += 1
        self._fault = False
        try:
            self._with_retries(lambda: self._cam.trigger_capture())
        except gp.GPhoto2Error as e:
            raise self._error(e, "triggering the shot (after reconnecting to end the busy state)") from None

    def _wait_files(self, expected: int, ram: bool) -> list[tuple[str, str]]:
        gp = self.gp
        o = self.options
        added: list[tuple[str, str]] = []
        # The timeout counts silence: to RAM a 25-30 MB file is fetched inside the wait that announces it.
        deadline = self._clock() + o.event_timeout_s
        while len(added) < expected:
            left = deadline - self._clock()
            if left <= 0:
                what = "no new-file event" if not added else f"only {len(added)} of {expected} files (RAW+JPEG)"
                raise CameraError(
                    "timeout",
                    f"{self.model}: {what} within {o.event_timeout_s:g} s after the shutter; check that the lens is on "
                    "MF (AF may not lock on bare metal), the card is not full or locked, and the body is not asleep",
                )
            ms = int(min(left, 1.0) * 1000) or 1
            if ram:
                try:
                    t, data = self._cam.wait_for_event(ms)
                except gp.GPhoto2Error as e:
                    if e.code == gp.GP_ERROR_CAMERA_BUSY:  # no transfer was under way: nothing lost
                        self._sleep(o.backoff_s)
                        self._retries += 1
                        continue
                    raise _ShotLost(e, added) from None
            else:
                try:
                    t, data = self._with_retries(lambda: self._cam.wait_for_event(ms))
                except gp.GPhoto2Error as e:
                    raise self._error(e, "waiting for the new-file event") from None
            if t == gp.GP_EVENT_FILE_ADDED:
                added.append((data.folder, data.name))
                deadline = self._clock() + o.event_timeout_s
        return added

    def _download(self, dest_dir: Path, stem: str, folder: str, name: str) -> tuple[ShotFile, dict[str, str]]:
        """Save one camera file as ``dest_dir/<stem>.<ext>``; its ShotFile and EXIF exposure.

        The memoryview of ``get_data_and_size()`` points into the CameraFile's
        memory (python-gphoto2 README), so it is used and released while the
        CameraFile is still held here.
        """
        gp = self.gp
        ext = Path(name).suffix.lower() or ".bin"
        try:
            cf = self._with_retries(lambda: self._cam.file_get(folder, name, gp.GP_FILE_TYPE_NORMAL))
            data = memoryview(cf.get_data_and_size())
        except gp.GPhoto2Error as e:
            raise self._error(e, f"downloading {folder}/{name}") from None
        try:
            if not data:
                raise CameraError("io", f"{self.model}: {folder}/{name} downloaded as 0 bytes; re-shoot")
            if ext in (".jpg", ".jpeg") and not bytes(data[-4096:]).rstrip(b"\x00").endswith(b"\xff\xd9"):
                raise CameraError("io", f"{self.model}: {folder}/{name} arrived truncated (no JPEG end marker); "
                                        "re-shoot")
            sf = save_file(dest_dir / f"{stem}{ext}", data)
            return sf, read_exposure(data)
        finally:
            data.release()
            del cf

    def _delete(self, folder: str, name: str, *, force: bool = False) -> None:
        gp = self.gp
        # library.c delete_file_func: a Canon capt* file is libgphoto2's cached copy of a RAM capture; freeing it
        # costs no USB I/O, and keeping it costs a shot's size in this process each time.
        ram_copy = folder == "/" and name.startswith("capt")
        if not (ram_copy or self.options.delete_after_download or force):
            return
        try:
            self._with_retries(lambda: self._cam.file_delete(folder, name))
        except gp.GPhoto2Error as e:
            # RAM objects are freed by the download on some bodies; nothing left to delete is fine.
            if e.code not in (gp.GP_ERROR_FILE_NOT_FOUND, gp.GP_ERROR_NOT_SUPPORTED):
                raise self._error(e, f"freeing {folder}/{name} on the camera") from None


class _ShotLost(Exception):
    """A fault while libgphoto2 fetched a RAM capture: the shot is gone (``announced``: its files that came)."""

    def __init__(self, error: Any, announced: list[tuple[str, str]]):
        super().__init__(str(error))
        self.error = error
        self.announced = list(announced)


def _device_node(port: str) -> str:
    """The device node of a libgphoto2 USB port: "usb:001,004" -> "/dev/bus/usb/001/004"."""
    bus_dev = port.removeprefix("usb:").split(",")
    return f"/dev/bus/usb/{bus_dev[0]}/{bus_dev[1]}" if len(bus_dev) == 2 else "/dev/bus/usb"


def _transient(gp: Any) -> frozenset[int]:
    return frozenset({gp.GP_ERROR_IO, gp.GP_ERROR_IO_READ, gp.GP_ERROR_IO_WRITE, gp.GP_ERROR_IO_USB_CLEAR_HALT,
                      gp.GP_ERROR_TIMEOUT})


def _reset_codes(gp: Any) -> frozenset[int]:
    """What the old handle answers once the body re-enumerated (USB reset, cable glitch, power cycle)."""
    return frozenset({gp.GP_ERROR_IO_USB_FIND, gp.GP_ERROR_MODEL_NOT_FOUND, gp.GP_ERROR_IO_INIT})
