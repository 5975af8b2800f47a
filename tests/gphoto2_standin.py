"""A stand-in for the ``gphoto2`` module: python-gphoto2's API shape over a simulated Canon EOS 6D Mark II.

Used to test :mod:`imgpipe.camera.gphoto2` without a camera. Constants and
the exception class are the real module's (``gp.GPhoto2Error``,
``gp.GP_ERROR_*``, ``gp.GP_EVENT_*``, ``gp.GP_WIDGET_*``), so error codes match
libgphoto2's.

The widget tree is modelled on a real Canon EOS 6D ``--list-all-config`` dump
(names, labels, types, choice lists, including the "Unknown value 04d3"-style
entries libgphoto2 shows for codes it has no name for). Differences for the
Mark II: ISO runs to 40000 (its native top), and an EF 100 mm f/2.8L Macro is
mounted so the aperture list is 2.8 .. 32 (the list depends on the lens).

Time is simulated: ``wait_for_event`` without a pending event advances
``body.now`` by its timeout and returns GP_EVENT_TIMEOUT immediately; pass
``body.clock`` / ``body.sleep`` to the backend.

Faults:
  * ``body.fail(method, code, times)``: the next ``times`` calls of a Camera
    method raise ``GPhoto2Error(code)`` (e.g. -110 busy, -7 transient I/O).
  * ``body.usb_reset_at(method)``: the next call of ``method`` resets the
    device: it re-enumerates on a new port (usb:001,004 -> usb:001,005) and
    the old handle answers -52 (could not find the USB device) from then on;
    ``reenumerate_polls`` autodetects see no camera meanwhile.
  * ``body.claimed_elsewhere = True``: ``init`` raises -53 (could not claim).
  * ``body.no_file_event = True``: the shutter fires but no GP_EVENT_FILE_ADDED arrives.
  * ``body.sticky = {"iso"}``: setting that widget returns OK and changes nothing
    (the silent failure Canon bodies are known for).
  * ``body.exif_override = {"iso": "6400"}``: files record another exposure.
  * ``body.lag = True``: a set value shows only after the property-change
    event was read with ``wait_for_event`` (as libgphoto2 sees a Canon EOS).
  * In capture-to-RAM mode, trigger_capture raises -110 while a shot's files
    have not all been downloaded, like a real Canon.
"""

from __future__ import annotations

import collections
import copy
import types
from dataclasses import dataclass, field
from typing import Any, Optional

import cv2
import gphoto2 as _gp
import numpy as np

from imgpipe.camera.exif import exif_app1, insert_app1

GPhoto2Error = _gp.GPhoto2Error

# --------------------------------------------------------------------------- widget tree

# The 6D Mark II's choice lists: one home, shared with the sim camera.
from imgpipe.camera.sim import AEMODE, APERTURE_EF100_MACRO, IMAGEFORMAT, ISO, SHUTTER  # noqa: E402

