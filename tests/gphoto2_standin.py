"""A stand-in for the ``gphoto2`` module: python-gphoto2's API shape over a simulated Canon EOS 6D Mark II.

Used to test :mod:`imgpipe.camera.gphoto2` without a camera. Constants and the
exception class are the real module's (``gp.GPhoto2Error``, ``gp.GP_ERROR_*``,
``gp.GP_EVENT_*``, ``gp.GP_WIDGET_*``), so error codes match libgphoto2's.
What it does is built from libgphoto2's and python-gphoto2's sources, not from
imgpipe's assumptions (file and function named at each place):

* Names: autodetect lists the abilities name ``"Canon EOS 6d Mark II"``
  (camlibs/ptp2/library.c ``models[]``: ``"Canon:EOS 6d Mark II", 0x04a9, 0x32ca``;
  the installed libgphoto2 2.5.34 lists it so, and ``lookup_model`` ignores case);
  the body itself (status widget, EXIF) says ``"Canon EOS 6D Mark II"``.
* Widgets and choice lists: libgphoto2's shipped dump
  camlibs/ptp2/cameras/canon-eos6d-mark2.txt (ISO to 25600 and then
  "Unknown value 008b"/"008d", the image formats with "(S1 Fine)" labels, ...).
  The dump was taken in mode P, which lists no aperture or shutterspeed widget:
  those follow the body's 1/3-stop range (30 s .. 1/4000 s) and an EF 100 mm
  f/2.8L Macro (f/2.8 .. 32). A RADIO label outside the table answers -1 on
  set (config.c _put_Generic16Table: "failed to find value %s in list" ->
  GP_ERROR); here the table is the widget's choice list.
* Capture target: "Internal RAM" unless set (library.c camera_trigger_capture:
  "If there is no capturetarget set yet, the default is sdram").
* Capture to RAM (library.c camera_wait_for_event, Canon EOS branch,
  PTP_CANON_EOS_CHANGES_TYPE_OBJECTTRANSFER): ``wait_for_event`` takes the
  object's entry off the queue, names it ``capt%04d.cr2|jpg`` from a per-handle
  counter that starts at 0 on every ``init`` (camera_init callocs its
  private data), downloads the whole object in 1 MiB partial reads, sends
  transfer-complete (only then does the body's buffer free), caches the file
  in the handle's in-process filesystem and returns GP_EVENT_FILE_ADDED.
  ``file_get`` then only copies from that cache (no USB I/O).
  A fault during the download returns the error at once: the entry is gone,
  so the file is lost, and without transfer-complete the body stays busy:
  ``trigger_capture`` answers -110 (camera_trigger_canon_eos_capture:
  ``eos_camerastatus == 1`` -> GP_ERROR_CAMERA_BUSY) until a new session.
  That function also reads and discards every queued event before the
  release, so a file announced but not fetched before a trigger is lost too.
* Capture to card: GP_EVENT_FILE_ADDED names the card file; ``file_get``
  downloads it (get_file_func: 1 MiB GetPartialObject blobs).
* Deleting a ``capt*`` file costs no USB I/O and drops the cached copy
  (library.c delete_file_func returns GP_OK for Canon ``capt*`` names; the
  filesystem layer then forgets the file). ``exit`` drops the whole cache
  (gphoto2-camera.c gp_camera_exit: gp_filesystem_reset).
* USB errors come in order: a read that fails mid-transfer gives -7
  (ptp2/usb.c ptp_usb_getdata: any failed read -> PTP_ERROR_IO ->
  GP_ERROR_IO); once the device is gone, the next request on the old handle
  gives -52 (libusb1.c translate_libusb_error: LIBUSB_ERROR_NO_DEVICE ->
  GP_ERROR_IO_USB_FIND). The ptp2/usb.c read for this also turns a failed
  request write into PTP_ERROR_IO, so a libgphoto2 can answer -7 there as
  well: ``body.dead_answer`` is what the old handle answers.
* ``CameraFile.get_data_and_size()`` returns a memoryview into the file's own
  memory, invalid once the CameraFile is freed or its data replaced
  (python-gphoto2 README: "you will probably get a segmentation fault").
  Here the memory is overwritten with 0xDD (freed-memory poison) at that
  moment, so code that keeps a view past its file reads garbage and fails.
* Autofocus failure at the trigger answers -1 (camera_trigger_canon_eos_capture:
  "Canon EOS Capture failed to release: Perhaps no focus?", GP_ERROR).

Assumed, not from the sources: a USB reset (re-enumeration) or a new PTP
session empties the body's RAM buffer; the USB bulk rate is ``usb_rate``
(25 MB/s, typical of USB 2.0 high speed).

Files are the sizes the 6D Mark II writes (CR2 about 30 MB, Large Fine JPEG
about 8 MB) and cheap to make: a shared random block, a real TIFF/CR2 or JPEG
head with the EXIF exposure, and a per-shot tail.

Time is simulated: ``wait_for_event`` without a pending event advances
``body.now`` by its timeout and returns GP_EVENT_TIMEOUT; a download advances
it by size / ``usb_rate``. Pass ``body.clock`` / ``body.sleep`` to the backend.

Faults:
  * ``body.fail(method, code, times)``: the next ``times`` calls of a Camera
    method raise ``GPhoto2Error(code)`` (e.g. -110 busy, -7 I/O).
  * ``body.usb_reset_at(method)``: the device resets during the next call of
    ``method``: it re-enumerates on a new port (usb:001,004 -> usb:001,005),
    that call answers -7 and every later call on the old handle -52;
    ``reenumerate_polls`` autodetects see no camera meanwhile. A call that does
    no USB I/O (``file_get`` of a cached RAM file) still succeeds.
  * ``body.fault_download(code, at_mib, skip=0)``: the next download (after
    ``skip`` good ones) fails at that 1 MiB block: ``code`` is raised (-7: the
    handle stays usable), or with ``code="reset"`` the device resets there
    (-7, then -52).
  * ``body.claimed_elsewhere = True``: ``init`` raises -53 (could not claim).
  * ``body.no_file_event = True``: the shutter fires but no file is announced.
  * ``body.focus_found = False``: autofocus finds nothing; the trigger answers -1.
  * ``body.sticky = {"iso"}``: setting that widget returns OK and changes nothing
    (the silent failure Canon bodies are known for).
  * ``body.exif_override = {"iso": "6400"}``: files record another exposure.
  * ``body.lag = True``: a set value shows only after the property-change
    event was read with ``wait_for_event`` (as libgphoto2 sees a Canon EOS).
  * ``body.cr2_exif_at``: byte offset of the CR2's EXIF IFD (None: right after IFD0).
  * ``body.before_set``: called with the widget name before a set is applied.
"""

