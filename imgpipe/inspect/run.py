"""``imgpipe inspect``: train per-region models from processed good runs, score runs, evaluate against the twin's truth.

The workspace side of :mod:`imgpipe.inspect` (files in, files out); the arrays side is
:func:`~imgpipe.inspect.train_model` / :func:`~imgpipe.inspect.score_output`.

Files (names from :mod:`imgpipe.workspace`):

- ``models/part_<N>/region_<kk>.npz``: a region's model (:mod:`imgpipe.inspect._store`), with the
  ``params`` fingerprint (manifest.csv) of the outputs it was trained on.
- ``dataset/part_<N>/<run>/inspect.csv`` (written atomically), one row per ok output:

  ``region``: the region number; ``file``: the shot's file, as manifest.csv's ``file`` column (join
  on it); ``score``: the output's largest per-pixel score in threshold units (> 1 is a defect; 4
  decimals; empty when unscored); ``verdict``: ``good``, ``defect`` or ``unscored`` (no model for
  the region); ``defects``: a JSON list of blobs, each ``{"area_px": int, "centre_px": [x, y]
  (output px), "score": float (threshold units), "centre_mm": [x, y, z] or null}``; ``centre_mm``
  is in the part frame (mm): the surface point under the blob's centroid (else under its peak, for
  a blob whose centroid falls off the part), found through the calibration image's pose and the part's mesh
  (the twin's geometry of the region: the robot's pose at the calibration shot and the cell's mount,
  no truth), null where that pose or mesh is unknown.
- ``dataset/part_<N>/<run>/region_<kk>.anomaly.png``: 8-bit grey, the output's size; grey level =
  round(64 x score), clipped at 255: 0 normal, 64 the threshold, linear in the score.
"""

from __future__ import annotations

import datetime as _dt
import math
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Optional, Sequence

import cv2
import numpy as np

from imgpipe.config import load_workspace_part
from imgpipe.dataset import twin
from imgpipe.dataset.records import Status, output_path, read_dataset_manifest
from imgpipe.dataset.scores import INSPECT_COLUMNS, inspect_csv, read_inspect_csv  # noqa: F401  (re-exported)
from imgpipe.dataset.regions import load_region
from imgpipe.dataset.report import write_report
from imgpipe.dataset.truth_labels import TruthLabels
from imgpipe.errors import ConfigError
from imgpipe.imageio import ImageError, atomic_write_bytes, read_image
from imgpipe.inspect import _metrics
from imgpipe.inspect._model import FALSE_ALARM_P, HIGHPASS_PX, Blob, VariationModel, anomaly_image, score_output, train_model
from imgpipe.inspect._store import load_model, save_model
from imgpipe.workspace import DATASET_MANIFEST_NAME, INSPECT_NAME, REPORT_NAME, RunRef, Workspace, anomaly_name, parse_part_folder

__all__ = ["MIN_GOOD_PARTS", "INSPECT_COLUMNS", "TrainResult", "RunScores", "train_part", "resolve_runs",
           "score_run", "OutputScorer", "evaluate_runs", "EvalResult", "TrainOptions", "blob_json", "TruthItem", "truth_items",
           "evaluate_items", "evaluate_maps", "Models", "check_model", "inspect_csv", "read_inspect_csv"]

#: Fewest good parts (ok outputs of a region, one per run) a region's model is trained from:
#: the median and MAD of fewer are dominated by single parts, and cross-fitting needs folds.
MIN_GOOD_PARTS = 5
Progress = Optional[Callable[[int, int, str], None]]


@dataclass(frozen=True)
class TrainOptions:
    """:func:`imgpipe.inspect.train_model`'s options (see there; px are output px)."""

    channels: str = "grey"
    tolerance_px: int = 1
    smooth_px: int = 3
    noise_floor: float = 2.0
    margin: float = 1.0
    min_threshold_z: float = 3.0
    min_train: int = MIN_GOOD_PARTS
    normalise_gain: bool = True
    false_alarm_p: float = FALSE_ALARM_P
    highpass_px: float = HIGHPASS_PX