R, T, TOG, SEC, WIN, DATE = (_gp.GP_WIDGET_RADIO, _gp.GP_WIDGET_TEXT, _gp.GP_WIDGET_TOGGLE, _gp.GP_WIDGET_SECTION,
                             _gp.GP_WIDGET_WINDOW, _gp.GP_WIDGET_DATE)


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
    """The widget tree a Canon EOS 6D Mark II with an EF 100 mm f/2.8L Macro reports (see module docstring)."""
    return Widget("main", "Camera and Driver Configuration", WIN, children=[
        Widget("actions", "Camera Actions", SEC, children=[
            Widget("uilock", "UI Lock", TOG, 2),
            Widget("syncdatetime", "Synchronize camera date and time with PC", TOG, 0),
            Widget("autofocusdrive", "Drive Canon DSLR Autofocus", TOG, 0),
            Widget("manualfocusdrive", "Drive Canon DSLR Manual focus", R, "None",
                   ["Near 1", "Near 2", "Near 3", "None", "Far 1", "Far 2", "Far 3"]),
            Widget("viewfinder", "Canon EOS Viewfinder", TOG, 2),
            Widget("eosremoterelease", "Canon EOS Remote Release", R, "None",
                   ["None", "Press Half", "Press Full", "Release Half", "Release Full", "Immediate", "Press 1",
                    "Press 2", "Press 3", "Release 1", "Release 2", "Release 3"]),
        ]),
        Widget("settings", "Camera Settings", SEC, children=[
            Widget("datetime", "Camera Date and Time", DATE, 1765650000),
            Widget("reviewtime", "Quick Review Time", R, "2 seconds", ["None", "2 seconds", "4 seconds", "8 seconds", "Hold"]),
            Widget("ownername", "Owner Name", T, ""),
            Widget("artist", "Artist", T, ""),
            Widget("autopoweroff", "Auto Power Off", T, "0"),
            Widget("capturetarget", "Capture Target", R, "Memory card", ["Internal RAM", "Memory card"]),
            Widget("capture", "Capture", TOG, 0),
        ]),
        Widget("status", "Camera Status Information", SEC, children=[
            Widget("manufacturer", "Camera Manufacturer", T, "Canon Inc.", readonly=True),
            Widget("cameramodel", "Camera Model", T, "Canon EOS 6D Mark II", readonly=True),
            Widget("deviceversion", "Device Version", T, "3-1.1.1", readonly=True),
            Widget("batterylevel", "Battery Level", T, "100%", readonly=True),
            Widget("lensname", "Lens Name", T, "EF100mm f/2.8L Macro IS USM", readonly=True),
            Widget("eosserialnumber", "Serial Number", T, "413053001234", readonly=True),
            Widget("shuttercounter", "Shutter Counter", T, "10543", readonly=True),
            Widget("availableshots", "Available Shots", T, "1890", readonly=True),
        ]),
        Widget("imgsettings", "Image Settings", SEC, children=[
            Widget("imageformat", "Image Format", R, "Large Fine JPEG", IMAGEFORMAT),
            Widget("imageformatsd", "Image Format SD", R, "Large Fine JPEG", IMAGEFORMAT),
            Widget("iso", "ISO Speed", R, "100", ISO),
            Widget("whitebalance", "WhiteBalance", R, "Auto",
                   ["Auto", "Daylight", "Shadow", "Cloudy", "Tungsten", "Fluorescent", "Flash", "Manual",
                    "Color Temperature"]),
            Widget("colorspace", "Color Space", R, "sRGB", ["sRGB", "AdobeRGB"]),
        ]),
        Widget("capturesettings", "Capture Settings", SEC, children=[
            Widget("exposurecompensation", "Exposure Compensation", R, "0",
                   ["-3", "-2.6", "-2.3", "-2", "-1.6", "-1.3", "-1.0", "-0.6", "-0.3", "0", "0.3", "0.6", "1.0",
                    "1.3", "1.6", "2", "2.3", "2.6", "3"]),
            Widget("focusmode", "Focus Mode", R, "Manual", ["Manual"]),
            # The 6D Mark II mode dial is physical: the widget reports it, setting it fails.
            Widget("autoexposuremode", "Canon Auto Exposure Mode", R, "Manual", AEMODE),
            Widget("drivemode", "Drive Mode", R, "Single",
                   ["Single", "Continuous", "Single silent", "Continuous silent", "Timer 2 sec", "Timer 10 sec"]),
            Widget("picturestyle", "Picture Style", R, "Standard",
                   ["Auto", "Standard", "Portrait", "Landscape", "Neutral", "Faithful", "Monochrome",
                    "User defined 1", "User defined 2", "User defined 3"]),
            Widget("aperture", "Aperture", R, "5.6", APERTURE_EF100_MACRO),
            Widget("shutterspeed", "Shutter Speed", R, "1/60", SHUTTER),
            Widget("meteringmode", "Metering Mode", R, "Evaluative",
                   ["Evaluative", "Partial", "Spot", "Center-weighted average"]),
            Widget("aeb", "Auto Exposure Bracketing", R, "off",
                   ["off", "+/- 1/3", "+/- 2/3", "+/- 1", "+/- 1 1/3", "+/- 1 2/3", "+/- 2", "+/- 2 1/3",
                    "+/- 2 2/3", "+/- 3"]),
        ]),
    ])


# --------------------------------------------------------------------------- the simulated body


@dataclass
class CameraFilePath:
    folder: str
    name: str