from __future__ import annotations

import collections
import copy
import io
import struct
import types
from dataclasses import dataclass, field
from fractions import Fraction
from typing import Any, Callable, Optional

import cv2
import gphoto2 as _gp
import numpy as np

GPhoto2Error = _gp.GPhoto2Error

# --------------------------------------------------------------------------- widget tree

# camlibs/ptp2/cameras/canon-eos6d-mark2.txt, /main/imgsettings/iso.
ISO = ["Auto", "100", "125", "160", "200", "250", "320", "400", "500", "640", "800", "1000", "1250", "1600", "2000",
       "2500", "3200", "4000", "5000", "6400", "8000", "10000", "12800", "16000", "20000", "25600",
       "Unknown value 008b", "Unknown value 008d"]
# The same dump, /main/imgsettings/imageformat (note the two spaces in "Small Fine JPEG  (S1 Fine)").
IMAGEFORMAT = ["Large Fine JPEG", "Large Normal JPEG", "Medium Fine JPEG", "Medium Normal JPEG",
               "Small Fine JPEG  (S1 Fine)", "Small Normal JPEG (S1 Normal)", "Smaller JPEG (S2)",
               "RAW + Large Fine JPEG", "RAW + Large Normal JPEG", "RAW + Medium Fine JPEG", "RAW + Medium Normal JPEG",
               "RAW + Small Fine JPEG (S1 Fine)", "RAW + Small Normal JPEG (S1 Normal)", "RAW + Smaller JPEG (S2)",
               "mRAW + Large Fine JPEG", "mRAW + Large Normal JPEG", "mRAW + Medium Fine JPEG",
               "mRAW + Medium Normal JPEG", "mRAW + Small Fine JPEG (S1 Fine)", "mRAW + Small Normal JPEG (S1 Normal)",
               "mRAW + Smaller JPEG (S2)", "sRAW + Large Fine JPEG", "sRAW + Large Normal JPEG",
               "sRAW + Medium Fine JPEG", "sRAW + Medium Normal JPEG", "sRAW + Small Fine JPEG (S1 Fine)",
               "sRAW + Small Normal JPEG (S1 Normal)", "sRAW + Smaller JPEG (S2)", "RAW", "mRAW", "sRAW"]
# The same dump, /main/capturesettings/autoexposuremode.
AEMODE = ["P", "TV", "AV", "Manual", "Bulb", "A_DEP", "DEP", "Custom", "Lock", "Green", "Night Portrait", "Sports",
          "Portrait", "Landscape", "Closeup", "Flash Off"]
# Not in the dump (mode P): the EF 100 mm f/2.8L Macro's 1/3 stops and the body's 30 s .. 1/4000 s.
APERTURE_EF100_MACRO = ["2.8", "3.2", "3.5", "4", "4.5", "5", "5.6", "6.3", "7.1", "8", "9", "10", "11", "13", "14",
                        "16", "18", "20", "22", "25", "29", "32"]
SHUTTER = ["30", "25", "20", "15", "13", "10", "8", "6", "5", "4", "3.2", "2.5", "2", "1.6", "1.3", "1", "0.8", "0.6",
           "0.5", "0.4", "0.3", "1/4", "1/5", "1/6", "1/8", "1/10", "1/13", "1/15", "1/20", "1/25", "1/30", "1/40",
           "1/50", "1/60", "1/80", "1/100", "1/125", "1/160", "1/200", "1/250", "1/320", "1/400", "1/500", "1/640",
           "1/800", "1/1000", "1/1250", "1/1600", "1/2000", "1/2500", "1/3200", "1/4000"]

