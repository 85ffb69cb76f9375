"""Stereo error metrics: per-image functions and torchmetrics ``Metric`` objects that accumulate over a set.

Conventions (one place):

* ``pred``, ``gt``: ``(B, H, W)`` disparities in pixels; ``mask``: ``(B, H, W)`` bool, where ``gt`` is
  evaluated. Pixels outside the mask never count, whatever ``gt`` holds there.
* bad-t (:func:`bad_pixel_rate`): share of masked pixels with ``|pred - gt| > t``. The paper's "WTA error" is
  bad-3 of the winner-take-all disparity over non-occluded valid pixels (KITTI).
* D1 (:func:`d1_error`): KITTI's outlier rate, ``|pred - gt| > 3`` **and** ``|pred - gt| > 0.05 * gt``.
  D1 is not bad-3; never report one as the other.
* EPE (:func:`end_point_error`): mean ``|pred - gt|`` over masked pixels.
* Left-right consistency (:func:`lr_consistent_share`, :class:`LRConsistentShare`): the share of a volume's
  left pixels whose WTA disparity the right view's WTA confirms (MC-CNN's check). It needs no GT: the one
  number a set without labels gives, higher is better. It is not an error rate: a metric that is
  consistently wrong scores well, so it tells a trained metric from an untrained one or from AD, not two
  close variants apart.
* Rates are fractions in [0, 1] (multiply by 100 for percent).
* An image with no masked pixel has no error: the functions return NaN for it with a warning naming it,
  and the accumulating metrics leave it out (never 0 %, never a crash). A set with no valid image
  computes NaN.

The accumulating metrics keep only sum states (``dist_reduce_fx="sum"``), so that DDP's reduction of the
states of all ranks equals one pass over the whole set. ``reduction="images"`` (default) averages per-image
errors, as MC-CNN's and the paper's evaluation did; ``reduction="pixels"`` pools all pixels of the set.
"""

from __future__ import annotations

import warnings
from collections.abc import Sequence

import torch
from torch import nn
from torchmetrics import Metric

__all__ = [
    "bad_pixel_rate",
    "end_point_error",
    "d1_error",
    "wta_disparity",
    "right_wta_disparity",
    "discontinuity_band",
    "lr_consistent_share",
    "lr_consistent_share_of",
    "BadPixelRate",
    "EndPointError",
    "D1Error",
    "DisparityErrors",
    "LRConsistentShare",
    "REDUCTIONS",
]

REDUCTIONS = ("images", "pixels")


# -- input checks ------------------------------------------------------------------------------------
def _check_inputs(pred: torch.Tensor, gt: torch.Tensor, mask: torch.Tensor) -> None:
    for name, value in (("pred", pred), ("gt", gt), ("mask", mask)):
        if not isinstance(value, torch.Tensor):
            raise TypeError(f"{name}: expected a torch.Tensor, got {type(value).__name__}")
    if pred.dim() != 3:
        raise ValueError(f"pred: expected a (B, H, W) tensor, got shape {tuple(pred.shape)}")
    if pred.shape != gt.shape or pred.shape != mask.shape:
        raise ValueError(
            f"size mismatch: pred {tuple(pred.shape)}, gt {tuple(gt.shape)}, mask {tuple(mask.shape)} "
            "(all must be the same (B, H, W))"
        )
    if mask.dtype != torch.bool:
        raise TypeError(f"mask: expected a bool tensor, got {mask.dtype}")


def _image_name(names: Sequence[str] | None, index: int) -> str:
    return repr(names[index]) if names is not None and index < len(names) else f"#{index} of the batch"


# -- per-pixel errors: (B, H, W) -> (B, H, W) float -----------------------------------------------------
def _abs_error(pred: torch.Tensor, gt: torch.Tensor) -> torch.Tensor:
    return (pred.float() - gt.float()).abs()


def _bad(pred: torch.Tensor, gt: torch.Tensor, threshold: float) -> torch.Tensor:
    return (_abs_error(pred, gt) > threshold).float()


