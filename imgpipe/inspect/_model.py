"""The per-region variation model: a robust centre and spread per output pixel, learnt from good parts.

The outputs of one region align across parts (registration leaves ~0.15 px), so a good part's
output pixel is predictable from the same pixel of other good parts: this is MVTec HALCON's
variation model (``train_variation_model`` / ``compare_variation_model``), made robust:

- centre: the per-pixel median of the training outputs (grey levels, 0..255);
- spread: the per-pixel MAD, times 1.4826 (a standard deviation for Gaussian noise), combined
  with a floor (``noise_floor``, grey levels) so that a pixel that never varied in training does
  not turn one grey level into an alarm: ``spread = sqrt((1.4826 MAD)^2 + floor^2)``;
- tolerance for residual misalignment: a pixel is normal when it lies inside the range of the
  centre over a (2 ``tolerance_px`` + 1)^2 window (a grey erosion / dilation of the centre), so a
  0.5-1 px shift of an edge does not show;
- per-pixel score: the distance outside that range over the (window-max) spread, a robust
  z-score, box-averaged over ``smooth_px`` to suppress single-pixel noise, then divided by the
  model's threshold. **A score of 1.0 is the decision threshold**: pixels above it form the
  defect blobs, and an output whose largest score exceeds it is a ``defect``.

Before any of this each output is divided by its gain to the per-pixel median (the median ratio
over the lit support px; ``normalise_gain``): part-to-part albedo and run-to-run light move every
pixel alike and would otherwise widen every spread. Then its shading is taken off (``highpass_px``):
the output minus its Gaussian blur of that sigma over the support (a normalised convolution, so the
mask's edge is not a step). Each part's own coarse grain and the light's slow changes across a view
vary from part to part by tens of grey levels; left in, they set the spread, and a pit or a scratch
(a few px across) hides under it. On the twin's vane at full size, 20 good parts: defects found
37 → 51 of 54, image AUROC 0.81 → 0.94 (docs: inspect). A dent, a slow change of shading itself, is
what this gives up (pixel AUROC on dents 0.91, against 0.998 on pits and scratches).

The threshold is chosen by cross-fitting on the training parts: each fold's outputs are scored
against a model of the other folds, a Gumbel (the law of a maximum: an image score is the largest
of many pixels' scores) is fitted to those held-out good scores, and the threshold is ``margin``
times its ``1 - false_alarm_p`` quantile (at least ``min_threshold_z``): the score a new good part
exceeds with probability ``false_alarm_p`` if it differs from the training parts as they differ
from one another. It does not grow with the number of parts, as the largest held-out score (the
rule until 24 Dec 2026) did: the largest of n grows as ln n. The defaults (shading off at 4 px, tolerance 1 px,
3 px box, floor 2 grey levels, margin 1.0, false-alarm share 0.01, grey, gain normalised) were chosen on
the twin (25 Dec 2026; before: no shading removal, tolerance 2 px): docs/concepts/inspect.md.

Frames: everything is in output px (the region's 500x500 output, pixel centres at integers).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Optional, Sequence

import cv2
import numpy as np

from imgpipe.core.masks import mask_from_image

__all__ = ["VariationModel", "Blob", "Scored", "train_model", "score_output", "score_map", "MAD_TO_SIGMA",
           "CHANNELS"]

#: 1 / Phi^-1(3/4): the MAD of Gaussian noise times this is its standard deviation.
MAD_TO_SIGMA = 1.4826
#: "grey" scores the luma (BT.601); "colour" scores each of B, G, R and keeps the largest score.
CHANNELS = ("grey", "colour")


@dataclass(frozen=True)
class VariationModel:
    """One region's model (output px). Make it with :func:`train_model`.

    Attributes
    ----------
    lo, hi : (H, W[, 3]) float32, the centre's range over the tolerance window, grey levels.
    spread : (H, W[, 3]) float32, the spread (robust sigma with the floor) over the window, grey levels.
    support : (H, W) bool, the pixels scored (inside the region's mask in every training output).
    threshold_z : the robust z-score (after smoothing) that is the decision threshold (score 1.0).
    channels : "grey" or "colour". tolerance_px, smooth_px, noise_floor, margin : the training options.
    centre, normalise_gain : the per-pixel median and whether outputs are first divided by their
        gain to it (a robust ratio: the median of output / centre over the support).
    n_train : training outputs. held_out_scores : the cross-fitted image scores of the training
        outputs, in z (not divided by the threshold), one per output.
    meta : free-form provenance (part, region, params fingerprint, output size, runs...).
    false_alarm_p : the threshold's share of good outputs above it, by the Gumbel fit (0: the
        largest held-out score, the old rule).
    highpass_px : sigma of the shading removed from each output (:func:`remove_shading`), output px; 0: none.
    """

    lo: np.ndarray
    hi: np.ndarray
    spread: np.ndarray
    support: np.ndarray
    threshold_z: float
    channels: str = "grey"
    tolerance_px: int = 2
    smooth_px: int = 3
    noise_floor: float = 2.0
    margin: float = 1.0
    n_train: int = 0
    held_out_scores: tuple[float, ...] = ()
    meta: dict = field(default_factory=dict)
    #: (H, W[, 3]) float32 the per-pixel median, grey levels: the reference of the gain normalisation.
    centre: Optional[np.ndarray] = None
    #: Divide each output by its gain to the centre before scoring (part-to-part albedo, run-to-run light).
    normalise_gain: bool = False
    false_alarm_p: float = 0.0
    #: Sigma (output px) of the shading taken off each output before scoring; 0: none (a model trained
    #: before 25 Dec 2026).
    highpass_px: float = 0.0
    #: The support's Gaussian blur at ``highpass_px`` (:func:`support_blur`), made once here: every score reuses it.
    _support_blur: Optional[np.ndarray] = field(default=None, init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        if self.highpass_px > 0:
            object.__setattr__(self, "_support_blur", support_blur(self.support, self.highpass_px))

    @property
    def size(self) -> tuple[int, int]:
        """(width, height) px of the outputs this model scores."""
        return int(self.support.shape[1]), int(self.support.shape[0])


@dataclass(frozen=True)
class Blob:
    """One connected set of output pixels scoring above the threshold (8-connected).

    area_px : pixels. centre_px : (x, y) output px, the blob's centroid. score : its largest
    score (threshold units: > 1). bbox_px : (x, y, w, h) output px. peak_px : (x, y) output px of
    its largest score.
    """

    area_px: int
    centre_px: tuple[float, float]
    score: float
    bbox_px: tuple[int, int, int, int]
    peak_px: tuple[int, int] = (0, 0)


@dataclass(frozen=True)
class Scored:
    """What :func:`score_output` finds in one output.

    map : (H, W) float32 per-pixel score in threshold units (0 outside the support). score : its
    maximum. verdict : "good" or "defect". blobs : the defect blobs, largest score first.
    """

    map: np.ndarray
    score: float
    verdict: str
    blobs: tuple[Blob, ...]


def _planes(image: np.ndarray, channels: str) -> np.ndarray:
    """(H, W) float32 luma or (H, W, 3) float32 BGR of an output image."""
    img = np.asarray(image)
    if channels not in CHANNELS:
        raise ValueError(f"channels must be one of {', '.join(CHANNELS)}, not {channels!r}")
    if channels == "grey":
        if img.ndim == 3:
            img = cv2.cvtColor(img, cv2.COLOR_BGR2GRAY)
        return img.astype(np.float32)
    if img.ndim == 2:
        img = cv2.cvtColor(img, cv2.COLOR_GRAY2BGR)
    return img.astype(np.float32)


#: An output's exact-0 patches at least this wide (output px) are outside the shot, not dark surface: the
#: output warp fills what the shot does not cover with 0 (a dark pit is a few px and rarely exactly 0).
_UNIMAGED_MIN_PX = 7
#: ... widened by this (output px): the warp's interpolation blends the fill into the frame's edge.
_UNIMAGED_GROW_PX = 2


def imaged(image: np.ndarray, support: np.ndarray) -> np.ndarray:
    """(H, W) bool: the output px the shot covered. The output warp fills the rest with 0 (a region
    near the frame's edge, with a landing error that moves the view): runs of exact 0 in every channel
    inside ``support`` (the model's scored px; outside it the mask's 0 are expected) at least
    :data:`_UNIMAGED_MIN_PX` wide, widened by :data:`_UNIMAGED_GROW_PX`, are left out. Such px say
    nothing of the surface, and scored they read as the largest anomaly of the output."""
    zero = ~mask_from_image(np.asarray(image))
    inside = zero & support
    if not inside.any():
        return np.ones(zero.shape, bool)
    # The fill runs on from the mask's own 0 outside the support: open the whole image's 0, keep what is
    # inside, near a 0 that is inside (the mask's 0 alone, widened, must not eat the support's edge).
    runs = cv2.morphologyEx(zero.astype(np.uint8), cv2.MORPH_OPEN, np.ones((_UNIMAGED_MIN_PX,) * 2, np.uint8))
    grow = np.ones((2 * _UNIMAGED_GROW_PX + 1,) * 2, np.uint8)
    unseen = (cv2.dilate(runs, grow) > 0) & (cv2.dilate(inside.astype(np.uint8), grow) > 0) & support
    return ~unseen


#: Pixels darker than this in the centre (grey levels) carry no gain information (background, shadow).
_GAIN_MIN_LEVEL = 16.0


def _gain(planes: np.ndarray, centre: np.ndarray, support: np.ndarray) -> float:
    """An output's brightness relative to the centre: the median ratio over lit support px (every 3rd)."""
    sel = support if planes.ndim == 2 else np.repeat(support[..., None], planes.shape[2], axis=2)
    c = centre[sel][::3]
    x = planes[sel][::3]
    lit = c > _GAIN_MIN_LEVEL
    if lit.sum() < 16:
        return 1.0
    g = float(np.median(x[lit] / c[lit]))
    return g if 0.2 < g < 5 else 1.0


def support_blur(support: np.ndarray, sigma_px: float) -> np.ndarray:
    """(H, W) float32: the Gaussian blur (sigma ``sigma_px``, output px) of ``support`` as 0/1, the
    normalisation of :func:`remove_shading` (the same for every output of a region)."""
    return cv2.GaussianBlur(support.astype(np.float32), (0, 0), float(sigma_px))


def remove_shading(planes: np.ndarray, support: np.ndarray, sigma_px: float, *,
                   blurred_support: Optional[np.ndarray] = None) -> np.ndarray:
    """``planes`` (H, W[, C]) float32 minus their Gaussian blur of ``sigma_px`` (output px) over ``support``
    (a normalised convolution: pixels outside the support neither count nor are counted), 0 outside it.
    ``sigma_px`` 0: ``planes`` unchanged. ``blurred_support``: :func:`support_blur` of the same support and
    sigma, when the caller has it (computed here otherwise)."""
    if sigma_px <= 0:
        return planes
    w = support.astype(np.float32)
    wc = w if planes.ndim == 2 else w[..., None]
    den = support_blur(support, sigma_px) if blurred_support is None else blurred_support
    num = cv2.GaussianBlur(planes * wc, (0, 0), float(sigma_px))
    if planes.ndim == 3:
        den = den[..., None]
    out = planes - num / np.maximum(den, np.float32(1e-3))
    out *= wc
    return out


def _window(r: int) -> Optional[np.ndarray]:
    return None if r <= 0 else np.ones((2 * r + 1, 2 * r + 1), np.uint8)


def _median_rows(x: np.ndarray, *, inplace: bool = False) -> np.ndarray:
    """Median of each row of a (P, N) float32 array: a sort along the contiguous axis (N is small,
    ~20x faster than ``np.median(stack, axis=0)`` on a (N, H, W) stack). ``inplace`` sorts ``x`` itself."""
    if inplace:
        x.sort(axis=1)
        y = x
    else:
        y = np.sort(x, axis=1)
    n = y.shape[1]
    return y[:, n // 2] if n % 2 else 0.5 * (y[:, n // 2 - 1] + y[:, n // 2])


def _centre_and_spread(cols: np.ndarray, shape: tuple, *, tolerance_px: int, noise_floor: float):
    """(lo, hi, spread), each of ``shape`` (H, W[, C]), of a (P, N) float32 matrix: one row per
    output px (and channel), one column per training output."""
    med = _median_rows(cols)
    dev = cols - med[:, None]
    np.abs(dev, out=dev)
    mad = _median_rows(dev, inplace=True)
    med = med.reshape(shape).astype(np.float32)
    spread = np.sqrt((MAD_TO_SIGMA * mad.reshape(shape)) ** 2 + np.float32(noise_floor) ** 2).astype(np.float32)
    k = _window(tolerance_px)
    if k is None:
        return med, med.copy(), spread
    return cv2.erode(med, k), cv2.dilate(med, k), cv2.dilate(spread, k)


def _z(planes: np.ndarray, lo, hi, spread, support, smooth_px: int) -> np.ndarray:
    """Smoothed robust z-map (H, W) float32, 0 outside the support."""
    dev = np.maximum(np.maximum(planes - hi, lo - planes), 0.0)
    z = dev / spread
    if z.ndim == 3:
        z = z.max(axis=2)
    z[~support] = 0.0
    if smooth_px > 1:
        z = cv2.blur(z, (smooth_px, smooth_px), borderType=cv2.BORDER_CONSTANT)
        z[~support] = 0.0
    return z


#: The threshold's default share of good outputs above it (:func:`train_model`), chosen on the twin
#: (docs: inspect).
FALSE_ALARM_P = 0.01
#: The default sigma (output px) of the shading taken off each output (:func:`remove_shading`), chosen on the twin.
HIGHPASS_PX = 4.0
#: Euler-Mascheroni: the mean of a standard Gumbel.
_EULER = 0.5772156649


def gumbel_quantile(scores: Sequence[float], p: float) -> float:
    """The ``1 - p`` quantile of a Gumbel (maximum) distribution fitted to ``scores`` by L-moments:
    scale b = l2 / ln 2, location m = l1 - 0.5772 b; returns m - b ln(-ln(1 - p)).

    An output's image score is the largest of many pixels' scores, an extreme value; the fit to the
    held-out good scores gives the score a good part exceeds with probability ``p``, whatever their
    number (the largest of n scores grows as ln n). Needs at least 2 scores.
    """
    x = np.sort(np.asarray(scores, np.float64))
    n = len(x)
    if n < 2 or not np.isfinite(x).all() or not 0 < p < 1:
        raise ValueError("gumbel_quantile: expected >= 2 finite scores and 0 < p < 1")
    l1 = x.mean()
    l2 = float(np.sum((2 * np.arange(n) - (n - 1)) * x)) / (n * (n - 1))  # half the mean absolute pairwise difference
    b = l2 / np.log(2.0)
    return float(l1 - _EULER * b - b * np.log(-np.log1p(-p)))


def train_model(
    images: Sequence[np.ndarray],
    *,
    weights: Optional[np.ndarray] = None,
    channels: str = "grey",
    tolerance_px: int = 1,
    smooth_px: int = 3,
    noise_floor: float = 2.0,
    margin: float = 1.0,
    min_threshold_z: float = 3.0,
    folds: int = 4,
    min_train: int = 5,
    normalise_gain: bool = True,
    false_alarm_p: float = FALSE_ALARM_P,
    highpass_px: float = HIGHPASS_PX,
    meta: Optional[dict] = None,
) -> VariationModel:
    """Learn a region's variation model from good parts' outputs.

    Parameters
    ----------
    images : N (H, W) or (H, W, 3) uint8 outputs of the region, one per good part, all one size.
    weights : (H, W) mask coverage of each output px, 0..1 (the region's output geometry's
        ``weights``); pixels at >= 0.5 are scored. None: the pixels non-zero in every image.
    channels : "grey" (luma) or "colour" (the largest of the B, G, R scores).
    tolerance_px : residual misalignment tolerated, output px (the centre's range over a
        (2 r + 1)^2 window). smooth_px : box filter width of the z-map, px (1 = none).
    noise_floor : smallest spread, grey levels. margin : the threshold over the held-out scores' quantile.
    false_alarm_p : that quantile is ``1 - false_alarm_p`` of the Gumbel fitted to the held-out scores
        (:func:`gumbel_quantile`); 0: the largest held-out score instead (grows with the parts).
    min_threshold_z : the threshold is at least this robust z. folds : cross-fitting folds.
    min_train : fewest outputs a model is made from.
    normalise_gain : divide each output by its gain to the per-pixel median first (part-to-part
        albedo and run-to-run light change every pixel alike; without it they widen every spread).
    highpass_px : then take off each output's shading, its Gaussian blur of this sigma (output px;
        :func:`remove_shading`); 0: keep it.

    Raises
    ------
    ValueError : fewer than ``min_train`` images ("needs at least ..."), images of several sizes,
        or an option out of range.
    """
    n = len(images)
    if n < min_train:
        raise ValueError(f"{n} good part(s) to train on; the model needs at least {min_train}")
    if tolerance_px < 0 or smooth_px < 1 or noise_floor <= 0 or margin <= 0 or folds < 2 or not 0 <= false_alarm_p < 1 \
            or not 0 <= highpass_px <= 100:
        raise ValueError("expected tolerance_px >= 0, smooth_px >= 1, noise_floor > 0, margin > 0, folds >= 2, "
                         "0 <= false_alarm_p < 1, 0 <= highpass_px <= 100")
    planes = [_planes(im, channels) for im in images]
    shape = planes[0].shape
    if any(p.shape != shape for p in planes):
        raise ValueError(f"training images must be one size; got {sorted({p.shape for p in planes})}")
    stack = np.stack(planes)
    if weights is not None:
        w = np.asarray(weights, np.float32)
        if w.shape != shape[:2]:
            raise ValueError(f"weights must be the images' size {shape[:2]}; got {w.shape}")
        support = w >= 0.5
    else:
        raw = stack if stack.ndim == 3 else stack.max(axis=3)
        support = (raw > 0).all(axis=0)
    # Each output's scored px: the support, less what its shot did not cover (the same array when it covered all).
    own = []
    for im in images:
        seen = imaged(im, support)
        own.append(support if seen.all() else support & seen)
    cols = np.ascontiguousarray(stack.reshape(n, -1).T)  # (P, N): per-pixel medians sort along contiguous rows
    centre = _median_rows(cols).reshape(shape).astype(np.float32)
    cut = [i for i in range(n) if own[i] is not support]
    if cut:
        # What a shot did not cover takes the others' median: it adds no spread and no score.
        for i in cut:
            gap = support & ~own[i]
            stack[i][gap] = centre[gap]
        cols = np.ascontiguousarray(stack.reshape(n, -1).T)
        centre = _median_rows(cols).reshape(shape).astype(np.float32)
    if normalise_gain:
        gains = np.array([_gain(stack[i], centre, own[i]) for i in range(n)], np.float32)
        stack /= gains.reshape((n,) + (1,) * (stack.ndim - 1))
        cols = np.ascontiguousarray(stack.reshape(n, -1).T)
        centre = _median_rows(cols).reshape(shape).astype(np.float32)
    if highpass_px > 0:
        den = support_blur(support, highpass_px)
        for i in range(n):
            stack[i] = remove_shading(stack[i], own[i], highpass_px, blurred_support=den if own[i] is support else None)
        cols = np.ascontiguousarray(stack.reshape(n, -1).T)
    lo, hi, spread = _centre_and_spread(cols, shape, tolerance_px=tolerance_px, noise_floor=noise_floor)
    # Cross-fitting: each output scored by a model that never saw it.
    k = min(folds, n)
    held = np.zeros(n, np.float64)
    order = np.arange(n)
    for f in range(k):
        test = order[f::k]
        train = np.setdiff1d(order, test)
        flo, fhi, fsp = _centre_and_spread(np.ascontiguousarray(cols[:, train]), shape, tolerance_px=tolerance_px,
                                           noise_floor=noise_floor)
        for i in test:
            held[i] = float(_z(stack[i], flo, fhi, fsp, own[i], smooth_px).max())
    tail = gumbel_quantile(held, false_alarm_p) if false_alarm_p > 0 else float(held.max())
    thr = max(min_threshold_z, margin * tail)
    return VariationModel(lo=lo, hi=hi, spread=spread, support=support, threshold_z=thr, channels=channels,
                          tolerance_px=int(tolerance_px), smooth_px=int(smooth_px), noise_floor=float(noise_floor),
                          margin=float(margin), n_train=n, held_out_scores=tuple(float(v) for v in held),
                          meta=dict(meta or {}), centre=centre, normalise_gain=bool(normalise_gain),
                          false_alarm_p=float(false_alarm_p), highpass_px=float(highpass_px))


def score_map(model: VariationModel, image: np.ndarray) -> np.ndarray:
    """(H, W) float32 per-pixel score of an output in threshold units (1.0 = the threshold); 0 outside the
    model's support and where the shot did not cover the output (:func:`imaged`).

    Raises
    ------
    ValueError : an image of another size than the model's outputs.
    """
    planes = _planes(image, model.channels)
    if planes.shape[:2] != model.support.shape:
        raise ValueError(f"output is {planes.shape[1]}x{planes.shape[0]} px; the model scores "
                         f"{model.size[0]}x{model.size[1]} px outputs")
    seen = imaged(image, model.support)
    support, blur = (model.support, model._support_blur) if seen.all() else (model.support & seen, None)
    if model.normalise_gain and model.centre is not None:
        planes /= np.float32(_gain(planes, model.centre, support))
    planes = remove_shading(planes, support, model.highpass_px, blurred_support=blur)
    z = _z(planes, model.lo, model.hi, model.spread, support, model.smooth_px)
    z *= np.float32(1.0 / model.threshold_z)
    return z


def blobs_of(score: np.ndarray, *, min_area_px: int = 1) -> tuple[Blob, ...]:
    """The 8-connected blobs of ``score > 1`` (threshold units), largest score first."""
    above = (score > 1.0).astype(np.uint8)
    if not above.any():
        return ()
    n, lab, stats, cents = cv2.connectedComponentsWithStats(above, connectivity=8)
    # the largest score of each blob, in one pass
    ys, xs = np.nonzero(lab)
    vals, ids = score[ys, xs], lab[ys, xs]
    # per blob, the index of its largest score: sort by (blob, score), take each blob's last
    order = np.lexsort((vals, ids))
    last = np.r_[np.flatnonzero(np.diff(ids[order])), len(order) - 1]
    peak = np.zeros(n, np.float64)
    peak_at = np.zeros((n, 2), np.int64)
    peak[ids[order[last]]] = vals[order[last]]
    peak_at[ids[order[last]]] = np.c_[xs[order[last]], ys[order[last]]]
    out = []
    for i in range(1, n):
        x, y, w, h, area = (int(v) for v in stats[i])
        if area < min_area_px:
            continue
        out.append(Blob(area_px=area, centre_px=(float(cents[i][0]), float(cents[i][1])), score=float(peak[i]),
                        bbox_px=(x, y, w, h), peak_px=(int(peak_at[i][0]), int(peak_at[i][1]))))
    return tuple(sorted(out, key=lambda b: -b.score))


def score_output(model: VariationModel, image: np.ndarray, *, min_area_px: int = 1) -> Scored:
    """Score one ok output against its region's model: the per-pixel map, the image score, the verdict, the blobs.

    This is the one scoring function: ``imgpipe inspect`` calls it per output from the dataset
    folder, and the shot worker can call it per ok output as it is written.

    Parameters
    ----------
    model : the region's :class:`VariationModel`.
    image : (H, W[, 3]) uint8, the output as written (BGR), output px.
    min_area_px : smallest blob kept, px.

    Returns
    -------
    :class:`Scored`: ``verdict`` is "defect" when any blob remains, else "good".

    Examples
    --------
    >>> rng = np.random.default_rng(0)
    >>> good = [np.clip(100 + rng.normal(0, 2, (64, 64)), 0, 255).astype(np.uint8) for _ in range(8)]
    >>> m = train_model(good)
    >>> bad = good[0].copy(); bad[30:34, 30:34] = 200
    >>> s = score_output(m, bad)
    >>> s.verdict, len(s.blobs)
    ('defect', 1)
    """
    z = score_map(model, image)
    blobs = blobs_of(z, min_area_px=min_area_px)
    score = float(z.max()) if z.size else 0.0
    return Scored(map=z, score=score, verdict="defect" if blobs else "good", blobs=blobs)


#: The anomaly PNG's scale: grey level = round(ANOMALY_LEVELS_PER_THRESHOLD * score), clipped to 255.
ANOMALY_LEVELS_PER_THRESHOLD = 64


def anomaly_image(score: np.ndarray) -> np.ndarray:
    """The 8-bit anomaly map of a score map: 0 normal, 64 the threshold (score 1.0), linear, 255 at >= 3.98."""
    s = np.nan_to_num(np.asarray(score, np.float32), nan=0.0, posinf=255.0, neginf=0.0)
    return np.clip(np.rint(s * ANOMALY_LEVELS_PER_THRESHOLD), 0, 255).astype(np.uint8)


__all__ += ["blobs_of", "anomaly_image", "ANOMALY_LEVELS_PER_THRESHOLD", "gumbel_quantile", "FALSE_ALARM_P", "HIGHPASS_PX",
            "remove_shading", "support_blur", "imaged"]