R, T, TOG, SEC, WIN, DATE, MENU = (_gp.GP_WIDGET_RADIO, _gp.GP_WIDGET_TEXT, _gp.GP_WIDGET_TOGGLE,
                                   _gp.GP_WIDGET_SECTION, _gp.GP_WIDGET_WINDOW, _gp.GP_WIDGET_DATE,
                                   _gp.GP_WIDGET_MENU)


class Widget:
    """python-gphoto2 CameraWidget shape: get_name/get_label/get_type/get_value/set_value/get_choices/..."""

    def __init__(self, name: str, label: str, wtype: int, value: Any = None, choices: Optional[list[str]] = None,
                 children: Optional[list["Widget"]] = None, readonly: bool = False):
        self._name, self._label, self._type, self._value = name, label, wtype, value
        self._choices = list(choices or [])
        self._children = list(children or [])
        self._readonly = readonly
        self._parent: Optional[Widget] = None
        self._changed = False
        for c in self._children:
            c._parent = self

    def get_name(self) -> str:
        return self._name

    def get_label(self) -> str:
        return self._label

    def get_type(self) -> int:
        return self._type

    def get_readonly(self) -> int:
        return int(self._readonly)

    def get_value(self) -> Any:
        if self._type in (SEC, WIN):
            raise GPhoto2Error(_gp.GP_ERROR_BAD_PARAMETERS)
        return self._value

    def set_value(self, value: Any) -> None:
        # Like libgphoto2, a RADIO widget stores any string; the camlib rejects it on set_config.
        if self._type in (SEC, WIN):
            raise GPhoto2Error(_gp.GP_ERROR_BAD_PARAMETERS)
        self._value = value
        self._changed = True

    def changed(self) -> int:
        return int(self._changed)

    def count_choices(self) -> int:
        return len(self._choices)

    def get_choice(self, i: int) -> str:
        if not 0 <= i < len(self._choices):
            raise GPhoto2Error(_gp.GP_ERROR_BAD_PARAMETERS)
        return self._choices[i]

    def get_choices(self):
        return iter(list(self._choices))

    def count_children(self) -> int:
        return len(self._children)

    def get_children(self):
        return iter(list(self._children))

    def get_child(self, i: int) -> "Widget":
        return self._children[i]

    def get_parent(self) -> "Widget":
        if self._parent is None:
            raise GPhoto2Error(_gp.GP_ERROR_BAD_PARAMETERS)
        return self._parent

    def get_child_by_name(self, name: str) -> "Widget":
        for c in self._children:
            if c._name == name:
                return c
            try:
                return c.get_child_by_name(name)
            except GPhoto2Error:
                pass
        raise GPhoto2Error(_gp.GP_ERROR_BAD_PARAMETERS)


