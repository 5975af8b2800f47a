"""Defect models: train per-region variation models on good parts, score outputs, evaluate against the twin's truth.

Arrays in, arrays out (usable from a notebook without a workspace):
:func:`train_model` (good outputs -> :class:`VariationModel`), :func:`score_output` (a model and
an output -> :class:`Scored`: per-pixel score map, image score, verdict, :class:`Blob` s),
:func:`anomaly_image` (a score map -> the 8-bit anomaly PNG's pixels),
:func:`save_model` / :func:`load_model`, and the metrics :func:`image_auroc`,
:func:`pixel_auroc`, :func:`aupro`, :func:`pro_curve`.

The workspace side (models/, inspect.csv, the CLI's functions) is :mod:`imgpipe.inspect.run`.
Frames: output px throughout (the region's output image), part frame mm for ``centre_mm``.
"""

from imgpipe.inspect._metrics import aupro, image_auroc, pixel_auroc, pro_curve, trapezoid
from imgpipe.inspect._model import (
    ANOMALY_LEVELS_PER_THRESHOLD,
    CHANNELS,
    FALSE_ALARM_P,
    HIGHPASS_PX,
    MAD_TO_SIGMA,
    Blob,
    Scored,
    VariationModel,
    anomaly_image,
    blobs_of,
    gumbel_quantile,
    imaged,
    remove_shading,
    score_map,
    score_output,
    train_model,
)
from imgpipe.inspect._store import MODEL_VERSION, load_model, save_model

__all__ = [
    "aupro", "image_auroc", "pixel_auroc", "pro_curve", "trapezoid",
    "ANOMALY_LEVELS_PER_THRESHOLD", "CHANNELS", "FALSE_ALARM_P", "HIGHPASS_PX", "MAD_TO_SIGMA", "Blob", "Scored", "VariationModel", "anomaly_image",
    "blobs_of", "gumbel_quantile", "imaged", "remove_shading", "score_map", "score_output", "train_model",
    "MODEL_VERSION", "load_model", "save_model",
]