def _d1(pred: torch.Tensor, gt: torch.Tensor) -> torch.Tensor:
    err = _abs_error(pred, gt)
    return ((err > 3.0) & (err > 0.05 * gt.float().abs())).float()


def _per_image(error: torch.Tensor, mask: torch.Tensor, names: Sequence[str] | None, what: str) -> torch.Tensor:
    """Mean of ``error`` over ``mask`` per image: ``(B, H, W)`` -> ``(B,)``, NaN (with a warning) where empty."""
    count = mask.flatten(1).sum(1)
    total = torch.where(mask, error, torch.zeros_like(error)).flatten(1).sum(1)
    out = total / count.clamp(min=1)
    empty = count == 0
    if bool(empty.any()):
        for k in torch.nonzero(empty).flatten().tolist():
            warnings.warn(
                f"{what}: image {_image_name(names, k)} has no valid pixel in its mask; its error is NaN",
                RuntimeWarning,
                stacklevel=3,
            )
        out = torch.where(empty, torch.full_like(out, float("nan")), out)
    return out


def bad_pixel_rate(
    pred: torch.Tensor,
    gt: torch.Tensor,
    mask: torch.Tensor,
    threshold: float = 3.0,
    names: Sequence[str] | None = None,
) -> torch.Tensor:
    """Per-image share of masked pixels with ``|pred - gt| > threshold``.

    Args:
        pred, gt: ``(B, H, W)`` disparities.
        mask: ``(B, H, W)`` bool.
        threshold: pixels (3 gives bad-3, the paper's WTA error).
        names: optional image names, used in the warning for an image without valid pixels.

    Returns:
        ``(B,)`` float32 rates in [0, 1]; NaN for an image with an empty mask.

    Example:
        >>> gt = torch.full((1, 2, 2), 10.0); pred = gt + torch.tensor([[[0.0, 4.0], [1.0, 0.0]]])
        >>> bad_pixel_rate(pred, gt, torch.ones(1, 2, 2, dtype=torch.bool))
        tensor([0.2500])
    """
    _check_inputs(pred, gt, mask)
    return _per_image(_bad(pred, gt, threshold), mask, names, f"bad-{threshold:g}")


def end_point_error(
    pred: torch.Tensor, gt: torch.Tensor, mask: torch.Tensor, names: Sequence[str] | None = None
) -> torch.Tensor:
    """Per-image mean ``|pred - gt|`` over the mask: ``(B, H, W)`` x3 -> ``(B,)`` (NaN where the mask is empty)."""
    _check_inputs(pred, gt, mask)
    return _per_image(_abs_error(pred, gt), mask, names, "EPE")


def d1_error(
    pred: torch.Tensor, gt: torch.Tensor, mask: torch.Tensor, names: Sequence[str] | None = None
) -> torch.Tensor:
    """Per-image KITTI D1: share of masked pixels with error > 3 px AND > 5 % of ``gt``. ``(B,)``, NaN if empty."""
    _check_inputs(pred, gt, mask)
    return _per_image(_d1(pred, gt), mask, names, "D1")