def canon_6d_mark_ii_tree() -> Widget:
    """The widget tree of canon-eos6d-mark2.txt, in mode M with an EF 100 mm f/2.8L Macro (see module docstring)."""
    return Widget("main", "Camera and Driver Configuration", WIN, children=[
        Widget("actions", "Camera Actions", SEC, children=[
            Widget("uilock", "UI Lock", TOG, 2),
            Widget("syncdatetime", "Synchronize camera date and time with PC", TOG, 0),
            Widget("autofocusdrive", "Drive Canon DSLR Autofocus", TOG, 0),
            Widget("manualfocusdrive", "Drive Canon DSLR Manual focus", R, "None",
                   ["Near 1", "Near 2", "Near 3", "None", "Far 1", "Far 2", "Far 3"]),
            Widget("eoszoom", "Canon EOS Zoom", T, "0"),
            Widget("eoszoomposition", "Canon EOS Zoom Position", T, "0,0"),
            Widget("eosviewfinder", "Canon EOS Viewfinder", TOG, 2),
            Widget("eosremoterelease", "Canon EOS Remote Release", R, "None",
                   ["None", "Press Half", "Press Full", "Release Half", "Release Full", "Immediate", "Press 1",
                    "Press 2", "Press 3", "Release 1", "Release 2", "Release 3"]),
        ]),
        Widget("settings", "Camera Settings", SEC, children=[
            Widget("datetime", "Camera Date and Time", DATE, 946685000),
            Widget("output", "Camera Output", R, "Off",
                   ["Off", "TFT", "PC", "TFT + PC", "Setting 4", "Setting 5", "Setting 6", "Setting 7",
                    "Unknown value 0008", "Unknown value 0009", "Unknown value 000a", "Unknown value 000b"]),
            Widget("movierecordtarget", "Recording Destination", R, "Disabled", ["Disabled"]),
            Widget("evfmode", "EVF Mode", R, "1", ["1", "0"]),
            Widget("ownername", "Owner Name", T, ""),
            Widget("artist", "Artist", T, ""),
            Widget("copyright", "Copyright", T, ""),
            Widget("customfuncex", "Custom Functions Ex", T, "10,c189,d116,80000406,"),
            Widget("autopoweroff", "Auto Power Off", T, "60"),
            Widget("capturetarget", "Capture Target", R, "Internal RAM", ["Internal RAM", "Memory card"]),
            Widget("capture", "Capture", TOG, 0),
        ]),
        Widget("status", "Camera Status Information", SEC, children=[
            Widget("serialnumber", "Serial Number", T, "a1b2c3d4e5f60718293a4b5c6d7e8f90", readonly=True),
            Widget("manufacturer", "Camera Manufacturer", T, "Canon.Inc", readonly=True),
            Widget("cameramodel", "Camera Model", T, "Canon EOS 6D Mark II", readonly=True),
            Widget("deviceversion", "Device Version", T, "3-1.0.2", readonly=True),
            Widget("vendorextension", "Vendor Extension", T, "None", readonly=True),
            Widget("model", "Camera Model", T, "2147484678", readonly=True),
            Widget("batterylevel", "Battery Level", T, "100%", readonly=True),
            Widget("lensname", "Lens Name", T, "EF100mm f/2.8L Macro IS USM", readonly=True),
            Widget("eosserialnumber", "Serial Number", T, "413053001234", readonly=True),
            Widget("availableshots", "Available Shots", T, "178", readonly=True),
        ]),
        Widget("imgsettings", "Image Settings", SEC, children=[
            Widget("imageformat", "Image Format", R, "Large Fine JPEG", IMAGEFORMAT),
            Widget("imageformatsd", "Image Format SD", R, "Large Fine JPEG", IMAGEFORMAT),
            Widget("imageformatcf", "Image Format CF", R, "Large Fine JPEG", IMAGEFORMAT),
            Widget("iso", "ISO Speed", R, "Auto", ISO),
            Widget("whitebalance", "WhiteBalance", R, "Auto",
                   ["Auto", "Unknown value 0017", "Daylight", "Shadow", "Cloudy", "Tungsten", "Fluorescent", "Flash",
                    "Manual", "Color Temperature"]),
            Widget("colortemperature", "Color Temperature", T, "5200"),
            Widget("colorspace", "Color Space", R, "sRGB", ["sRGB", "AdobeRGB"]),
        ]),
        Widget("capturesettings", "Capture Settings", SEC, children=[
            Widget("exposurecompensation", "Exposure Compensation", R, "0",
                   ["-5", "-4.6", "-4.3", "-4", "-3.6", "-3.3", "-3", "-2.6", "-2.3", "-2", "-1.6", "-1.3", "-1.0",
                    "-0.6", "-0.3", "0", "0.3", "0.6", "1.0", "1.3", "1.6", "2", "2.3", "2.6", "3", "3.3", "3.6", "4",
                    "4.3", "4.6", "5"]),
            Widget("focusmode", "Focus Mode", R, "One Shot", ["One Shot", "AI Focus", "AI Servo"]),
            # The 6D Mark II mode dial is physical: the widget reports it, setting it fails.
            Widget("autoexposuremode", "Canon Auto Exposure Mode", R, "Manual", AEMODE),
            Widget("drivemode", "Drive Mode", R, "Single",
                   ["Single", "Continuous high speed", "Continuous low speed", "Single silent", "Continuous silent",
                    "Timer 10 sec", "Timer 2 sec", "Unknown value 0007"]),
            Widget("picturestyle", "Picture Style", R, "Auto",
                   ["Auto", "Standard", "Portrait", "Landscape", "Unknown value 0088", "Neutral", "Faithful",
                    "Monochrome", "User defined 1", "User defined 2", "User defined 3"]),
            Widget("aperture", "Aperture", R, "5.6", APERTURE_EF100_MACRO),
            Widget("shutterspeed", "Shutter Speed", R, "1/60", SHUTTER),
            Widget("meteringmode", "Metering Mode", R, "Evaluative",
                   ["Evaluative", "Partial", "Spot", "Center-weighted average"]),
            Widget("bracketmode", "Bracket Mode", T, "0"),
            Widget("aeb", "Auto Exposure Bracketing", R, "off",
                   ["off", "+/- 1/3", "+/- 2/3", "+/- 1", "+/- 1 1/3", "+/- 1 2/3", "+/- 2", "+/- 2 1/3",
                    "+/- 2 2/3", "+/- 3"]),
        ]),
    ])


# --------------------------------------------------------------------------- files the body writes

#: libgphoto2 reads RAM captures and large card files in 1 MiB GetPartialObject blocks
#: (library.c camera_wait_for_event and get_file_func: BLOBSIZE).
BLOB = 1 << 20
_BLOCK = np.random.default_rng(6).integers(0, 256, BLOB, dtype=np.uint8).tobytes()
_ASCII, _SHORT, _LONG, _RATIONAL = 2, 3, 4, 5
#: ISO labels this libgphoto2 has no name for (canon-eos6d-mark2.txt) -> the ISO the body records.
_UNNAMED_ISO = {"Unknown value 008b": 32000, "Unknown value 008d": 40000}


