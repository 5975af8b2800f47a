"""The sim camera: what the Canon would see of the part's region at the robot's actual pose.

Two scenes (``[sim_camera] scene`` in cell.toml, announced in :meth:`SimCamera.describe`):

``"mesh"``, the digital twin (:mod:`imgpipe.sim`): the part's mesh (part.toml ``[part] mesh``)
rendered through the planner's pinhole model at the pose the robot actually reached
(``ShotView.actual_tcp``; with no pose, as in a calibration run, the region's taught
``tcp_pose``), placed by the cell's ``mount``: ``camera_on_arm`` (camera at the TCP, part at
part.toml ``[part.pose]`` or cell.toml ``[part_pose]``) or ``part_in_gripper`` (camera at
cell.toml ``[camera_pose]``, part at the TCP and ``[grip_offset]``). ``IMG.truth.json`` is
written beside every image (:mod:`imgpipe.sim.truth`). A shot without a robot pose (the
calibration run) has no defects. A missing mesh, pose or renderer, or a camera inside the part, is
a one-line :class:`CameraError` (code ``scene``), never a fallback to the flat scene.

Every run is a new visit of a new physical part of one design (:func:`variation`). The view
names the visit (``ShotView.run``, ``attempt``) and the part in the cell (``specimen``: the
run's own for a capture run, ``"calibration"`` for every calibration run). With ``seed``
``[sim_camera] seed`` and ``crc`` zlib.crc32 of the UTF-8 name:

- sensor noise, per visit: ``SeedSequence([seed mod 2**64, part, region, crc(run), attempt, crc(specimen), 0xC0])``
  (a re-shoot is a new exposure; a retry after a camera fault repeats its visit's noise; a
  calibration run and a capture run that share a time-stamped name are two exposures);
- light, per run: the panel's brightness x(1 + light_drift * u), u uniform in [-1, 1] from
  ``SeedSequence([seed mod 2**64, crc(run), 0x119])``;
- the part, per specimen, from ``SeedSequence([seed mod 2**64, part, crc(specimen), 0x2EF])``:
  its albedo x(1 + reflectance_spread * u) and the seed of its own grain, which takes
  ``individual_share`` of the grain's variance (mesh scene: the design's grain is seeded
  ``seed * 7919 + part``; flat scene: the brushing, grain and stains, and its scratches and
  pits with that probability, :func:`imgpipe.synth.render_view`); its defects (mesh scene)
  ``(seed * 7919 + part) ^ crc(specimen)``; its form (mesh scene, :class:`imgpipe.sim.Form`: the
  surface moved along its normal within +-``form_tolerance_mm``) from
  ``SeedSequence([seed mod 2**64, part, crc(specimen), 0xF0F])``.

A view without a run (a caller outside the capture engine) keeps the camera's own seeds, as
before: noise by ``((seed * 1000003 + part) * 10007 + region) * 101 + shot index``, the
design's grain alone, no drift, and defects by the destination folder's name.

``"flat"`` (default): each shot renders the region's synthetic surface (:func:`imgpipe.synth.render_view`)
through the homography a missed pose causes
(:func:`imgpipe.synth.camera_homography`), scales it by the part's reflectance and the run's
light, adds seeded sensor noise, encodes a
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
import zlib
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Optional

import cv2
import numpy as np

from imgpipe import sim, synth
from imgpipe.camera.base import CameraError, Shot, ShotView
from imgpipe.camera.exif import exif_app1, insert_app1, read_exposure
from imgpipe.camera.transfer import save_file
from imgpipe.config import SIM_CAMERA_FAULTS, CameraSettings, Cell, ConfigError, Part, SimCameraOptions, load_workspace_part
from imgpipe.geometry.camera import CameraModel
from imgpipe.geometry.mesh import MeshError, load_mesh

__all__ = ["SimCamera", "FAULTS", "CHOICES", "Variation", "variation", "MODEL", "PORT", "check_scene"]

#: The body the sim camera stands in for, and the port it reports (``imgpipe camera list``).
MODEL, PORT = "Canon EOS 6D Mark II", "sim"

FAULTS = SIM_CAMERA_FAULTS  # their one home is the config, which checks cell.toml against it
#: What a Canon EOS 6D Mark II with an EF 100 mm f/2.8L Macro offers (libgphoto2's choice strings).
ISO = ["Auto", "100", "125", "160", "200", "250", "320", "400", "500", "640", "800", "1000", "1250", "1600", "2000",
       "2500", "3200", "4000", "5000", "6400", "8000", "10000", "12800", "16000", "20000", "25600", "32000", "40000"]
APERTURE_EF100_MACRO = ["2.8", "3.2", "3.5", "4", "4.5", "5", "5.6", "6.3", "7.1", "8", "9", "10", "11", "13", "14",
                        "16", "18", "20", "22", "25", "29", "32"]
SHUTTER = ["30", "25", "20", "15", "13", "10", "8", "6", "5", "4", "3.2", "2.5", "2", "1.6", "1.3", "1", "0.8", "0.6",
           "0.5", "0.4", "0.3", "1/4", "1/5", "1/6", "1/8", "1/10", "1/13", "1/15", "1/20", "1/25", "1/30", "1/40",
           "1/50", "1/60", "1/80", "1/100", "1/125", "1/160", "1/200", "1/250", "1/320", "1/400", "1/500", "1/640",
           "1/800", "1/1000", "1/1250", "1/1600", "1/2000", "1/2500", "1/3200", "1/4000"]
IMAGEFORMAT = ["Large Fine JPEG", "Large Normal JPEG", "Medium Fine JPEG", "Medium Normal JPEG", "Small Fine JPEG",
               "Small Normal JPEG", "Smaller JPEG", "Tiny JPEG", "RAW + Large Fine JPEG", "RAW + Large Normal JPEG",
               "RAW + Medium Fine JPEG", "RAW + Medium Normal JPEG", "Unknown value 04d3", "Unknown value 04d2",
               "Unknown value 04e3", "Unknown value 04f3", "mRAW + Large Fine JPEG", "mRAW + Large Normal JPEG",
               "mRAW + Medium Fine JPEG", "mRAW + Medium Normal JPEG", "sRAW + Large Fine JPEG",
               "sRAW + Large Normal JPEG", "sRAW + Medium Fine JPEG", "sRAW + Medium Normal JPEG", "RAW", "mRAW",
               "sRAW"]
AEMODE = ["P", "TV", "AV", "Manual", "Bulb", "A_DEP", "DEP", "Custom", "Lock", "Green", "Night Portrait", "Sports",
          "Portrait", "Landscape", "Closeup", "Flash Off"]
CAPTURETARGET = ["Internal RAM", "Memory card"]
#: The exposure widgets' choice lists, as ``imgpipe camera config`` lists them.
CHOICES: dict[str, list[str]] = {"autoexposuremode": AEMODE, "aperture": APERTURE_EF100_MACRO, "shutterspeed": SHUTTER,
                                 "iso": ISO, "imageformat": IMAGEFORMAT, "capturetarget": CAPTURETARGET}
_FACTORY = {"autoexposuremode": "Manual", "aperture": "5.6", "shutterspeed": "1/60", "iso": "100",
            "imageformat": "Large Fine JPEG", "capturetarget": "Memory card"}
_NOISE_SIGMA = 2.0  # grey levels; ISO 5000 on a full-frame body is visibly noisy


def _crc(name: str) -> int:
    # A stable hash of a name: Python's hash() of a str is salted per process.
    return zlib.crc32(name.encode("utf-8"))


@dataclass(frozen=True)
class Variation:
    """What differs in one shot from visit to visit and part to part (see the module docstring).

    noise_seed : the sensor noise's seed.
    light : the panel's brightness, relative (1 = nominal).
    reflectance : the part's albedo, relative (1 = the design's).
    individual_seed, individual_share : the part's own grain and its share of the grain's variance.
    specimen : the physical part's name; None outside a run.
    defect_seed : the part's defects' seed; None: the destination folder's name picks it (no run).
    form_seed, form_tolerance_mm : the part's own form (mesh scene; tolerance 0: the design's).
    """

    noise_seed: int
    light: float = 1.0
    reflectance: float = 1.0
    individual_seed: int = 0
    individual_share: float = 0.0
    specimen: Optional[str] = None
    defect_seed: Optional[int] = None
    form_seed: int = 0
    form_tolerance_mm: float = 0.0

    @property
    def form(self) -> Optional[sim.Form]:
        """The part's form (None: the design's)."""
        return sim.Form(self.form_seed, self.form_tolerance_mm) if self.form_tolerance_mm > 0 else None

    def record(self) -> dict:
        """For the truth sidecar."""
        rec = {"specimen": self.specimen, "light": self.light, "reflectance": self.reflectance,
               "individual_share": self.individual_share, "individual_seed": self.individual_seed,
               "noise_seed": self.noise_seed}
        if self.form is not None:
            rec["form"] = {"seed": self.form_seed, "tolerance_mm": self.form_tolerance_mm}
        return rec


def variation(o: SimCameraOptions, view: Optional[ShotView], shot_index: int) -> Variation:
    """The visit's and the part's draws for a shot (formulas in the module docstring)."""
    part, region = (view.part, view.region) if view is not None else (1, 1)
    if view is None or view.run is None:
        return Variation(((o.seed * 1000003 + part) * 10007 + region) * 101 + shot_index)
    s64 = int(o.seed) % 2**64
    run = view.run
    attempt = 1 if view.attempt is None else int(view.attempt)
    specimen = view.specimen or run
    # The specimen too: a calibration run and a capture run named in the same second are two exposures
    # (one noise each would make SIFT match the shared noise where it lies, not the part).
    noise = int(np.random.SeedSequence([s64, part, region, _crc(run), attempt, _crc(specimen), 0xC0]).generate_state(1)[0])
    u_light = np.random.default_rng(np.random.SeedSequence([s64, _crc(run), 0x119])).uniform(-1.0, 1.0)
    prng = np.random.default_rng(np.random.SeedSequence([s64, part, _crc(specimen), 0x2EF]))
    u_refl = prng.uniform(-1.0, 1.0)
    own = int(prng.integers(0, 2**32))
    form_seed = int(np.random.SeedSequence([s64, part, _crc(specimen), 0xF0F]).generate_state(1)[0])
    return Variation(noise, light=float(1.0 + o.light_drift * u_light), reflectance=float(1.0 + o.reflectance_spread * u_refl),
                     individual_seed=own, individual_share=float(o.individual_share), specimen=specimen,
                     defect_seed=(o.seed * 7919 + part) ^ _crc(specimen),
                     form_seed=form_seed, form_tolerance_mm=float(o.form_tolerance_mm))


#: The prepared surface of the last part mesh loaded, by (file, size, mtime): one at a time, they can be large.
_surfaces: dict[tuple, Any] = {}


def _surface(part: Part):
    """The part's mesh prepared for the renderer (cached). ConfigError naming ``part.mesh`` when it is
    not set or does not load."""
    if part.mesh is None:
        raise ConfigError(f'{part.source}: key \'part.mesh\': missing; [sim_camera] scene = "mesh" needs '
                          f'[part] mesh = "FILE" (the part\'s STL/PLY/OBJ in mm, beside part.toml)')
    try:
        st = part.mesh.stat()
        key = (str(part.mesh), st.st_size, st.st_mtime_ns)
    except OSError:
        raise ConfigError(f"{part.source}: key 'part.mesh': {part.mesh}: mesh file not found; put the part's mesh "
                          "there or fix [part] mesh") from None
    surface = _surfaces.get(key)
    if surface is None:
        try:
            loaded = load_mesh(part.mesh)
        except MeshError as e:
            raise ConfigError(f"{part.source}: key 'part.mesh': {e}") from None
        surface = sim.surface_mesh(loaded.mesh)
        _surfaces.clear()
        _surfaces[key] = surface
    return surface


def check_scene(cell: Cell, part: Part) -> None:
    """Before a run starts (nothing created yet): can the twin shoot ``part`` at all?

    The mesh scene needs the cell's mount, the part's mesh (loaded here, and kept for the shots) and,
    for ``camera_on_arm``, where the part stands. The flat scene needs nothing.

    Raises
    ------
    ConfigError : one line naming the file and key, and what to do.
    """
    if cell.sim_camera.scene != "mesh":
        return
    where = cell.source or "cell.toml"
    if cell.mount is None:
        raise ConfigError(f'{where}: key \'mount\': missing; [sim_camera] scene = "mesh" needs the cell\'s mount '
                          f'(mount = "camera_on_arm" | "part_in_gripper")')
    if cell.mount == "camera_on_arm" and (part.pose or cell.part_pose) is None:
        raise ConfigError(f"{part.source}: key 'part.pose': missing, and {where} has no [part_pose]; "
                          f"mount = \"camera_on_arm\" needs where the part stands (position_mm, rotvec_rad)")
    _surface(part)


class SimCamera:
    """A simulated Canon EOS body (see module docstring)."""

    backend = "sim"

    def __init__(self, options: SimCameraOptions = SimCameraOptions(), *, cell: Optional[Cell] = None,
                 workspace: Any = None):
        """``cell`` and ``workspace`` (an :class:`imgpipe.workspace.Workspace`) are needed by the
        mesh scene: the mount and poses, and each part's part.toml and mesh."""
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
        self._cell = cell
        self._workspace = workspace
        self._defects: dict[tuple, tuple] = {}  # (mesh, run folder, part) -> the run's defects

    # -- connection
    def open(self) -> None:
        if self.options.scene == "mesh":
            if self._cell is None or self._workspace is None or self._cell.mount is None:
                raise CameraError("scene", 'sim camera: scene = "mesh" needs the cell\'s mount and the workspace '
                                           '(cell.toml mount = "camera_on_arm" | "part_in_gripper")')
            try:
                sim.renderer_info()
            except sim.RendererUnavailable as e:
                raise CameraError("scene", str(e)) from None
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
        scene = f"mesh scene ({self._cell.mount})" if o.scene == "mesh" and self._cell is not None else f"{o.scene} scene"
        return (f"sim {MODEL}, {o.width}x{o.height} px, {scene}, seed {o.seed}, "
                f"delay {o.delay_s:g} s{faults}")

    # -- exposure
    def apply_settings(self, settings: CameraSettings) -> dict[str, str]:
        self._need_open()
        values = settings.model_dump(exclude_none=True)
        for k, v in values.items():
            if k in CHOICES and v not in CHOICES[k]:
                raise CameraError("settings", f"sim: {k} = {v!r} is not a choice of this body; expected one of "
                                              f"{', '.join(CHOICES[k])} (imgpipe camera config lists them)")
        self._settings.update(values)
        self._applied = True
        return self.read_settings()

    def read_settings(self) -> dict[str, str]:
        self._need_open()
        return dict(self._settings)

    def exposure_widgets(self) -> dict[str, dict]:
        """Same shape as the gphoto2 backend's, with the body's choice lists (:data:`CHOICES`)."""
        return {k: {"path": f"sim/{k}", "label": k, "type": "RADIO", "value": v, "choices": list(CHOICES.get(k, ())) or None}
                for k, v in self.read_settings().items()}

    def view_of_test_shot(self, part: Optional[Part], region: Optional[int] = None) -> Optional[ShotView]:
        """The view a test shot renders (``imgpipe camera shoot``): ``region`` of ``part`` (default: its first
        region with a taught ``tcp_pose``) at the region's taught pose, as a calibration shot sees it.

        None (the flat scene's default surface) without a part. Raises ConfigError for a region the part
        does not have, and CameraError (``scene``) when the mesh scene has no pose to render from.
        """
        mesh = self.options.scene == "mesh"
        if part is None:
            if mesh:
                raise CameraError("scene", 'sim camera: scene = "mesh" renders a region of a part at its taught pose; '
                                           "pass --part N")
            return None
        ids = [r.id for r in part.regions]
        if region is not None:
            if region not in ids:
                raise ConfigError(f"{part.source}: --region {region}: the part has no such region"
                                  + (f"; its regions are {ids[0]}..{ids[-1]}" if ids else "; it has none yet"))
            return ShotView(part=part.id, region=region)
        posed = [r.id for r in part.regions if r.tcp_pose is not None] if mesh else ids
        if posed:
            return ShotView(part=part.id, region=posed[0])
        if mesh:
            raise CameraError("scene", f"{part.source}: no region has a tcp_pose, and the mesh scene renders from a "
                                       "region's taught pose; plan or teach the part's waypoints first")
        return ShotView(part=part.id, region=1)

    # -- capture
    def capture(self, dest_dir: Path, stem: str, *, view: Optional[ShotView] = None) -> Shot:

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

        if self.options.scene == "mesh":
            return self._capture_mesh(Path(dest_dir), stem, view, i, save_file)
        H = None
        if view is not None and view.nominal_tcp is not None and view.actual_tcp is not None:
            H = synth.camera_homography(view.nominal_tcp, view.actual_tcp, size=self.size)
        part, region = (view.part, view.region) if view is not None else (1, 1)
        var = variation(self.options, view, i)
        img = synth.render_view(part, region, size=self.size, H=H, seed=self.options.seed,
                                individual_seed=var.individual_seed, individual_share=var.individual_share)
        # Light and reflectance scale the signal before the sensor adds its noise.
        img = synth.degrade(img, seed=var.noise_seed, noise_sigma=_NOISE_SIGMA, gain=var.light * var.reflectance)
        data, exif = self._encode(img, i)
        sf = save_file(Path(dest_dir) / f"{stem}.jpg", data)
        Hs = np.eye(3) if H is None else np.asarray(H, float)
        exif["sim_H"] = json.dumps(Hs.tolist())
        return Shot(files=[sf], settings=dict(self._settings), exif=exif, retries=0)

    # -- the digital twin
    def _part(self, part_id: int):
        """The part's definition (read afresh: a long-lived daemon sees edits) and its prepared
        mesh (cached by file, size and modification time)."""
        try:
            part = load_workspace_part(self._workspace, part_id)
            return part, _surface(part), part.mesh
        except ConfigError as e:
            raise CameraError("scene", str(e)) from None

    def _T_camera_part(self, part, view: ShotView) -> tuple[np.ndarray, list]:
        cell = self._cell
        tcp = view.actual_tcp
        if tcp is None:
            tcp = part.region(view.region).tcp_pose if view.region in {r.id for r in part.regions} else None
        if tcp is None:
            raise CameraError("scene", f"{part.source}: region {view.region}: no robot pose for the shot and no "
                                       f"tcp_pose for the region; the mesh scene renders from the robot's pose")
        pp = part.pose_for(view.region) or cell.part_pose  # the region's fixture set-up, if it has one
        if cell.mount == "camera_on_arm" and pp is None:
            raise CameraError("scene", f"{part.source}: key 'part.pose': missing, and cell.toml has no [part_pose]; "
                                       f"mount = \"camera_on_arm\" needs where the part stands (position_mm, rotvec_rad)")
        T = sim.camera_part_transform(
            cell.mount, tcp,
            part_pose_mm=None if pp is None else (pp.position_mm, pp.rotvec_rad),
            camera_pose_mm=None if cell.camera_pose is None else (cell.camera_pose.position_mm, cell.camera_pose.rotvec_rad),
            grip_offset_mm=None if cell.grip_offset is None else (cell.grip_offset.position_mm, cell.grip_offset.rotvec_rad),
        )
        return T, [float(x) for x in tcp]

    def _capture_mesh(self, dest_dir: Path, stem: str, view: Optional[ShotView], i: int, save_file: Any) -> Shot:
        if view is None:
            raise CameraError("scene", 'sim camera: scene = "mesh" renders from the robot\'s pose; this shot has no view')
        part, surface, mesh_file = self._part(view.part)
        T, tcp = self._T_camera_part(part, view)
        eye = sim.camera_centre_in_part(T)
        if bool(surface.mesh.contains(eye[None])[0]):
            raise CameraError("scene", f"sim camera: part {view.part} region {view.region}: the camera "
                                       f"({', '.join(f'{x:.1f}' for x in eye)} mm, part frame) is inside the part; "
                                       f"check the pose (cell.toml mount, [part_pose] / [camera_pose] / [grip_offset], the waypoint)")
        o = self.options
        K = sim.intrinsics(CameraModel(), self.size)
        var = variation(o, view, i)
        defects: tuple = ()
        if view.actual_tcp is not None and o.defects:
            # Each physical part has its own defects, the same for every re-shoot of it.
            dseed = (o.seed * 7919 + view.part) ^ _crc(dest_dir.name) if var.defect_seed is None else var.defect_seed
            key = (id(surface), dseed, view.part, o.defects)
            defects = self._defects.get(key)
            if defects is None:
                defects = sim.sample_defects(surface.mesh, count=o.defects, seed=dseed)
                self._defects = {key: defects}
        base = sim.RenderOptions()
        # The cell's light as this view sees it: the tent's panel fixed in the cell, or a light on the tool.
        cam_pose = None if self._cell.camera_pose is None else (self._cell.camera_pose.position_mm,
                                                                self._cell.camera_pose.rotvec_rad)
        seen = sim.view_light(self._cell.light, sim.camera_in_base(self._cell.mount, tcp, camera_pose_mm=cam_pose),
                              CameraModel().focus_mm)
        lit = {} if seen is None else {"light_dir": seen[0], "light_half_angle_deg": seen[1]}
        ropt = sim.RenderOptions(texture_seed=o.seed * 7919 + view.part, individual_seed=var.individual_seed,
                                 individual_share=var.individual_share, noise_seed=var.noise_seed,
                                 albedo=base.albedo * var.reflectance * var.light,
                                 specular=0.0 if seen is None else base.specular * var.light, **lit)
        try:
            r = sim.render(sim.vary_form(surface, var.form), K, T, self.size, defects=defects, options=ropt,
                           labels=bool(defects))
        except sim.RendererUnavailable as e:
            raise CameraError("scene", str(e)) from None
        shown = sim.visible_defects(defects, K, T, self.size)
        truth = sim.make_truth(K, T, self.size, shown, labels=r.labels, extra={
            "mesh": str(mesh_file.name),
            "pose": {"mount": self._cell.mount, "tcp": tcp,
                     "nominal_tcp": None if view.nominal_tcp is None else [float(x) for x in view.nominal_tcp],
                     "from": "robot" if view.actual_tcp is not None else "region tcp_pose"},
            **({} if view.run is None else {"visit": {"run": view.run, "attempt": view.attempt, **var.record()}}),
        })
        data, exif = self._encode(r.image, i)
        path = dest_dir / f"{stem}.jpg"
        sim.write_truth(path, truth)  # first: whoever sees the image finds its truth
        sf = save_file(path, data)
        exif["sim_truth"] = sim.truth_path(path).name
        return Shot(files=[sf], settings=dict(self._settings), exif=exif, retries=0)

    def _encode(self, img: np.ndarray, i: int) -> tuple[bytes, dict]:
        ok, buf = cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, self.options.jpeg_quality])
        if not ok:
            raise CameraError("io", "sim: JPEG encoding failed")
        s = self._settings
        iso = "6400" if i in self.options.faults.get("wrong_exposure", []) else s["iso"]
        # No capture time in the EXIF: the same seed must give the same bytes on any day.
        app1 = exif_app1(aperture=s["aperture"], shutterspeed=s["shutterspeed"], iso=iso)
        data = insert_app1(buf.tobytes(), app1)
        return data, read_exposure(data[: 4 + len(app1) + 64])

    def _need_open(self) -> None:
        if not self._open:
            raise CameraError("disconnect", "sim camera is not open (call open() first, or re-open after a USB reset)")