class CameraFile:
    def __init__(self, name: str, data: bytes):
        self._name, self._data = name, data

    def get_name(self) -> str:
        return self._name

    def get_data_and_size(self) -> memoryview:
        return memoryview(self._data)

    def save(self, path: str) -> None:
        with open(path, "wb") as f:
            f.write(self._data)


CARD_FOLDER = "/store_00020001/DCIM/100CANON"


@dataclass
class Body:
    """State of the simulated camera; survives handles, reconnects and USB resets."""

    model: str = "Canon EOS 6D Mark II"
    port: str = "usb:001,004"
    present: bool = True
    tree: Widget = field(default_factory=canon_6d_mark_ii_tree)
    #: folder -> {name: bytes}: the card, or the body's RAM buffer.
    storage: dict = field(default_factory=lambda: collections.defaultdict(dict))
    #: RAM-target files of the current shot not yet downloaded (the body is busy until they are).
    pending_ram: set = field(default_factory=set)
    events: collections.deque = field(default_factory=collections.deque)
    generation: int = 0
    shots: int = 0
    now: float = 0.0
    sleeps: list = field(default_factory=list)
    calls: collections.Counter = field(default_factory=collections.Counter)
    failures: dict = field(default_factory=lambda: collections.defaultdict(list))
    reset_at: set = field(default_factory=set)
    reenumerate_polls: int = 1
    hidden_polls: int = 0
    claimed_elsewhere: bool = False
    no_file_event: bool = False
    sticky: set = field(default_factory=set)
    exif_override: dict = field(default_factory=dict)
    raw_size: int = 4096
    #: Canon EOS behaviour: a set value shows in get_single_config only after the next wait_for_event
    #: (libgphoto2 learns it from the body's property-change event).
    lag: bool = False
    lagging: dict = field(default_factory=dict)
    #: Every file the body produced: name -> bytes (what a download must reproduce).
    produced: dict = field(default_factory=dict)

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

    def reset(self) -> None:
        self.generation += 1
        bus, dev = self.port.split(":")[1].split(",")
        self.port = f"usb:{bus},{int(dev) + 1:03d}"
        self.hidden_polls = self.reenumerate_polls
        self.events.clear()

    # -- widgets
    def widget(self, name: str) -> Widget:
        return self.tree.get_child_by_name(name)

    def value(self, name: str) -> Any:
        return self.widget(name)._value

    # -- shutter
    def fire(self) -> None:
        self.shots += 1
        n = self.shots
        fmt = self.value("imageformat")
        ram = self.value("capturetarget") == "Internal RAM"
        folder = "/" if ram else CARD_FOLDER
        names = []
        if fmt.startswith(("RAW", "mRAW", "sRAW")):
            names.append((f"capt{n:04d}.cr2" if ram else f"IMG_{n:04d}.CR2", self._raw(n)))
        if "JPEG" in fmt:
            names.append((f"capt{n:04d}.jpg" if ram else f"IMG_{n:04d}.JPG", self._jpeg(n)))
        for name, data in names:
            self.storage[folder][name] = data
            self.produced[name] = data
            if ram:
                self.pending_ram.add((folder, name))
            if not self.no_file_event:
                self.events.append((_gp.GP_EVENT_FILE_ADDED, CameraFilePath(folder, name)))
        self.events.append((_gp.GP_EVENT_CAPTURE_COMPLETE, None))

    def _jpeg(self, n: int) -> bytes:
        rng = np.random.default_rng(n)
        img = rng.integers(0, 256, size=(48, 64, 3), dtype=np.uint8)
        ok, buf = cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, 90])
        e = {"aperture": self.value("aperture"), "shutterspeed": self.value("shutterspeed"),
             "iso": self.value("iso"), **self.exif_override}
        iso = e["iso"] if e["iso"] != "Auto" else "3200"
        return insert_app1(buf.tobytes(), exif_app1(aperture=e["aperture"], shutterspeed=e["shutterspeed"],
                                                      iso=iso, model=self.model))

    def _raw(self, n: int) -> bytes:
        rng = np.random.default_rng(10_000 + n)
        return b"II*\x00\x10\x00\x00\x00CR\x02\x00" + rng.integers(0, 256, self.raw_size, dtype=np.uint8).tobytes()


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
            self._models = ["Canon EOS 6D", "Canon EOS 6D Mark II", "Canon EOS 5D Mark IV"]

        def lookup_model(self, model: str) -> int:
            if model not in self._models:
                raise GPhoto2Error(_gp.GP_ERROR_MODEL_NOT_FOUND)
            return self._models.index(model)

        def __getitem__(self, i: int) -> Abilities:
            return Abilities(self._models[i])

    class Camera:
        def __init__(self):
            self._port: Optional[str] = None
            self._gen: Optional[int] = None

        @staticmethod
        def autodetect():
            return visible()

        def set_port_info(self, info: PortInfo) -> None:
            self._port = info.path

        def set_abilities(self, abilities: Abilities) -> None:
            self._model = abilities.model

        def _enter(self, method: str) -> None:
            body.calls[method] += 1
            if method in body.reset_at:
                body.reset_at.discard(method)
                body.reset()
                raise GPhoto2Error(_gp.GP_ERROR_IO_USB_FIND)
            if method != "init" and self._gen != body.generation:
                raise GPhoto2Error(_gp.GP_ERROR_IO_USB_FIND)
            if body.failures[method]:
                raise GPhoto2Error(body.failures[method].pop(0))

        def init(self) -> None:
            self._enter("init")
            if body.claimed_elsewhere:
                raise GPhoto2Error(_gp.GP_ERROR_IO_USB_CLAIM)
            if not body.present or self._port != body.port:
                raise GPhoto2Error(_gp.GP_ERROR_IO_USB_FIND)
            self._gen = body.generation

        def exit(self) -> None:
            body.calls["exit"] += 1
            self._gen = None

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
            w = body.widget(name)
            if w._readonly or name == "autoexposuremode":
                raise GPhoto2Error(_gp.GP_ERROR_NOT_SUPPORTED)
            if w._type == R and widget._value not in w._choices:
                raise GPhoto2Error(_gp.GP_ERROR_BAD_PARAMETERS)
            if name in body.sticky:
                return  # accepted, silently not applied
            if body.lag:
                body.lagging[name] = widget._value
                return
            w._value = widget._value

        def trigger_capture(self) -> None:
            self._enter("trigger_capture")
            if body.pending_ram:
                raise GPhoto2Error(_gp.GP_ERROR_CAMERA_BUSY)
            body.fire()

        def capture(self, kind: int) -> CameraFilePath:
            self.trigger_capture()
            while body.events:
                t, data = body.events.popleft()
                if t == _gp.GP_EVENT_FILE_ADDED:
                    return data
            raise GPhoto2Error(_gp.GP_ERROR_TIMEOUT)

        def wait_for_event(self, timeout: int, context: Any = None):
            self._enter("wait_for_event")
            if body.lagging:
                name, value = body.lagging.popitem()
                body.widget(name)._value = value
                return (_gp.GP_EVENT_UNKNOWN, f"PTP Property d1{len(body.lagging):02x} changed")
            if body.events:
                return body.events.popleft()
            body.now += timeout / 1000.0
            return (_gp.GP_EVENT_TIMEOUT, None)

        def file_get(self, folder: str, name: str, kind: int, camera_file: Any = None, context: Any = None):
            self._enter("file_get")
            try:
                data = body.storage[folder][name]
            except KeyError:
                raise GPhoto2Error(_gp.GP_ERROR_FILE_NOT_FOUND) from None
            body.pending_ram.discard((folder, name))
            return CameraFile(name, data)

        def file_delete(self, folder: str, name: str, context: Any = None) -> None:
            self._enter("file_delete")
            if name not in body.storage.get(folder, {}):
                raise GPhoto2Error(_gp.GP_ERROR_FILE_NOT_FOUND)
            del body.storage[folder][name]
            body.pending_ram.discard((folder, name))

        def get_summary(self) -> str:
            self._enter("get_summary")
            return f"Manufacturer: Canon Inc.\nModel: {body.model}\n"

    mod.Camera = Camera
    mod.PortInfoList = PortInfoList
    mod.CameraAbilitiesList = CameraAbilitiesList
    mod.CameraFilePath = CameraFilePath
    mod.CameraList = CameraList
    return mod
