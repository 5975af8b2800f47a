"""Which plausibility limits a one-off pair (``imgpipe register``) is checked against.

In a cell the part moves little between shots, so registration restricts matching to the motion
the part's ``[processing.limits]`` allow and refuses fits outside them. A pair from outside a
cell (a hand-held shot, a part turned on the bench) moves more: :data:`NO_LIMITS` lifts the
motion limits (rotation, shift, scale, non-affine part) and keeps the fit-quality ones
(inliers, inlier ratio, RMSE), which say whether the fit is a fit at all.
"""

from __future__ import annotations

from typing import Optional

from imgpipe.config import Limits, load_workspace_part
from imgpipe.workspace import Workspace

__all__ = ["NO_LIMITS", "pair_limits"]

#: Motion unrestricted (any rotation; shifts and corner moves up to 100,000 px, beyond any sensor; scale within a factor of 100).
NO_LIMITS = Limits(max_rotation_deg=180.0, max_shift_px=100_000.0, max_scale_change=0.99, max_nonaffine_px=100_000.0)


def pair_limits(workspace: Optional[Workspace], part: Optional[int], *, no_limits: bool = False) -> Limits:
    """The limits for one pair: :data:`NO_LIMITS`, else part ``part``'s ``[processing.limits]``
    (needs ``workspace``), else the defaults.

    Raises
    ------
    ConfigError : the part's part.toml is missing or invalid (the message names the file and key).
    """
    if no_limits:
        return NO_LIMITS
    if part is not None:
        if workspace is None:
            raise ValueError("pair_limits: --part needs a workspace")
        return load_workspace_part(workspace, part).processing.limits
    return Limits()