def wta_disparity(volume: torch.Tensor, rows: int = 32, backend: str = "auto") -> torch.Tensor:
    """Winner-take-all disparity of a similarity volume (higher = better): the first maximum over d.

    Args:
        volume: ``(B, D+1, H, W)`` similarities; ``-inf`` cells (``x < d``) never win, and NaN cells are
            treated as ``-inf`` (``torch.argmax`` would otherwise pick them).
        rows: image rows cleaned of NaN at a time (memory bound only: a copy of the whole volume would
            double the memory of a prediction).
        backend: ``"torch"``, ``"numba"`` (compiled, :mod:`ssdm_lightning.pipeline.wta`; the same values) or
            ``"auto"`` (numba for a float32 CPU volume in the zoo's layout where numba is installed).

    Returns:
        ``(B, H, W)`` float32 disparities in ``[0, D]``.
    """
    _check_volume(volume)
    from ssdm_lightning.pipeline.wta import compiled_wta  # (imported here: `metrics` stays light)

    compiled = compiled_wta(volume, with_right=False, backend=backend)
    if compiled is not None:
        return compiled[0]
    out = torch.empty((volume.shape[0], *volume.shape[2:]), dtype=torch.float32, device=volume.device)
    for r0 in range(0, volume.shape[2], rows):
        part = volume[:, :, r0 : r0 + rows].float()
        best = part.argmax(dim=1, keepdim=True)
        # argmax takes a NaN for the largest value: only rows where it did are cleaned (a copy of those rows)
        if torch.isnan(part.gather(1, best)).any():
            # (not nan_to_num: it also makes -inf the lowest finite float, which beats a NaN made -inf)
            best = part.masked_fill(torch.isnan(part), float("-inf")).argmax(dim=1, keepdim=True)
        out[:, r0 : r0 + rows] = best[:, 0]
    return out


def right_wta_disparity(volume: torch.Tensor, rows: int = 32, backend: str = "auto") -> torch.Tensor:
    """Winner-take-all disparity of the right view, from the left view's similarity volume.

    The right view's volume (:func:`~ssdm_lightning.pipeline.right_volume_from_left`, no new similarity) is
    built ``rows`` image rows at a time, so the whole of it never exists; the compiled backend reads the
    right view's cells in place.

    Args:
        volume: ``(B, D+1, H, W)`` similarities of the left view (higher = better).
        rows: image rows at a time (memory bound only).
        backend: as :func:`wta_disparity`'s.

    Returns:
        ``(B, H, W)`` float32 disparities of the right view's pixels, in ``[0, D]``.
    """
    # imported here: the pipeline never imports this module, and `metrics` stays light for its users
    from ssdm_lightning.pipeline import right_volume_from_left
    from ssdm_lightning.pipeline.wta import compiled_wta

    _check_volume(volume)
    compiled = compiled_wta(volume, with_right=True, backend=backend)
    if compiled is not None:
        return compiled[1]
    out = torch.empty((volume.shape[0], *volume.shape[2:]), dtype=torch.float32, device=volume.device)
    for r0 in range(0, volume.shape[2], rows):
        right = right_volume_from_left(volume[:, :, r0 : r0 + rows].float())
        out[:, r0 : r0 + rows] = wta_disparity(right, rows, backend="torch")
    return out


def _check_volume(volume: object) -> None:
    if not isinstance(volume, torch.Tensor) or volume.dim() != 4:
        shape = tuple(volume.shape) if isinstance(volume, torch.Tensor) else type(volume).__name__
        raise ValueError(f"expected a (B, D+1, H, W) similarity volume, got {shape}")


def lr_consistent_share(
    volume: torch.Tensor, threshold: float = 1.1, rows: int = 32, disparity: torch.Tensor | None = None
) -> torch.Tensor:
    """Per image, the share of left pixels whose WTA disparity passes the left-right check.

    The right view's WTA comes from the same volume (:func:`~ssdm_lightning.pipeline.right_volume_from_left`,
    no new similarity); a left pixel is consistent where ``|d0(x) - d1(x - d0(x))| < threshold``
    (:func:`~ssdm_lightning.pipeline.lr_check`'s ``CORRECT``). Only columns ``x >= D`` count: there every
    disparity of the range has a right pixel, so the share does not grow or shrink with the left border.

    Args:
        volume: ``(B, D+1, H, W)`` similarities (higher = better), ``D < W``.
        threshold: MC-CNN's 1.1 (integer disparities within one pixel).
        rows: image rows whose right-view volume is built at a time (a whole KITTI volume would double the
            memory of a validation step).
        disparity: the volume's :func:`wta_disparity` ``(B, H, W)`` where the caller has it already.

    Returns:
        ``(B,)`` float32 fractions in [0, 1].
    """
    disp_left = wta_disparity(volume, rows) if disparity is None else disparity
    return lr_consistent_share_of(disp_left, right_wta_disparity(volume, rows), volume.shape[1], threshold)