def resolve_runs(ws: Workspace, runs: Sequence[str], part: Optional[int] = None) -> list[RunRef]:
    """The processed runs named by ``runs``: dataset run folders (``dataset/part_<N>/<run>``), or
    run names of ``part``. Raises ConfigError (one line) for a run that is not processed."""
    out = []
    for r in runs:
        p = Path(r)
        if p.is_dir() and (p / DATASET_MANIFEST_NAME).is_file():
            ref = RunRef.from_folder(p, part=part if parse_part_folder(p.resolve().parent.name) is None else None,
                                     workspace=Workspace.of_run_folder(p, need_calibration=False) or ws)
        elif part is None:
            raise ConfigError(f"run {r!r}: not a processed run folder (dataset/part_<N>/<run>/ with manifest.csv); "
                              "pass the folder, or --part N with run names")
        else:
            ref = ws.run(part, r)
        if not (ref.dataset_dir / DATASET_MANIFEST_NAME).is_file():
            raise ConfigError(f"{ref.dataset_dir}: no manifest.csv; process the run first (imgpipe process)")
        out.append(ref)
    if not out:
        raise ConfigError("no run given; name at least one processed run")
    return out


def _records(ref: RunRef):
    return read_dataset_manifest(ref.dataset_dir)


def _ok_outputs(ref: RunRef) -> list[tuple[Any, Path]]:
    """(record, output path) of every ok output of a run with its file present."""
    out = []
    for rec in _records(ref):
        if rec.status == Status.OK and rec.region is not None:
            p = output_path(rec, ref.dataset_dir)
            if p is not None:
                out.append((rec, p))
    return out


def _read_output(path: Path) -> np.ndarray:
    return read_image(path, allow_gray=True).image


class _Regions:
    """Per-region context loaded on first use: the part, the output geometry, the twin geometry."""

    def __init__(self, ws: Workspace, part_id: int):
        self.ws, self.part_id = ws, part_id
        self._part = None
        self._ctx: dict[int, Any] = {}
        self._tw: dict[int, Any] = {}

    @property
    def part(self):
        """The part's definition (raises ConfigError when the workspace has none)."""
        if self._part is None:
            self._part = load_workspace_part(self.ws, self.part_id)
        return self._part

    def context(self, region: int):
        """The region's processing context (output geometry, params), or None when it cannot be loaded
        (no part.toml, calibration image or mask here: outputs copied out of their workspace)."""
        if region not in self._ctx:
            try:
                self._ctx[region] = load_region(self.part, region, cache_dir=self.ws.feature_cache)
            except (ImageError, ConfigError, KeyError, ValueError, OSError):
                self._ctx[region] = None
        return self._ctx[region]

    def twin(self, region: int):
        if region not in self._tw:
            ctx = self.context(region)
            tw = None
            if ctx is not None and self.part.mesh is not None:
                tw = twin.twin_region(self.part, region, ctx, twin.calibration_pose(self.part, region, workspace=self.ws))
            self._tw[region] = tw
        return self._tw[region]


# --------------------------------------------------------------------------- training


@dataclass
class TrainResult:
    part: int
    #: region -> (good parts trained on, threshold in robust z, model path)
    trained: dict[int, tuple[int, float, Path]] = field(default_factory=dict)
    #: region -> good parts found (fewer than needed)
    too_few: dict[int, int] = field(default_factory=dict)
    needed: int = MIN_GOOD_PARTS
    #: region -> the model trained
    models: dict[int, VariationModel] = field(default_factory=dict)


