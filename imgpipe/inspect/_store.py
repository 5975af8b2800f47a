"""A region's model on disk: ``models/part_<N>/region_<kk>.npz`` (see :mod:`imgpipe.workspace`).

One ``.npz`` (NumPy's zip of arrays), written atomically:

- ``lo``, ``hi``, ``spread``: float32 (H, W[, 3]), grey levels, output px (:class:`VariationModel`);
- ``centre``: float32 (H, W[, 3]), the per-pixel median (the gain normalisation's reference);
- ``support``: bool (H, W); ``held_out_scores``: float64 (N,), robust z;
- ``meta``: a 0-d unicode array holding one JSON object: ``version`` (1), ``threshold_z``,
  ``channels``, ``tolerance_px``, ``smooth_px``, ``noise_floor``, ``margin``, ``n_train``,
  ``normalise_gain``, ``false_alarm_p`` (absent in a model trained before it: 0, the largest held-out score),
  ``highpass_px`` (absent before 25 Dec 2026: 0, no shading removed), and the
  provenance: ``part``, ``region``, ``params`` (manifest.csv's fingerprint of the outputs trained
  on), ``output_size`` [w, h] px, ``aspect``, ``runs`` (the training runs), ``trained_utc``.
"""

from __future__ import annotations

import io
import json
import zipfile
from pathlib import Path

import numpy as np

from imgpipe.errors import ConfigError
from imgpipe.imageio import atomic_write_bytes
from imgpipe.inspect._model import VariationModel

__all__ = ["MODEL_VERSION", "save_model", "load_model"]

MODEL_VERSION = 1
_OPTIONS = ("threshold_z", "channels", "tolerance_px", "smooth_px", "noise_floor", "margin", "n_train", "normalise_gain",
            "false_alarm_p", "highpass_px")


def save_model(path: Path | str, model: VariationModel) -> Path:
    """Write ``model`` atomically to ``path`` (``.npz``); returns the path."""
    meta = {"version": MODEL_VERSION, **{k: getattr(model, k) for k in _OPTIONS}, **model.meta}
    buf = io.BytesIO()
    centre = model.centre if model.centre is not None else 0.5 * (model.lo + model.hi)
    np.savez_compressed(buf, lo=model.lo, hi=model.hi, spread=model.spread, support=model.support, centre=centre,
                        held_out_scores=np.asarray(model.held_out_scores, np.float64), meta=np.array(json.dumps(meta)))
    path = Path(path)
    atomic_write_bytes(path, buf.getvalue())
    return path


def load_model(path: Path | str) -> VariationModel:
    """Read a model written by :func:`save_model`.

    Raises
    ------
    ConfigError : missing, unreadable or of another version (one line naming the file).
    """
    path = Path(path)
    try:
        with np.load(path, allow_pickle=False) as z:
            meta = json.loads(str(z["meta"]))
            arrays = {k: z[k] for k in ("lo", "hi", "spread", "support", "held_out_scores", "centre")}
    except FileNotFoundError:
        raise ConfigError(f"{path}: no model; train one (imgpipe inspect train --part N RUN...)") from None
    except (OSError, KeyError, ValueError, zipfile.BadZipFile, json.JSONDecodeError) as e:
        raise ConfigError(f"{path}: not a readable imgpipe model ({type(e).__name__}); train it again") from None
    if not isinstance(meta, dict) or meta.get("version") != MODEL_VERSION:
        raise ConfigError(f"{path}: model version {meta.get('version') if isinstance(meta, dict) else '?'}; "
                          f"expected {MODEL_VERSION}; train it again")
    opts = {k: meta.pop(k) for k in _OPTIONS if k in meta}
    meta.pop("version", None)
    return VariationModel(lo=arrays["lo"], hi=arrays["hi"], spread=arrays["spread"], support=arrays["support"].astype(bool),
                          centre=arrays["centre"],
                          held_out_scores=tuple(float(v) for v in arrays["held_out_scores"]), meta=meta, **opts)