def lr_consistent_share_of(
    disp_left: torch.Tensor, disp_right: torch.Tensor, num_disparities: int, threshold: float = 1.1
) -> torch.Tensor:
    """:func:`lr_consistent_share` from the two views' WTA disparities ``(B, H, W)`` (``num_disparities``:
    D + 1), for a caller that has them without the volume. Returns ``(B,)`` float32 fractions."""
    # imported here: the pipeline never imports this module, and `metrics` stays light for its users
    from ssdm_lightning.pipeline import CORRECT, lr_check

    labels = lr_check(disp_left, disp_right, num_disparities, threshold)
    return (labels[..., num_disparities - 1 :] == CORRECT).flatten(1).float().mean(1)


def discontinuity_band(gt: torch.Tensor, valid: torch.Tensor, radius: int = 5, jump: float = 1.0) -> torch.Tensor:
    """Pixels within ``radius`` of a depth discontinuity of the ground truth: where a window-based WTA fattens
    foreground edges, whichever metric it ranks.

    A discontinuity is a valid pixel whose right or lower valid neighbour differs by more than ``jump`` px
    (both pixels of the pair are marked); the band is every pixel within Chebyshev distance ``radius`` of
    one (a ``(2 radius + 1)``-square dilation: ``radius`` 5 is the half-width of an 11x11 patch).

    Args:
        gt: ``(B, H, W)`` disparities.
        valid: ``(B, H, W)`` bool, where ``gt`` holds a disparity.
        radius: half-width of the band, in pixels (>= 0).
        jump: disparity step, in pixels, that counts as a discontinuity.

    Returns:
        ``(B, H, W)`` bool.
    """
    if radius < 0:
        raise ValueError(f"radius must be >= 0, got {radius}")
    if gt.dim() != 3 or valid.shape != gt.shape:
        raise ValueError(
            f"expected (B, H, W) gt and valid of the same shape, got {tuple(gt.shape)} and {tuple(valid.shape)}"
        )
    g = gt.float()
    edge = torch.zeros_like(valid, dtype=torch.bool)
    across = ((g[:, :, 1:] - g[:, :, :-1]).abs() > jump) & valid[:, :, 1:] & valid[:, :, :-1]
    down = ((g[:, 1:] - g[:, :-1]).abs() > jump) & valid[:, 1:] & valid[:, :-1]
    edge[:, :, 1:] |= across
    edge[:, :, :-1] |= across
    edge[:, 1:] |= down
    edge[:, :-1] |= down
    size = 2 * radius + 1
    return torch.nn.functional.max_pool2d(edge[:, None].float(), size, stride=1, padding=radius)[:, 0] > 0


# -- accumulating metrics --------------------------------------------------------------------------------
class _MaskedMeanMetric(Metric):
    """Sum states for a masked per-pixel error; see the module docstring for the reductions."""

    is_differentiable = False
    higher_is_better = False
    full_state_update = False

    def __init__(self, reduction: str = "images", **kwargs) -> None:
        super().__init__(**kwargs)
        if reduction not in REDUCTIONS:
            raise ValueError(f"unknown reduction {reduction!r}; valid: {', '.join(REDUCTIONS)}")
        self.reduction = reduction
        # float64: pixel counts of a whole set pass 2**24 quickly, where float32 stops counting exactly
        for name in ("error_sum", "pixel_count", "image_rate_sum", "image_count"):
            self.add_state(name, default=torch.tensor(0.0, dtype=torch.float64), dist_reduce_fx="sum")

    def _error(self, pred: torch.Tensor, gt: torch.Tensor) -> torch.Tensor:
        raise NotImplementedError

    def update(self, pred: torch.Tensor, gt: torch.Tensor, mask: torch.Tensor) -> None:
        """Add a batch: ``pred``, ``gt`` ``(B, H, W)``, ``mask`` ``(B, H, W)`` bool. Empty-mask images are left out."""
        _check_inputs(pred, gt, mask)
        error = self._error(pred, gt).double()
        per_sum = torch.where(mask, error, torch.zeros_like(error)).flatten(1).sum(1)
        per_count = mask.flatten(1).sum(1).double()
        has = per_count > 0
        self.error_sum += per_sum.sum()
        self.pixel_count += per_count.sum()
        self.image_rate_sum += torch.where(has, per_sum / per_count.clamp(min=1), torch.zeros_like(per_sum)).sum()
        self.image_count += has.double().sum()

    def compute(self) -> torch.Tensor:
        if self.reduction == "images":
            num, den = self.image_rate_sum, self.image_count
        else:
            num, den = self.error_sum, self.pixel_count
        if float(den) == 0:
            return torch.tensor(float("nan"), dtype=torch.float32, device=num.device)
        return (num / den).float()