def train_part(ws: Workspace, part: int, runs: Sequence[RunRef], *, options: TrainOptions = TrainOptions(),
               progress: Progress = None, save: bool = True) -> TrainResult:
    """Train one model per region of ``part`` from the ok outputs of ``runs`` (good parts), and store them
    in ``models/part_<N>/`` (unless not ``save``: the models are in the result either way).

    Every run is one good part; a region is trained when at least ``options.min_train`` runs have an
    ok output of it, all made with the same settings (manifest.csv's ``params``).

    Raises
    ------
    ConfigError : no region has enough good parts (the message says how many are needed), a run of
        another part, or outputs of one region made with different settings.
    """
    by_region: dict[int, list[tuple[RunRef, Any, Path]]] = {}
    for ref in runs:
        if ref.part != part:
            raise ConfigError(f"{ref.dataset_dir}: a run of part {ref.part}, not part {part}")
        for rec, p in _ok_outputs(ref):
            by_region.setdefault(rec.region, []).append((ref, rec, p))
    res = TrainResult(part=part, needed=options.min_train)
    most = max((len({r.name for r, _, _ in v}) for v in by_region.values()), default=0)
    if most < options.min_train:
        raise ConfigError(f"part {part}: {most} good part(s) with ok outputs of a region in the {len(runs)} run(s) given; "
                          f"a model needs at least {options.min_train}: capture and process more good parts")
    regions = _Regions(ws, part)
    total = len(by_region)
    for done, (k, items) in enumerate(sorted(by_region.items())):
        if progress:
            progress(done, total, f"region {k}")
        n_parts = len({r.name for r, _, _ in items})
        if n_parts < options.min_train:
            res.too_few[k] = n_parts
            continue
        params = Counter(rec.params for _, rec, _ in items)
        if len(params) > 1:
            raise ConfigError(f"part {part}: region {k}: the training outputs were made with {len(params)} different "
                              f"settings (params {', '.join(sorted(params))}); re-process the runs alike (imgpipe process --force)")
        fingerprint = next(iter(params))
        images = [_read_output(p) for _, _, p in items]
        ctx = regions.context(k)
        weights = ctx.geometry.weights if (ctx is not None and ctx.params == fingerprint
                                            and ctx.geometry.weights.shape == images[0].shape[:2]) else None
        meta = {"part": part, "region": k, "params": fingerprint,
                "output_size": [int(images[0].shape[1]), int(images[0].shape[0])],
                "aspect": regions.part.processing.aspect if weights is not None else None,
                "runs": sorted({r.name for r, _, _ in items}),
                "trained_utc": _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds")}
        try:
            model = train_model(images, weights=weights, channels=options.channels, tolerance_px=options.tolerance_px,
                                smooth_px=options.smooth_px, noise_floor=options.noise_floor, margin=options.margin,
                                min_threshold_z=options.min_threshold_z, min_train=options.min_train,
                                normalise_gain=options.normalise_gain, false_alarm_p=options.false_alarm_p,
                                highpass_px=options.highpass_px, meta=meta)
        except ValueError as e:
            raise ConfigError(f"part {part}: region {k}: {e}") from None
        path = save_model(ws.model_path(part, k), model) if save else ws.model_path(part, k)
        res.trained[k] = (n_parts, model.threshold_z, path)
        res.models[k] = model
    if progress:
        progress(total, total, "done")
    return res


# --------------------------------------------------------------------------- scoring


class Models:
    """The stored models of one part, loaded on first use; ``None`` for a region without one."""

    def __init__(self, ws: Workspace, part: int):
        self.ws, self.part = ws, part
        self._m: dict[int, Optional[VariationModel]] = {}

    def get(self, region: int) -> Optional[VariationModel]:
        if region not in self._m:
            p = self.ws.model_path(self.part, region)
            self._m[region] = load_model(p) if p.is_file() else None
        return self._m[region]


def check_model(model: VariationModel, rec, image: np.ndarray, where: str) -> None:
    """Refuse (ConfigError, one line) an output made with other settings than the model's training outputs."""
    want = model.meta.get("params")
    h, w = image.shape[:2]
    if (w, h) != model.size or (want and rec.params != want):
        raise ConfigError(
            f"{where}: region {rec.region}: the model was trained on {model.size[0]}x{model.size[1]} px outputs with "
            f"params {want}, this output is {w}x{h} px with params {rec.params or '(none)'} (other masks, calibration, "
            f"output size, aspect or processing settings); retrain: imgpipe inspect train --part {model.meta.get('part', 'N')} RUN...")


def blob_json(b: Blob, centre_mm: Optional[Sequence[float]]) -> dict:
    """A blob as inspect.csv's ``defects`` entries hold it (numbers rounded: px 0.1, score 0.001, mm 0.01)."""
    return {"area_px": int(b.area_px), "centre_px": [round(b.centre_px[0], 1), round(b.centre_px[1], 1)],
            "score": round(b.score, 3),
            "centre_mm": None if centre_mm is None else [round(float(v), 2) for v in centre_mm]}


def _centre_mm(regions: _Regions, region: int, xy: tuple[float, float]) -> Optional[list[float]]:
    """Part-frame point (mm) under an output px, through the calibration pose and the mesh; None if unknown."""
    tw = regions.twin(region)
    ctx = regions.context(region)
    if tw is None or ctx is None:
        return None
    q = ctx.geometry.output_to_calibration() @ np.array([xy[0], xy[1], 1.0])
    gx, gy = q[0] * tw.grid_scale[0], q[1] * tw.grid_scale[1]
    pts = tw.grid_points
    ix, iy = int(round(gx)), int(round(gy))
    if not (0 <= iy < pts.shape[0] and 0 <= ix < pts.shape[1]):
        return None
    p = pts[iy, ix]
    return None if not np.isfinite(p).all() else [float(v) for v in p]


@dataclass
class RunScores:
    run: RunRef
    #: inspect.csv's rows as values (numbers as numbers, defects as a list)
    rows: list[dict[str, Any]]
    path: Path
    #: The run's report.html, written again with the defects (None: the run had no report, or writing it failed).
    report: Optional[Path] = None

    def counts(self) -> dict[str, int]:
        return dict(Counter(r["verdict"] for r in self.rows))


class OutputScorer:
    """Score one ok output at a time with its region's model: the row of inspect.csv and the anomaly PNG's bytes.

    One per part and workspace (models and region contexts load on first use); used by
    :func:`score_run` and by live scoring during a capture (:mod:`imgpipe.inspect.live`).
    """

    def __init__(self, ws: Workspace, part: int, *, models: Optional[Models] = None):
        self.models = models or Models(ws, part)
        self.regions = _Regions(ws, part)

    def score(self, rec, path: Path, where: str) -> tuple[dict[str, Any], Optional[bytes]]:
        """``rec``'s output at ``path`` scored: (inspect.csv row, anomaly PNG bytes or None when unscored).

        Raises ConfigError (one line, starting with ``where``) for an output made with other settings
        than its model's."""
        model = self.models.get(rec.region)
        if model is None:
            return {"region": rec.region, "file": rec.file, "score": None, "verdict": "unscored", "defects": []}, None
        img = _read_output(path)
        check_model(model, rec, img, where)
        s = score_output(model, img)
        defects = [blob_json(b, _centre_mm(self.regions, rec.region, b.centre_px)
                             or _centre_mm(self.regions, rec.region, b.peak_px)) for b in s.blobs]
        row = {"region": rec.region, "file": rec.file, "score": round(s.score, 4), "verdict": s.verdict,
               "defects": defects}
        ok, buf = cv2.imencode(".png", anomaly_image(s.map))
        return row, buf.tobytes()


def score_run(ws: Workspace, ref: RunRef, *, models: Optional[Models] = None, progress: Progress = None,
              write: bool = True) -> RunScores:
    """Score every ok output of a processed run with its region's model; write the anomaly maps and inspect.csv.

    Raises
    ------
    ConfigError : a run with no ok outputs, or an output made with other settings than its model's
        (:func:`check_model`), each one line.
    """
    outs = _ok_outputs(ref)
    if not outs:
        recs = _records(ref)
        what = ", ".join(f"{n} {s}" for s, n in sorted(Counter(r.status.value for r in recs).items())) or "no shots"
        raise ConfigError(f"{ref.dataset_dir}: no ok outputs to score ({what})")
    scorer = OutputScorer(ws, ref.part, models=models)
    rows: list[dict[str, Any]] = []
    pngs: list[tuple[Path, bytes]] = []
    for i, (rec, p) in enumerate(outs):
        if progress:
            progress(i, len(outs), rec.file)
        row, png = scorer.score(rec, p, str(ref.dataset_dir))
        rows.append(row)
        if png is not None:
            pngs.append((ref.dataset_dir / anomaly_name(rec.region), png))
    path = ref.dataset_dir / INSPECT_NAME
    if write:
        for q, data in pngs:
            atomic_write_bytes(q, data, fsync=False)
        atomic_write_bytes(path, inspect_csv(rows).encode("utf-8"))
    report = None
    if write and (ref.dataset_dir / REPORT_NAME).is_file():
        try:  # the report shows the defects; the scores are written whatever becomes of it
            report = write_report(ref.dataset_dir, workspace=ws.root, part=ref.part)
        except (ConfigError, ImageError, OSError):
            report = None
    if progress:
        progress(len(outs), len(outs), "done")
    return RunScores(run=ref, rows=rows, path=path, report=report)


# --------------------------------------------------------------------------- evaluation


#: Size classes of a defect by its area in the output where it shows largest, output px.
SIZE_CLASSES = ((0, 25, "<25 px"), (25, 100, "25-100 px"), (100, 400, "100-400 px"), (400, math.inf, ">=400 px"))


@dataclass
class EvalResult:
    images: int = 0
    defective_images: int = 0
    image_auroc: float = math.nan
    pixel_auroc: float = math.nan
    aupro: float = math.nan
    defects_visible: int = 0
    defects_found: int = 0
    false_alarms: int = 0
    by_kind: dict[str, tuple[int, int]] = field(default_factory=dict)  # kind -> (found, visible)
    by_size: dict[str, tuple[int, int]] = field(default_factory=dict)
    unscored: int = 0
    #: good outputs (no truth defect) called defect, of good outputs
    good_called_defect: tuple[int, int] = (0, 0)

    @property
    def detection_rate(self) -> float:
        return self.defects_found / self.defects_visible if self.defects_visible else math.nan

    @property
    def false_alarms_per_image(self) -> float:
        return self.false_alarms / self.images if self.images else math.nan

    def to_json(self) -> dict[str, Any]:
        def num(v):
            return None if v is None or (isinstance(v, float) and not math.isfinite(v)) else round(v, 4)

        return {"images": self.images, "defective_images": self.defective_images, "unscored": self.unscored,
                "image_auroc": num(self.image_auroc), "pixel_auroc": num(self.pixel_auroc), "aupro_30": num(self.aupro),
                "defects_visible": self.defects_visible, "defects_found": self.defects_found,
                "detection_rate": num(self.detection_rate), "false_alarms": self.false_alarms,
                "false_alarms_per_image": num(self.false_alarms_per_image),
                "good_called_defect": list(self.good_called_defect),
                "by_kind": {k: {"found": f, "visible": v} for k, (f, v) in sorted(self.by_kind.items())},
                "by_size": {k: {"found": f, "visible": v} for k, (f, v) in self.by_size.items()}}


def evaluate_maps(maps: Sequence[np.ndarray], truths: Sequence[Optional[np.ndarray]], supports: Sequence[np.ndarray],
                  kinds: Sequence[dict[int, str]], parts: Sequence[Any]) -> EvalResult:
    """The metrics of scored outputs against their truth.

    Parameters
    ----------
    maps : per output, (H, W) score in threshold units (> 1 = defect). truths : per output, (H, W)
        int defect-id labels (0 = none) in output px, or None (no defect). supports : per output, the
        scored pixels (bool). kinds : per output, defect id -> kind. parts : per output, which part
        (run) it shows: a defect is one (part, id), found when any of its outputs finds it.

    A visible defect (truth pixels in the support) is found when a blob (pixels > 1) touches its
    truth pixels grown by 2 px; a blob touching no grown truth pixel is a false alarm.
    """
    res = EvalResult(images=len(maps))
    eight = np.ones((3, 3), np.uint8)
    grow = np.ones((5, 5), np.uint8)
    seen: dict[tuple[Any, int], list] = {}  # (part, id) -> [found, max area, kind]
    tmaps, img_scores, img_labels = [], [], []
    good_n = good_bad = 0
    for m, t, sup, kd, part in zip(maps, truths, supports, kinds, parts):
        t = np.zeros(m.shape, np.int32) if t is None else np.where(sup, t, 0)
        tmaps.append(t)
        has = bool(t.any())
        img_scores.append(float(m.max()))
        img_labels.append(has)
        above = (m > 1.0).astype(np.uint8)
        if not has:
            good_n += 1
            good_bad += int(above.any())
        touched = np.zeros(m.shape, bool)
        for i in np.unique(t[t > 0]):
            ti = (t == i).astype(np.uint8)
            gi = cv2.dilate(ti, grow) > 0
            touched |= gi
            hit = bool((above.astype(bool) & gi).any())
            key = (part, int(i))
            e = seen.setdefault(key, [False, 0, kd.get(int(i), "?")])
            e[0] = e[0] or hit
            e[1] = max(e[1], int(ti.sum()))
        if above.any():
            n, lab = cv2.connectedComponents(above, connectivity=8)
            hit_labels = set(np.unique(lab[touched & (lab > 0)]).tolist())
            res.false_alarms += (n - 1) - len(hit_labels)
    res.defective_images = sum(img_labels)
    res.good_called_defect = (good_bad, good_n)
    res.image_auroc = _metrics.image_auroc(img_scores, img_labels)
    res.pixel_auroc = _metrics.pixel_auroc(maps, tmaps, supports)
    try:
        res.aupro = _metrics.aupro(maps, tmaps, supports)
    except ValueError:
        res.aupro = math.nan
    res.defects_visible = len(seen)
    res.defects_found = sum(1 for e in seen.values() if e[0])
    for found, area, kind in seen.values():
        f, v = res.by_kind.get(kind, (0, 0))
        res.by_kind[kind] = (f + int(found), v + 1)
        for lo, hi, name in SIZE_CLASSES:
            if lo <= area < hi:
                f, v = res.by_size.get(name, (0, 0))
                res.by_size[name] = (f + int(found), v + 1)
    res.by_size = {name: res.by_size[name] for _, _, name in SIZE_CLASSES if name in res.by_size}
    return res


@dataclass(frozen=True)
class TruthItem:
    """One ok output of a simulated run with its truth in output px (what evaluation scores)."""

    run: str
    record: Any
    image: np.ndarray
    labels: Optional[np.ndarray]  # int32 defect ids, output px; None: no defect
    kinds: dict


def truth_items(ws: Workspace, refs: Sequence[RunRef], *, progress: Progress = None) -> list[TruthItem]:
    """Every ok output of simulated runs (of one part) with its truth labels in output px.

    Raises
    ------
    ConfigError : runs of several parts, a part without a mesh, no ok outputs, or a shot without its truth.
    """
    parts = {r.part for r in refs}
    if len(parts) != 1:
        raise ConfigError(f"evaluate runs of one part at a time; got parts {sorted(parts)}")
    part = parts.pop()
    labels = TruthLabels(ws)
    labels.part(part)  # a part without a mesh: one line
    work = [(ref, rec, p) for ref in refs for rec, p in _ok_outputs(ref)]
    if not work:
        raise ConfigError(f"no ok outputs in the {len(refs)} run(s) given")
    items = []
    for i, (ref, rec, p) in enumerate(work):
        if progress:
            progress(i, len(work), f"{ref.name}/{rec.file}")
        truth = labels.truth(part, ref.name, rec)
        if truth is None or rec.matrix is None:
            raise ConfigError(f"{ref.dataset_dir}: {rec.file}: no truth beside the shot, or no matrix "
                              "(imgpipe inspect evaluate needs simulated runs and their capture folders)")
        lab, _ = labels.labels(part, ref.name, rec, truth)
        items.append(TruthItem(ref.name, rec, _read_output(p), lab,
                               {int(d["id"]): str(d["kind"]) for d in truth.get("defects", [])}))
    return items


def evaluate_items(items: Sequence[TruthItem], model_of: Callable[[int], Optional[VariationModel]], *,
                   where: str = "") -> EvalResult:
    """The metrics of outputs with their truth (:func:`truth_items`), each scored by its region's model
    (``model_of(region)``, None: unscored)."""
    maps, truths, supports, kinds, owners = [], [], [], [], []
    unscored = 0
    for it in items:
        model = model_of(it.record.region)
        if model is None:
            unscored += 1
            continue
        check_model(model, it.record, it.image, where or it.run)
        maps.append(score_output(model, it.image).map)
        truths.append(it.labels)
        supports.append(model.support)
        kinds.append(it.kinds)
        owners.append(it.run)
    res = evaluate_maps(maps, truths, supports, kinds, owners)
    res.unscored = unscored
    return res


def evaluate_runs(ws: Workspace, refs: Sequence[RunRef], *, models: Optional[Models] = None,
                  progress: Progress = None) -> EvalResult:
    """Score the ok outputs of simulated runs and measure the detector against the twin's truth.

    Each output's truth is the twin's defect labels of its shot (re-rendered from the truth beside
    it) through the output's own warp (:func:`imgpipe.dataset.truth_labels.defect_labels`).

    Raises
    ------
    ConfigError : a run of a real cell (a shot without its truth), runs of several parts, no model,
        or an output made with other settings than its model's.
    """
    part = refs[0].part if refs else None
    models = models or Models(ws, part)
    work = [(ref, rec) for ref in refs for rec, _ in _ok_outputs(ref)]
    if work and not any(models.get(rec.region) for _, rec in work):
        raise ConfigError(f"{ws.models_dir(part)}: no model for any region of these outputs; "
                          f"train first (imgpipe inspect train --part {part} RUN...)")
    items = truth_items(ws, refs, progress=progress)
    if progress:
        progress(len(items), len(items), "metrics")
    return evaluate_items(items, models.get)