def _filler(n: int, seed: int) -> bytes:
    """``n`` bytes of sensor-like data: a shared random block repeated, and a random tail unique to ``seed``."""
    if n <= 0:
        return b""
    tail = np.random.default_rng(seed).integers(0, 256, min(n, 4096), dtype=np.uint8).tobytes()
    q, r = divmod(n - len(tail), BLOB)
    return b"".join([_BLOCK] * q + [_BLOCK[:r], tail])


def _rational(value: str) -> bytes:
    f = Fraction(str(value)).limit_denominator(100000)
    return struct.pack("<II", f.numerator, f.denominator)


def _ifd(entries: list[tuple[int, int, int, bytes]], at: int) -> bytes:
    """A little-endian TIFF IFD placed at byte ``at``: its entries, then the values longer than 4 bytes."""
    n = len(entries)
    data_at = at + 2 + 12 * n + 4
    head, extra = [struct.pack("<H", n)], b""
    for tag, typ, count, val in sorted(entries):
        if len(val) <= 4:
            head.append(struct.pack("<HHI", tag, typ, count) + val.ljust(4, b"\0"))
        else:
            head.append(struct.pack("<HHII", tag, typ, count, data_at + len(extra)))
            extra += val + b"\0" * (len(val) % 2)
    head.append(struct.pack("<I", 0))
    return b"".join(head) + extra


def _exif_app1(*, aperture: str, shutterspeed: str, iso: int, model: str) -> bytes:
    """The APP1 (EXIF) segment a Canon writes right after a JPEG's SOI."""
    from PIL import Image
    from PIL.TiffImagePlugin import IFDRational

    e = Image.Exif()
    e[0x010F] = "Canon"
    e[0x0110] = model
    ifd = e.get_ifd(0x8769)
    for tag, v in ((0x829D, aperture), (0x829A, shutterspeed)):
        f = Fraction(str(v)).limit_denominator(100000)
        ifd[tag] = IFDRational(f.numerator, f.denominator)
    ifd[0x8827] = iso
    payload = e.tobytes()
    return b"\xff\xe1" + struct.pack(">H", len(payload) + 2) + payload


@dataclass
class CameraFilePath:
    folder: str
    name: str


class CameraFile:
    """python-gphoto2's CameraFile: owns a copy of the file; get_data_and_size() is a view into that memory."""

    def __init__(self, name: str, data: bytes):
        self._name = name
        self._mem = bytearray(data)

    def get_name(self) -> str:
        return self._name

    def get_data_and_size(self) -> memoryview:
        return memoryview(self._mem)

    def set_data_and_size(self, data: bytes) -> None:
        self._free()
        self._mem = bytearray(data)

    def save(self, path: str) -> None:
        with open(path, "wb") as f:
            f.write(self._mem)

    def _free(self) -> None:
        # python-gphoto2 README (get_data_and_size): once the CameraFile is deleted or its data replaced, the
        # view is invalid. Overwrite the memory as a freed heap would, so a view kept too long reads garbage.
        try:
            if len(self._mem):
                np.frombuffer(self._mem, dtype=np.uint8)[:] = 0xDD
        except Exception:  # interpreter shutdown
            pass

    def __del__(self) -> None:
        self._free()


@dataclass(eq=False)
class RamObject:
    """A shot's file in the body's RAM buffer, until libgphoto2 has fetched it and sent transfer-complete."""

    shot: int
    ext: str  # "cr2" | "jpg"
    data: bytes


CARD_FOLDER = "/store_00020001/DCIM/100CANON"


# --------------------------------------------------------------------------- the simulated body