class BadPixelRate(_MaskedMeanMetric):
    """bad-t over a set: share of masked pixels with ``|pred - gt| > threshold`` (3.0: the paper's WTA error).

    Args:
        threshold: pixels.
        reduction: ``"images"`` (mean of per-image rates, default) or ``"pixels"`` (pooled).
    """

    def __init__(self, threshold: float = 3.0, reduction: str = "images", **kwargs) -> None:
        super().__init__(reduction, **kwargs)
        if threshold < 0:
            raise ValueError(f"threshold must be >= 0, got {threshold}")
        self.threshold = float(threshold)

    def _error(self, pred: torch.Tensor, gt: torch.Tensor) -> torch.Tensor:
        return _bad(pred, gt, self.threshold)


class EndPointError(_MaskedMeanMetric):
    """Mean absolute disparity error over masked pixels of a set (``reduction`` as :class:`BadPixelRate`)."""

    def _error(self, pred: torch.Tensor, gt: torch.Tensor) -> torch.Tensor:
        return _abs_error(pred, gt)


class D1Error(_MaskedMeanMetric):
    """KITTI D1 over a set: error > 3 px AND > 5 % of the true disparity (not bad-3)."""

    def _error(self, pred: torch.Tensor, gt: torch.Tensor) -> torch.Tensor:
        return _d1(pred, gt)


class LRConsistentShare(Metric):
    """The mean over images of :func:`lr_consistent_share` (a fraction; higher is better; no GT needed)."""

    is_differentiable = False
    higher_is_better = True
    full_state_update = False

    def __init__(self, **kwargs) -> None:
        super().__init__(**kwargs)
        for name in ("share_sum", "image_count"):
            self.add_state(name, default=torch.tensor(0.0, dtype=torch.float64), dist_reduce_fx="sum")

    def update(self, shares: torch.Tensor) -> None:
        """Add the ``(B,)`` shares of a batch (from :func:`lr_consistent_share`)."""
        self.share_sum += shares.double().sum()
        self.image_count += shares.numel()

    def compute(self) -> torch.Tensor:
        if float(self.image_count) == 0:
            return torch.tensor(float("nan"), dtype=torch.float32, device=self.share_sum.device)
        return (self.share_sum / self.image_count).float()


# -- the collection the LightningModule logs ---------------------------------------------------------------
_STATS: dict[str, tuple[type[_MaskedMeanMetric], dict]] = {
    "bad1": (BadPixelRate, {"threshold": 1.0}),
    "bad2": (BadPixelRate, {"threshold": 2.0}),
    "bad3": (BadPixelRate, {"threshold": 3.0}),
    "bad4": (BadPixelRate, {"threshold": 4.0}),
    "epe": (EndPointError, {}),
    "d1": (D1Error, {}),
}
_MASKS = ("noc", "all")


