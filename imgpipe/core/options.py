"""The core's options as a part's TOML sets them: registration limits and model, QA thresholds, output aspect.

Frozen dataclasses and literal names only, without OpenCV: :mod:`imgpipe.config`
validates TOML into these types, and a command that reads the configuration
but processes no image (``imgpipe plan``) does not pay OpenCV's import.
The modules that use them re-export them: :class:`imgpipe.core.register.Limits`,
:class:`imgpipe.core.qa.QAThresholds`, ``imgpipe.core.output.Aspect``.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Annotated, Literal, get_args

from annotated_types import Ge, Gt, Le, Lt

from imgpipe.core._options import check_bounds

__all__ = ["Limits", "ModelName", "MODEL_NAMES", "QAThresholds", "Aspect", "ASPECTS"]

#: The transform models :func:`imgpipe.core.register.register` fits; the one list every other module (config, CLI) uses.
ModelName = Literal["auto", "similarity", "affine", "homography"]
MODEL_NAMES: tuple[str, ...] = get_args(ModelName)


@dataclass(frozen=True)
class Limits:
    """Plausibility limits of a registration fit (shot -> calibration image).

    A fit outside any of them is not an output: :func:`~imgpipe.core.register.register` returns
    ``ok=False`` with the failed check as the reason.

    Attributes
    ----------
    max_rotation_deg : largest rotation, deg.
    max_shift_px : largest shift of the image centre, full-resolution px.
    max_scale_change : largest relative scale change, ``|scale - 1|``.
    max_nonaffine_px : largest corner displacement, full-resolution px,
        between the fit and its best affine approximation.
    min_inliers : fewest SIFT inliers.
    min_inlier_ratio : fewest inliers per match, 0..1.
    max_rmse_px : largest inlier RMSE, full-resolution px.
    """

    max_rotation_deg: Annotated[float, Gt(0), Le(180)] = 10.0
    max_shift_px: Annotated[float, Gt(0), Le(100_000)] = 600.0
    max_scale_change: Annotated[float, Gt(0), Lt(1)] = 0.10
    max_nonaffine_px: Annotated[float, Ge(0), Le(100_000)] = 80.0
    min_inliers: Annotated[int, Ge(4), Le(1_000_000)] = 25
    min_inlier_ratio: Annotated[float, Ge(0), Le(1)] = 0.20
    max_rmse_px: Annotated[float, Gt(0), Le(1000)] = 3.0

    def __post_init__(self) -> None:
        check_bounds(self)


@dataclass(frozen=True)
class QAThresholds:
    """Per-shot image-quality thresholds, judged inside the mask (a part's ``[qa]``).

    Attributes
    ----------
    min_sharpness_ratio : sharpness of the shot over that of its calibration image.
    max_clipped_dark, max_clipped_bright : fraction (0..1) of masked pixels at
        or below ``dark_level`` / at or above ``bright_level`` (8-bit luma).
    dark_level, bright_level : the 8-bit luma at or below / at or above which a
        masked pixel counts as clipped.
    min_median_luma, max_median_luma : bounds of the median 8-bit luma.
    max_glare_fraction : saturated fraction (0..1) of the masked pixels.
    max_glare_blob_px : largest saturated blob, output px.
    """

    min_sharpness_ratio: Annotated[float, Gt(0), Le(100)] = 0.6
    max_clipped_dark: Annotated[float, Ge(0), Le(1)] = 0.02
    max_clipped_bright: Annotated[float, Ge(0), Le(1)] = 0.01
    dark_level: Annotated[int, Ge(0), Le(255)] = 3
    bright_level: Annotated[int, Ge(0), Le(255)] = 252
    min_median_luma: Annotated[float, Ge(0), Le(255)] = 25.0
    max_median_luma: Annotated[float, Ge(0), Le(255)] = 230.0
    max_glare_fraction: Annotated[float, Ge(0), Le(1)] = 0.005
    max_glare_blob_px: Annotated[int, Ge(0), Le(8192 * 8192)] = 60

    def __post_init__(self) -> None:
        check_bounds(self)


#: How the mask's bounding box fills the output: ``stretch`` to the whole output, or ``pad`` (keep the
#: aspect ratio, letterbox with black).
Aspect = Literal["stretch", "pad"]
ASPECTS: tuple[str, ...] = get_args(Aspect)