@dataclass
class Body:
    """State of the simulated camera; survives handles, reconnects and USB resets."""

    #: What autodetect lists (library.c models[]); the body's own name is ``device_model``.
    model: str = "Canon EOS 6d Mark II"
    port: str = "usb:001,004"
    present: bool = True
    tree: Widget = field(default_factory=canon_6d_mark_ii_tree)
    #: The memory card: folder -> {name: bytes}.
    storage: dict = field(default_factory=lambda: collections.defaultdict(dict))
    #: Files in the body's RAM not yet fetched; the body is busy while any is left.
    ram: list = field(default_factory=list)
    events: collections.deque = field(default_factory=collections.deque)
    generation: int = 0
    shots: int = 0
    now: float = 0.0
    sleeps: list = field(default_factory=list)
    calls: collections.Counter = field(default_factory=collections.Counter)
    #: Every error a handle answered, in order: (method, code).
    answered: list = field(default_factory=list)
    failures: dict = field(default_factory=lambda: collections.defaultdict(list))
    reset_at: set = field(default_factory=set)
    download_faults: list = field(default_factory=list)
    #: What a handle answers once its device re-enumerated (-52; -7 where ptp_usb_sendreq hides it).
    dead_answer: int = _gp.GP_ERROR_IO_USB_FIND
    reenumerate_polls: int = 1
    hidden_polls: int = 0
    claimed_elsewhere: bool = False
    no_file_event: bool = False
    focus_found: bool = True
    sticky: set = field(default_factory=set)
    exif_override: dict = field(default_factory=dict)
    #: Bytes of a CR2 and of a Large Fine JPEG (a 6D Mark II writes about 30 MB and 8 MB).
    raw_size: int = 30_000_000
    jpeg_size: int = 8_000_000
    #: USB bulk rate, B/s (assumed: USB 2.0 high speed).
    usb_rate: float = 25e6
    #: Byte offset of a CR2's EXIF IFD; None: right after IFD0.
    cr2_exif_at: Optional[int] = None
    #: Canon EOS behaviour: a set value shows in get_single_config only after the next wait_for_event
    #: (libgphoto2 learns it from the body's property-change event).
    lag: bool = False
    lagging: dict = field(default_factory=dict)
    before_set: Optional[Callable[[str], None]] = None
    #: Every file the body produced: (shot, "cr2" | "jpg") -> bytes (what a download must reproduce).
    produced: dict = field(default_factory=dict)
    #: Every Camera handle made, oldest first.
    handles: list = field(default_factory=list)

    # -- time
    def clock(self) -> float:
        return self.now

    def sleep(self, s: float) -> None:
        self.sleeps.append(s)
        self.now += s

    # -- faults
    def fail(self, method: str, code: int, times: int = 1) -> None:
        self.failures[method].extend([code] * times)

    def usb_reset_at(self, method: str) -> None:
        self.reset_at.add(method)

    def fault_download(self, code: Any, at_mib: int = 0, *, skip: int = 0) -> None:
        """Download ``skip + 1`` from now fails at its ``at_mib``-th 1 MiB block with ``code`` (or ``"reset"``)."""
        self.download_faults.append([code, at_mib, skip])

    def reset(self) -> None:
        self.generation += 1
        bus, dev = self.port.split(":")[1].split(",")
        self.port = f"usb:{bus},{int(dev) + 1:03d}"
        self.hidden_polls = self.reenumerate_polls
        self.events.clear()
        self.ram.clear()

    # -- widgets
    def widget(self, name: str) -> Widget:
        return self.tree.get_child_by_name(name)

    def value(self, name: str) -> Any:
        return self.widget(name)._value

    @property
    def device_model(self) -> str:
        return self.value("cameramodel")

    def cached_bytes(self) -> int:
        """Bytes held in libgphoto2's in-process filesystem, over every open handle."""
        return sum(len(d) for h in self.handles for d in h.cache.values())

    # -- shutter
    def fire(self) -> None:
        self.shots += 1
        n = self.shots
        fmt = self.value("imageformat")
        ram = self.value("capturetarget") == "Internal RAM"
        e = {"aperture": self.value("aperture"), "shutterspeed": self.value("shutterspeed"),
             "iso": self.value("iso"), **self.exif_override}
        e["iso"] = 3200 if e["iso"] == "Auto" else _UNNAMED_ISO.get(e["iso"]) or int(e["iso"])
        files = []
        if fmt.startswith(("RAW", "mRAW", "sRAW")):
            files.append(("cr2", self._cr2(n, e)))
        if "JPEG" in fmt:
            files.append(("jpg", self._jpeg(n, e)))
        for ext, data in files:
            self.produced[(n, ext)] = data
            if ram:
                obj = RamObject(n, ext, data)
                self.ram.append(obj)
                if not self.no_file_event:
                    self.events.append((_gp.GP_EVENT_FILE_ADDED, obj))
            else:
                name = f"IMG_{n:04d}.{ext.upper()}"
                self.storage[CARD_FOLDER][name] = data
                if not self.no_file_event:
                    self.events.append((_gp.GP_EVENT_FILE_ADDED, CameraFilePath(CARD_FOLDER, name)))
        self.events.append((_gp.GP_EVENT_CAPTURE_COMPLETE, None))

    def _jpeg(self, n: int, e: dict) -> bytes:
        img = np.random.default_rng(n).integers(0, 256, size=(48, 64, 3), dtype=np.uint8)
        ok, buf = cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, 90])
        jpg = buf.tobytes()
        app1 = _exif_app1(aperture=e["aperture"], shutterspeed=e["shutterspeed"], iso=e["iso"],
                          model=self.device_model)
        # Bring it to a real JPEG's size with comment segments (at most 65533 bytes of payload each).
        pad = _filler(max(0, self.jpeg_size - len(jpg) - len(app1)), 20_000 + n)
        segs = [b"\xff\xfe" + struct.pack(">H", len(p) + 2) + p
                for p in (pad[i:i + 65529] for i in range(0, len(pad), 65529))]
        return jpg[:2] + app1 + b"".join(segs) + jpg[2:]

    def _cr2(self, n: int, e: dict) -> bytes:
        """A CR2: TIFF header with IFD0 at 0x10, "CR" version 2.0, IFD0 (make, model, data strip, EXIF
        pointer), the EXIF IFD with the exposure, then the sensor data."""
        make, model = b"Canon\0", self.device_model.encode() + b"\0"

        def ifd0(exif_at: int, strip_at: int, strip_len: int) -> bytes:
            return _ifd([(0x010F, _ASCII, len(make), make), (0x0110, _ASCII, len(model), model),
                         (0x0111, _LONG, 1, struct.pack("<I", strip_at)),
                         (0x0117, _LONG, 1, struct.pack("<I", strip_len)),
                         (0x8769, _LONG, 1, struct.pack("<I", exif_at))], 16)

        def exif(at: int) -> bytes:
            return _ifd([(0x829A, _RATIONAL, 1, _rational(e["shutterspeed"])),
                         (0x829D, _RATIONAL, 1, _rational(e["aperture"])),
                         (0x8827, _SHORT, 1, struct.pack("<H", e["iso"]))], at)

        end0 = 16 + len(ifd0(0, 0, 0))
        exif_at = max(self.cr2_exif_at or end0, end0)
        exif_at += exif_at % 2
        strip_at = exif_at + len(exif(0))
        sensor = _filler(max(self.raw_size - strip_at, 4096), 10_000 + n)
        header = b"II*\0" + struct.pack("<I", 16) + b"CR\x02\x00" + struct.pack("<I", 0)
        return (header + ifd0(exif_at, strip_at, len(sensor)) + _filler(exif_at - end0, 30_000 + n)
                + exif(exif_at) + sensor)