class DisparityErrors(nn.Module):
    """All error rates of one disparity source, over the ``noc`` and ``all`` masks, with logged names.

    Keys of :meth:`compute` (``P`` = ``prefix``, ``S`` = ``source``; a stem ``""`` for ``source="wta"``,
    else ``"S_"``):

    * ``P/S_error``: the headline, bad-3 over non-occluded valid pixels (``P/wta_error`` is the paper's
      WTA error; ``P/pipeline_error`` the error after post-processing);
    * ``P/{stem}{stat}_{mask}`` for ``stat`` in ``bad1, bad2, bad3, bad4, epe, d1`` and ``mask`` in
      ``noc, all``: e.g. ``val/bad3_all``, ``val/epe_noc``, ``test/pipeline_d1_all``.

    ``P/S_error`` equals ``P/{stem}bad3_noc``. A mask never given computes NaN. Being an ``nn.Module``, it
    moves with the LightningModule; call :meth:`compute` on every rank (its states are synced there), then
    :meth:`reset`.

    Args:
        prefix: ``"val"``, ``"test"``...
        source: ``"wta"`` or ``"pipeline"`` (any identifier).
        reduction: see :class:`BadPixelRate`.
    """

    def __init__(self, prefix: str = "val", source: str = "wta", reduction: str = "images") -> None:
        super().__init__()
        if not source.isidentifier():
            raise ValueError(f"source must be an identifier like 'wta' or 'pipeline', got {source!r}")
        self.prefix = prefix
        self.source = source
        self.stem = "" if source == "wta" else f"{source}_"
        self.metrics = nn.ModuleDict(
            {f"{stat}_{mask}": cls(reduction=reduction, **kw) for stat, (cls, kw) in _STATS.items() for mask in _MASKS}
        )

    @property
    def headline(self) -> str:
        """The logged name of the headline number, e.g. ``"val/wta_error"``."""
        return f"{self.prefix}/{self.source}_error"

    def names(self) -> list[str]:
        """Every key :meth:`compute` returns, headline first."""
        return [self.headline] + [f"{self.prefix}/{self.stem}{key}" for key in self.metrics]

    def update(
        self,
        pred: torch.Tensor,
        gt: torch.Tensor,
        valid: torch.Tensor,
        nonocc: torch.Tensor | None = None,
        names: Sequence[str] | None = None,
    ) -> None:
        """Add a batch.

        Args:
            pred, gt: ``(B, H, W)``.
            valid: ``(B, H, W)`` bool, where GT exists (the ``all`` mask).
            nonocc: ``(B, H, W)`` bool, valid and non-occluded (the ``noc`` mask); None leaves ``noc`` out.
            names: image names, for the warning about images without a valid pixel.
        """
        _check_inputs(pred, gt, valid)
        masks = {"all": valid}
        if nonocc is not None:
            _check_inputs(pred, gt, nonocc)
            masks["noc"] = nonocc
        for mask_name, mask in masks.items():
            for k in torch.nonzero(mask.flatten(1).sum(1) == 0).flatten().tolist():
                warnings.warn(
                    f"{self.prefix}/{self.source}: image {_image_name(names, k)} has no valid pixel in its "
                    f"{mask_name!r} mask; it is left out of the {mask_name!r} metrics",
                    RuntimeWarning,
                    stacklevel=2,
                )
            for stat in _STATS:
                self.metrics[f"{stat}_{mask_name}"].update(pred, gt, mask)

    def compute(self) -> dict[str, torch.Tensor]:
        """``{name: scalar tensor}`` for :meth:`names` (fractions for rates, pixels for EPE)."""
        with warnings.catch_warnings():
            # a mask never updated computes NaN by design; torchmetrics would warn about it
            warnings.filterwarnings("ignore", message=".*compute.*before.*update.*")
            out = {f"{self.prefix}/{self.stem}{key}": metric.compute() for key, metric in self.metrics.items()}
        return {self.headline: out[f"{self.prefix}/{self.stem}bad3_noc"], **out}

    def reset(self) -> None:
        for metric in self.metrics.values():
            metric.reset()


#: the name until 0.1.0, beside ``zoo.StereoMetric`` (the learned metric) it read as the same thing
StereoMetrics = DisparityErrors
