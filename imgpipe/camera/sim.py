"""The sim camera: what the Canon would see of the part's region at the robot's actual pose.

Each shot renders the region's synthetic surface (:func:`imgpipe.synth.render_view`)
through the homography a missed pose causes
(:func:`imgpipe.synth.camera_homography`), adds seeded sensor noise, encodes a
JPEG with an EXIF exposure block, and hands the file over atomically like the
gphoto2 backend. The ground-truth homography (shot px -> calibration px, full
resolution) is in ``Shot.exif["sim_H"]`` as JSON.

Faults are injected by 0-based shot index (every ``capture`` call on an open,
set-up camera counts, retries included): ``{"busy": [2], "usb_reset": [5], "timeout": [7],
"disconnect": [9], "wrong_exposure": [3]}``, and ``"claim": [0]`` by 0-based
``open`` call. They raise :class:`CameraError` with the codes the gphoto2
backend raises (busy, usb, timeout, claim) plus ``disconnect``; after
usb_reset or disconnect the camera must be opened again. ``wrong_exposure`` silently shoots at ISO 6400 instead of the
applied ISO, so the EXIF check above it must catch it.
"""

from __future__ import annotations

import json
import threading
import time
from pathlib import Path
from typing import Optional

import cv2
import numpy as np

from imgpipe.camera.base import CameraError, Shot, ShotView
from imgpipe.camera.exif import exif_app1, insert_app1, read_exposure
from imgpipe.config import SIM_CAMERA_FAULTS, CameraSettings, SimCameraOptions

__all__ = ["SimCamera", "FAULTS"]

FAULTS = SIM_CAMERA_FAULTS  # their one home is the config, which checks cell.toml against it
_FACTORY = {"autoexposuremode": "Manual", "aperture": "5.6", "shutterspeed": "1/60", "iso": "100",
            "imageformat": "Large Fine JPEG", "capturetarget": "Memory card"}
_NOISE_SIGMA = 2.0  # grey levels; ISO 5000 on a full-frame body is visibly noisy


class SimCamera:
    """A simulated Canon EOS body (see module docstring)."""

    backend = "sim"

    def __init__(self, options: SimCameraOptions = SimCameraOptions()):
        unknown = set(options.faults) - set(FAULTS)
        if unknown:
            raise ValueError(f"[sim_camera] faults: unknown fault {sorted(unknown)[0]!r}; expected one of {FAULTS}")
        self.options = options
        self.size = (options.width, options.height)
        # What a body fresh out of the bag reports, until apply_settings.
        self._settings: dict[str, str] = dict(_FACTORY)
        self._applied = False
        self._open = False
        self._shots = 0  # capture calls so far, faults index this
        self._opens = 0  # open calls so far, the claim fault indexes this
        self._lock = threading.Lock()

    # -- connection
    def open(self) -> None:
        n = self._opens
        self._opens += 1
        if n in self.options.faults.get("claim", []):
            raise CameraError("claim", "sim: could not claim the USB device: another program holds the camera "
                                       "(injected fault)")
        self._open = True

    def close(self) -> None:
        self._open = False

    def describe(self) -> str:
        o = self.options
        faults = f", faults={json.dumps(o.faults, separators=(',', ':'))}" if o.faults else ""
        return f"sim Canon EOS 6D Mark II, {o.width}x{o.height} px, seed {o.seed}, delay {o.delay_s:g} s{faults}"

    # -- exposure
    def apply_settings(self, settings: CameraSettings) -> dict[str, str]:
        self._need_open()
        self._settings.update(settings.model_dump(exclude_none=True))
        self._applied = True
        return self.read_settings()

    def read_settings(self) -> dict[str, str]:
        self._need_open()
        return dict(self._settings)

    def exposure_widgets(self) -> dict[str, dict]:
        """Same shape as the gphoto2 backend's (no choice lists: anything goes)."""
        return {k: {"path": f"sim/{k}", "label": k, "type": "RADIO", "value": v, "choices": None}
                for k, v in self.read_settings().items()}

    # -- capture
    def capture(self, dest_dir: Path, stem: str, *, view: Optional[ShotView] = None) -> Shot:
        from imgpipe import synth
        from imgpipe.camera import save_file

        self._need_open()
        if not self._applied:
            raise CameraError("settings", "exposure not applied: call apply_settings(part.camera) before capture")
        with self._lock:
            i = self._shots
            self._shots += 1
        f = self.options.faults
        if i in f.get("busy", []):
            raise CameraError("busy", f"sim: camera busy (I/O in progress, -110) at shot {i} (injected fault)")
        if i in f.get("usb_reset", []):
            self._open = False
            raise CameraError("usb", f"sim: USB reset at shot {i}; the camera must be opened again (injected fault)")
        if i in f.get("disconnect", []):
            self._open = False
            raise CameraError("disconnect", f"sim: camera disconnected at shot {i} (injected fault)")
        if self.options.delay_s:
            time.sleep(self.options.delay_s)
        if i in f.get("timeout", []):
            raise CameraError("timeout", f"sim: no new-file event after the shutter at shot {i} (injected fault)")

        H = None
        if view is not None and view.nominal_tcp is not None and view.actual_tcp is not None:
            H = synth.camera_homography(view.nominal_tcp, view.actual_tcp, size=self.size)
        part, region = (view.part, view.region) if view is not None else (1, 1)
        img = synth.render_view(part, region, size=self.size, H=H, seed=self.options.seed)
        # Sensor noise, seeded by (seed, part, region, shot index): a rerun gives the same files.
        noise_seed = ((self.options.seed * 1000003 + part) * 10007 + region) * 101 + i
        img = synth.degrade(img, seed=noise_seed, noise_sigma=_NOISE_SIGMA)
        ok, buf = cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, self.options.jpeg_quality])
        if not ok:
            raise CameraError("io", "sim: JPEG encoding failed")
        s = self._settings
        iso = "6400" if i in f.get("wrong_exposure", []) else s["iso"]
        # No capture time in the EXIF: the same seed must give the same bytes on any day.
        app1 = exif_app1(aperture=s["aperture"], shutterspeed=s["shutterspeed"], iso=iso)
        data = insert_app1(buf.tobytes(), app1)
        sf = save_file(Path(dest_dir) / f"{stem}.jpg", data)
        exif = read_exposure(data[: 4 + len(app1) + 64])
        Hs = np.eye(3) if H is None else np.asarray(H, float)
        exif["sim_H"] = json.dumps(Hs.tolist())
        return Shot(files=[sf], settings=dict(self._settings), exif=exif, retries=0)

    def _need_open(self) -> None:
        if not self._open:
            raise CameraError("disconnect", "sim camera is not open (call open() first, or re-open after a USB reset)")