def make_module(body: Body) -> types.ModuleType:
    """A ``gphoto2``-shaped module bound to ``body``."""
    mod = types.ModuleType("gphoto2_standin")
    for k in dir(_gp):
        if k.startswith(("GP_ERROR", "GP_EVENT", "GP_WIDGET", "GP_CAPTURE", "GP_FILE_TYPE", "GP_OK")):
            setattr(mod, k, getattr(_gp, k))
    mod.GPhoto2Error = GPhoto2Error
    mod.body = body

    class CameraList:
        """count / get_name / get_value, like gphoto2.CameraList (its __iter__ is deprecated)."""

        def __init__(self, pairs: list[tuple[str, str]]):
            self._pairs = pairs

        def count(self) -> int:
            return len(self._pairs)

        def get_name(self, i: int) -> str:
            return self._pairs[i][0]

        def get_value(self, i: int) -> str:
            return self._pairs[i][1]

    def visible() -> CameraList:
        if not body.present:
            return CameraList([])
        if body.hidden_polls > 0:
            body.hidden_polls -= 1
            return CameraList([])
        return CameraList([(body.model, body.port)])

    class PortInfo:
        def __init__(self, path: str):
            self.path = path

        def get_path(self) -> str:
            return self.path

    class PortInfoList:
        def __init__(self):
            self._ports: list[str] = []

        def load(self) -> None:
            self._ports = ["usb:", body.port]

        def lookup_path(self, path: str) -> int:
            if path not in self._ports:
                raise GPhoto2Error(_gp.GP_ERROR_UNKNOWN_PORT)
            return self._ports.index(path)

        def __getitem__(self, i: int) -> PortInfo:
            return PortInfo(self._ports[i])

    class Abilities:
        def __init__(self, model: str):
            self.model = model

    class CameraAbilitiesList:
        def load(self) -> None:
            self._models = ["Canon EOS 6D", "Canon EOS 6d Mark II", "Canon EOS 5D Mark IV"]

        def lookup_model(self, model: str) -> int:
            # Case-insensitive, as the installed libgphoto2's gp_abilities_list_lookup_model.
            hits = [i for i, m in enumerate(self._models) if m.lower() == model.lower()]
            if not hits:
                raise GPhoto2Error(_gp.GP_ERROR_MODEL_NOT_FOUND)
            return hits[0]

        def __getitem__(self, i: int) -> Abilities:
            return Abilities(self._models[i])

    class Camera:
        def __init__(self):
            self._port: Optional[str] = None
            self._gen: Optional[int] = None
            #: libgphoto2's in-process filesystem: (folder, name) -> bytes fetched by wait_for_event.
            self.cache: dict[tuple[str, str], bytes] = {}
            self._capcnt = 0
            body.handles.append(self)

        @staticmethod
        def autodetect():
            return visible()

        def set_port_info(self, info: PortInfo) -> None:
            self._port = info.path

        def set_abilities(self, abilities: Abilities) -> None:
            self._model = abilities.model

        def _answer(self, method: str, code: int) -> None:
            body.answered.append((method, code))
            raise GPhoto2Error(code)

        def _enter(self, method: str, *, io: bool = True) -> None:
            body.calls[method] += 1
            if method in body.reset_at:
                body.reset_at.discard(method)
                body.reset()
                if io:  # the transfer under way fails first (-7); the dead handle answers -52 from then on
                    self._answer(method, _gp.GP_ERROR_IO)
            if io and method != "init" and self._gen != body.generation:
                self._answer(method, body.dead_answer)
            if body.failures[method]:
                self._answer(method, body.failures[method].pop(0))

        def _transfer(self, method: str, data: bytes) -> bytes:
            """Fetch ``data`` in 1 MiB blocks at ``body.usb_rate``, failing where a download fault was set."""
            fault = body.download_faults[0] if body.download_faults else None
            if fault is not None and fault[2] > 0:
                fault[2] -= 1
                fault = None
            for i, off in enumerate(range(0, len(data), BLOB)):
                if fault is not None and fault[1] == i:
                    code = body.download_faults.pop(0)[0]
                    if code == "reset":
                        body.reset()
                        code = _gp.GP_ERROR_IO
                    self._answer(method, code)
                body.now += min(BLOB, len(data) - off) / body.usb_rate
            return data

        def init(self) -> None:
            self._enter("init")
            if body.claimed_elsewhere:
                self._answer("init", _gp.GP_ERROR_IO_USB_CLAIM)
            if not body.present or self._port != body.port:
                self._answer("init", _gp.GP_ERROR_IO_USB_FIND)
            self._gen = body.generation
            self.cache.clear()
            self._capcnt = 0
            # A new PTP session (assumed): the body drops what it held in RAM and starts a fresh event queue.
            body.ram.clear()
            body.events.clear()

        def exit(self) -> None:
            body.calls["exit"] += 1
            self._gen = None
            self.cache.clear()

        def get_config(self) -> Widget:
            self._enter("get_config")
            return copy.deepcopy(body.tree)

        def get_single_config(self, name: str) -> Widget:
            self._enter("get_single_config")
            w = copy.deepcopy(body.widget(name))
            w._parent = None
            return w

        def set_single_config(self, name: str, widget: Widget) -> None:
            self._enter("set_single_config")
            if body.before_set is not None:
                body.before_set(name)
            w = body.widget(name)
            if w._readonly or name == "autoexposuremode":
                self._answer("set_single_config", _gp.GP_ERROR_NOT_SUPPORTED)
            if w._type == R and widget._value not in w._choices:
                self._answer("set_single_config", _gp.GP_ERROR)  # config.c _put_Generic16Table
            if name in body.sticky:
                return  # accepted, silently not applied
            if body.lag:
                body.lagging[name] = widget._value
                return
            w._value = widget._value

        def trigger_capture(self) -> None:
            self._enter("trigger_capture")
            body.events.clear()  # camera_trigger_canon_eos_capture reads and discards the queued events first
            if body.ram:
                self._answer("trigger_capture", _gp.GP_ERROR_CAMERA_BUSY)
            if not body.focus_found:
                self._answer("trigger_capture", _gp.GP_ERROR)
            body.fire()

        def wait_for_event(self, timeout: int, context: Any = None):
            self._enter("wait_for_event")
            if body.lagging:
                name, value = body.lagging.popitem()
                body.widget(name)._value = value
                return (_gp.GP_EVENT_UNKNOWN, f"PTP Property d1{len(body.lagging):02x} changed")
            if body.events:
                t, data = body.events.popleft()  # off the queue before the download: a fault loses it
                if isinstance(data, RamObject):
                    name = f"capt{self._capcnt:04d}.{data.ext}"
                    self._capcnt += 1
                    blob = self._transfer("wait_for_event", data.data)
                    if data in body.ram:
                        body.ram.remove(data)  # transfer-complete: the body frees its buffer
                    self.cache[("/", name)] = blob
                    return t, CameraFilePath("/", name)
                return t, data
            body.now += timeout / 1000.0
            return (_gp.GP_EVENT_TIMEOUT, None)

        def file_get(self, folder: str, name: str, kind: int, camera_file: Any = None, context: Any = None):
            if (folder, name) in self.cache:  # a RAM capture: copied from the in-process filesystem
                self._enter("file_get", io=False)
                return CameraFile(name, self.cache[(folder, name)])
            self._enter("file_get")
            try:
                data = body.storage[folder][name]
            except KeyError:
                raise GPhoto2Error(_gp.GP_ERROR_FILE_NOT_FOUND) from None
            return CameraFile(name, self._transfer("file_get", data))

        def file_delete(self, folder: str, name: str, context: Any = None) -> None:
            if folder == "/" and name.startswith("capt"):  # no USB I/O: only the cached copy goes
                self._enter("file_delete", io=False)
                if self.cache.pop((folder, name), None) is None:
                    raise GPhoto2Error(_gp.GP_ERROR_FILE_NOT_FOUND)
                return
            self._enter("file_delete")
            if name not in body.storage.get(folder, {}):
                raise GPhoto2Error(_gp.GP_ERROR_FILE_NOT_FOUND)
            del body.storage[folder][name]

        def get_summary(self) -> str:
            self._enter("get_summary")
            return f"Manufacturer: Canon.Inc\nModel: {body.device_model}\n"

    mod.Camera = Camera
    mod.PortInfoList = PortInfoList
    mod.CameraAbilitiesList = CameraAbilitiesList
    mod.CameraFilePath = CameraFilePath
    mod.CameraList = CameraList
    mod.CameraFile = CameraFile
    return mod
