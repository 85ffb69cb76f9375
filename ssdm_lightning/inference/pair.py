"""From a rectified pair to a disparity map and its validity mask: what ``ssdm predict`` and
:func:`disparity` share, so both give the same numbers.

Conventions (those of the rest of the package): disparities are aligned to the LEFT image and
x_right = x_left - d; volumes are the zoo's similarity volumes ``(B, D+1, H, W)``, ``-inf`` where ``x < d``;
images go in MC-CNN-normalised (zero mean, unit std per image, :func:`datamodules.pair_to_sample`).

The validity mask is True where a pixel passes both tests:

* left-right consistency: the left and right views' aggregated WTA disparities agree within
  ``lr_threshold`` (MC-CNN's check, :func:`ssdm_lightning.pipeline.lr_check`; run for every preset, even
  where the preset's own post-processing skips it);
* confidence: the matching cost at the chosen disparity is below ``confidence_threshold`` times the lowest
  cost more than one pixel away from it (the best / second-best ratio, on the network's raw volume, with the
  cost shifted so that a perfect match costs 0).

``dense=True`` fills every pixel: the left-right check and MC-CNN's occlusion and mismatch fills run for every
preset (the Middlebury presets skip them, so their left border, as wide as the largest disparity, stays
garbage), and the mask still says which pixels were filled or guessed. ``dense=False`` gives the preset's
exact output (MC-CNN's, for the paper's numbers), with the same mask beside it.
"""

from __future__ import annotations

import contextlib
import dataclasses
import functools
import inspect
import time
from dataclasses import dataclass
from typing import Any

import torch

import zoo
from ssdm_lightning.inference.memory import (
    _peak_factor,
    _rows_that_fit,
    _volume_row_bytes,
    available_memory,
    band_margin,
    band_windows,
    check_memory,
)
from ssdm_lightning.pipeline import (
    CORRECT,
    PipelineConfig,
    PipelineWorkspace,
    fill_mismatches,
    fill_occlusions,
    lr_check,
    run_pipeline,
)
from ssdm_lightning.pipeline.volume import PERFECT_COST, SIMILARITY_KINDS
from ssdm_lightning.pipeline.wta import compiled_cost_ratio, compiled_wta


def similarity_kind(net: str | zoo.StereoMetric) -> str:
    """How a metric's similarity becomes a cost (a key of ``SIMILARITY_KINDS``): its class's
    ``similarity_kind``; ``net`` is a metric or a zoo name."""
    if isinstance(net, zoo.StereoMetric):
        return net.similarity_kind
    if net not in zoo.MODELS:
        raise ValueError(f"unknown model {net!r}; valid: {', '.join(zoo.list_models())}")
    return zoo.MODELS[net].similarity_kind


@dataclass
class PredictOptions:
    """What a prediction writes beside the disparity, and whether it fills.

    Attributes:
        dense: fill the left border, occlusions and mismatches for every preset (see the module docstring).
        confidence_threshold: a pixel is confident when its cost is below this times the best cost more than
            one pixel away (0 < t <= 1; 1 keeps every pixel whose choice is the raw minimum).
        lr_threshold: left-right consistency, ``|d_left - d_right| <`` this; None: the pipeline's own
            (``PipelineConfig.lr_threshold``, 1.1 in every preset), or MC-CNN's 1.1 without a pipeline. So
            ``dense=False`` gives exactly the map that ``ssdm test`` scores.
        band_rows: None: the whole image at once; N: bands of N rows, each computed with a margin of rows
            above and below (:func:`band_margin`) and cropped, so that the similarity volume of a large image
            never exists whole. Without fills or a pipeline (``dense=False``, no preset) the map and the mask
            are the whole image's; the fills and a pipeline's SGM reach further than any margin, so theirs
            can differ near the bands' borders (a few pixels in 10,000 on Motorcycle, a few in 100 on a
            textureless wall, nearly all of them pixels the mask rejects).
        precision: the towers' precision (:func:`~ssdm_lightning.system.hardware.tower_precision`): ``"32"``
            (float32), ``"bf16"`` (bf16 autocast) or ``"auto"`` (bf16 where the CPU or GPU computes it
            natively, else float32, said in one line). The similarities are float32 from the descriptors.
        tower_backend: ``"torch"``, ``"onnxruntime"`` (the towers exported to ONNX in memory and run there,
            float32, on a CPU; :mod:`~ssdm_lightning.inference.onnx_towers`) or ``"auto"`` (onnxruntime where
            it is installed, the towers run float32 on a CPU and its tower measured faster on the first
            image). Where it cannot run, torch does, said in one line.
    """

    dense: bool = True
    confidence_threshold: float = 0.85
    lr_threshold: float | None = None
    band_rows: int | None = None
    precision: str = "32"
    tower_backend: str = "torch"

    def __post_init__(self) -> None:
        if not 0 < self.confidence_threshold <= 1:
            raise ValueError(f"confidence_threshold must be in (0, 1], got {self.confidence_threshold}")
        if self.lr_threshold is not None and self.lr_threshold <= 0:
            raise ValueError(f"lr_threshold must be > 0, got {self.lr_threshold}")
        if self.band_rows is not None and (
            isinstance(self.band_rows, bool) or not isinstance(self.band_rows, int) or self.band_rows < 1
        ):
            raise ValueError(f"band_rows must be an int >= 1 (or null: the whole image), got {self.band_rows!r}")
        from ssdm_lightning.system.hardware import PRECISIONS

        if self.precision not in PRECISIONS:
            raise ValueError(f"precision must be one of {', '.join(PRECISIONS)}, got {self.precision!r}")
        from ssdm_lightning.inference.onnx_towers import TOWER_BACKENDS

        if self.tower_backend not in TOWER_BACKENDS:
            raise ValueError(f"tower_backend must be one of {', '.join(TOWER_BACKENDS)}, got {self.tower_backend!r}")
        if self.tower_backend == "onnxruntime" and self.precision == "bf16":
            raise ValueError(
                "tower_backend onnxruntime runs the towers in float32: give precision 32 or auto, not bf16"
            )

    def lr_threshold_for(self, config: PipelineConfig | None) -> float:
        """The left-right threshold that applies with ``config`` (see ``lr_threshold``)."""
        if self.lr_threshold is not None:
            return self.lr_threshold
        return config.lr_threshold if config is not None else PipelineConfig.lr_threshold

    def band_for(self, height: int) -> int | None:
        """The rows per band for an image of ``height`` rows; None: the whole image at once."""
        return self.band_rows if self.band_rows is not None and self.band_rows < height else None


@dataclass
class Prediction:
    """A predicted batch: ``disparity`` ``(B, H, W)`` float32, ``mask`` ``(B, H, W)`` bool (True: valid),
    the similarity ``cost_volume`` ``(B, D+1, H, W)`` when asked for, and ``seconds`` of compute."""

    disparity: torch.Tensor
    mask: torch.Tensor
    cost_volume: torch.Tensor | None = None
    seconds: float = 0.0


@torch.no_grad()
def cost_ratio(
    similarity: torch.Tensor,
    disparity: torch.Tensor,
    kind: str = "cosine01",
    rows: int = 16,
    backend: str = "auto",
) -> torch.Tensor:
    """Cost at the chosen disparity over the lowest cost more than one pixel away from it.

    Args:
        similarity: ``(B, D+1, H, W)``, higher = better, ``-inf`` where impossible.
        disparity: ``(B, H, W)``; rounded to the nearest integer.
        kind: a key of ``SIMILARITY_KINDS`` (how the similarity becomes a cost).
        rows: rows processed at a time (memory bound only).
        backend: ``"torch"``, ``"numba"`` (compiled, one pass over the cells, the same floats) or ``"auto"``
            (numba for a float32 CPU volume in the zoo's layout where numba is installed).

    Returns:
        ``(B, H, W)`` float32 ratios >= 0; ``inf`` where the chosen disparity is impossible, no alternative
        exists (e.g. at ``x = 0``) or an alternative costs 0 too. Below 1: the choice beats every distant
        alternative.

    Example:
        >>> s = torch.tensor([0.5, 1.0, 0.9, 0.5]).view(1, 4, 1, 1)  # cosine01: costs 2 (1 - s) = 1, 0, 0.2, 1
        >>> cost_ratio(s, torch.ones(1, 1, 1)).item()  # 0 / 1: d = 1 has no rival beyond d = 0 and 2
        0.0
    """
    if similarity.dim() != 4 or disparity.shape != (similarity.shape[0], *similarity.shape[2:]):
        raise ValueError(
            f"similarity (B, D+1, H, W) and disparity (B, H, W) disagree: {tuple(similarity.shape)} vs "
            f"{tuple(disparity.shape)}"
        )
    offset, scale = SIMILARITY_KINDS[kind]
    perfect = PERFECT_COST[kind]
    ndisp = similarity.shape[1]
    d_hat = disparity.round().long().clamp(0, ndisp - 1)
    compiled = compiled_cost_ratio(similarity, d_hat, kind, backend)
    if compiled is not None:
        return compiled
    out = torch.empty(disparity.shape, dtype=torch.float32, device=similarity.device)
    inf = float("inf")
    for y0 in range(0, similarity.shape[2], rows):
        part = similarity[:, :, y0 : y0 + rows].float()
        # one temporary of the rows' volume, written in place: non-finite similarities (-inf: x < d) cost inf
        cost = (part * scale + (offset - perfect)).nan_to_num_(nan=inf, posinf=inf, neginf=inf).clamp_min_(0.0)
        chosen = d_hat[:, None, y0 : y0 + rows]
        c_hat = cost.gather(1, chosen)[:, 0]
        # the choice and its two neighbours are no alternative
        near = torch.cat([(chosen - 1).clamp_min(0), chosen, (chosen + 1).clamp_max(ndisp - 1)], dim=1)
        c_alt = cost.scatter_(1, near, inf).amin(dim=1)
        # an alternative that matches perfectly too (c_alt 0: a flat image, where every cost is 0) leaves the
        # choice unconfirmed: inf, never the 0 / 0 that the clamp made confident
        ratio = torch.where(c_alt > 0, c_hat / c_alt.clamp_min(1e-12), torch.full_like(c_hat, float("inf")))
        ratio = torch.where(torch.isfinite(c_alt) & torch.isfinite(c_hat), ratio, torch.full_like(ratio, float("inf")))
        out[:, y0 : y0 + rows] = ratio
    return out


@torch.no_grad()
def textured(image: torch.Tensor, window: int) -> torch.Tensor:
    """``(B, H, W)`` bool: the ``window x window`` patch around each pixel of ``(B, 1, H, W)`` ``image`` is not
    constant. A constant patch matches every disparity alike, so nothing was matched there: never valid
    (on a flat pair the padding's border made 13% of the pixels "confident")."""
    if window <= 1:
        return torch.ones((image.shape[0], *image.shape[2:]), dtype=torch.bool, device=image.device)
    x = image.float()
    pool = dict(kernel_size=window, stride=1, padding=window // 2, count_include_pad=False)
    mean = torch.nn.functional.avg_pool2d(x, **pool)
    var = torch.nn.functional.avg_pool2d(x * x, **pool) - mean * mean
    return (var > 1e-6)[:, 0, : image.shape[2], : image.shape[3]]


def validity_mask(labels: torch.Tensor, ratio: torch.Tensor, threshold: float) -> torch.Tensor:
    """``(B, H, W)`` bool: left-right consistent (``labels == CORRECT``) and confident (``ratio < threshold``)."""
    return (labels == CORRECT) & (ratio < threshold)


def left_right_wta(
    volume: torch.Tensor, kind: str | None = None
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor | None]:
    """The left and right views' WTA disparities ``(B, H, W)`` of the left view's similarity ``volume``
    and, with ``kind``, the cost ratio at the left one where the compiled pass computed it (else None)."""
    from ssdm_lightning.evaluation.metrics import right_wta_disparity, wta_disparity

    compiled = compiled_wta(volume, with_right=True, kind=kind)  # one pass over the cells for all three
    if compiled is not None:
        return compiled
    # row by row: neither a NaN-free copy nor the right view's volume is ever whole (1x the volume, not 3x)
    return wta_disparity(volume), right_wta_disparity(volume), None


def _wta_labels(
    volume: torch.Tensor, lr_threshold: float, kind: str | None = None
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor | None]:
    """WTA disparity of the left view, its left-right labels against the right view's WTA and the ratio
    of :func:`left_right_wta`."""
    disp, disp_right, ratio = left_right_wta(volume, kind)
    return disp, lr_check(disp, disp_right, volume.shape[1], lr_threshold), ratio


@torch.no_grad()
def pipeline_disparity(
    volume: torch.Tensor,
    left: torch.Tensor,
    right: torch.Tensor,
    config: PipelineConfig,
    workspace: PipelineWorkspace | None = None,
    details: dict | None = None,
) -> torch.Tensor:
    """``(B, H, W)`` float32: the post-processing ``config`` of a similarity volume ``(B, D+1, H, W)``, in
    float32 whatever the metric's precision (its sums and filters); ``details`` as :func:`run_pipeline`'s."""
    with torch.autocast(volume.device.type, enabled=False):
        return run_pipeline(volume.float(), None, left.float(), right.float(), config, workspace, details=details)


def _wta_map(
    volume: torch.Tensor, lr_threshold: float, dense: bool, kind: str | None = None
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor | None]:
    """Without a pipeline: the WTA disparity (filled where ``dense``), its left-right labels and, with
    ``kind``, the cost ratio where the compiled pass gave it (else None). It is the ratio at the WTA
    disparity, not at the filled one: the fills change only pixels the left-right check failed, which the
    mask rejects whatever their ratio."""
    disp, labels, ratio = _wta_labels(volume, lr_threshold, kind)
    if dense:
        disp = fill_mismatches(fill_occlusions(disp, labels), labels)
    return disp, labels, ratio


@torch.no_grad()
def disparity_and_labels(
    volume: torch.Tensor,
    left: torch.Tensor,
    right: torch.Tensor,
    config: PipelineConfig | None,
    options: PredictOptions,
    workspace: PipelineWorkspace | None = None,
) -> tuple[torch.Tensor, torch.Tensor]:
    """The disparity of a similarity volume and its left-right labels (``CORRECT``, ``OCCLUSION``,
    ``MISMATCH``), ``(B, H, W)`` float32 and uint8; arguments as :func:`predict_volume`."""
    volume = volume.float()
    lr_threshold = options.lr_threshold_for(config)
    if config is None:
        return _wta_map(volume, lr_threshold, options.dense)[:2]
    if options.dense:
        config = dataclasses.replace(config, lr_check=True, fill_occlusions=True, fill_mismatches=True)
    config = dataclasses.replace(config, lr_threshold=lr_threshold)
    details: dict[str, Any] = {}
    disp = pipeline_disparity(volume, left, right, config, workspace, details)
    labels = details.get("labels")
    if labels is None:  # a config stopped before the check: check the raw WTA instead
        labels = _wta_labels(volume, lr_threshold)[1]
    return disp, labels


def predict_volume(
    volume: torch.Tensor,
    left: torch.Tensor,
    right: torch.Tensor,
    config: PipelineConfig | None,
    options: PredictOptions,
    kind: str,
    workspace: PipelineWorkspace | None = None,
) -> tuple[torch.Tensor, torch.Tensor]:
    """Disparity and validity mask of a similarity volume.

    Args:
        volume: ``(B, D+1, H, W)`` similarities of the left view.
        left, right: ``(B, 1, H, W)`` normalised gray images.
        config: the post-processing; None: winner-take-all.
        options: dense filling and the mask's thresholds.
        kind: how the similarity becomes a cost (:func:`similarity_kind`).

    Returns:
        ``(disparity, mask)``, ``(B, H, W)`` float32 and bool.
    """
    if config is None:  # the compiled WTA pass gives the mask's ratio with the maps
        disp, labels, ratio = _wta_map(volume.float(), options.lr_threshold_for(None), options.dense, kind)
    else:
        (disp, labels), ratio = disparity_and_labels(volume, left, right, config, options, workspace), None
    if ratio is None:
        ratio = cost_ratio(volume, disp, kind)
    return disp, validity_mask(labels, ratio, options.confidence_threshold)


def wta_disparities(
    metric: torch.nn.Module, left: torch.Tensor, right: torch.Tensor, max_disparity: int
) -> tuple[torch.Tensor, torch.Tensor]:
    """The left and right views' WTA disparities ``(B, H, W)`` of a pair, from the metric's similarity volume
    (the right view's from the same volume, :func:`~ssdm_lightning.evaluation.metrics.right_wta_disparity`).

    Where the whole volume would not fit in free memory (:func:`available_memory`) the volume is computed in
    bands of rows with the receptive field's half as margin, which give the same maps (the zoo's metrics are
    row-local), so evaluation never refuses a large pair for want of memory.
    """
    batch, _, height, width = left.shape
    row_bytes = _peak_factor(None, left.device) * _volume_row_bytes(batch, width, max_disparity)
    available = available_memory(left.device)
    if available is None or row_bytes * height <= available:
        return left_right_wta(metric.cost_volume(left, right, max_disparity))[:2]
    margin = int(getattr(metric, "receptive_field", 1)) // 2
    band = _rows_that_fit(available, row_bytes, margin)
    if band < 1:  # refused where one row and its margins exceed what is free, else one row at a time
        check_memory(batch, height, width, max_disparity, None, left.device, 1, margin, available)
        band = 1
    disp = torch.empty((batch, height, width), dtype=torch.float32, device=left.device)
    disp_right = torch.empty_like(disp)
    for r0, r1, lo, hi in band_windows(height, band, margin):
        part = metric.cost_volume(left[:, :, lo:hi], right[:, :, lo:hi], max_disparity)
        part_left, part_right, _ = left_right_wta(part)
        disp[:, r0:r1] = part_left[:, r0 - lo : r1 - lo]
        disp_right[:, r0:r1] = part_right[:, r0 - lo : r1 - lo]
        del part
    return disp, disp_right


def evaluation_disparities(
    metric: torch.nn.Module,
    left: torch.Tensor,
    right: torch.Tensor,
    max_disparity: int,
    config: PipelineConfig | None,
    workspace: PipelineWorkspace | None = None,
    hint: str | None = None,
) -> dict[str, torch.Tensor]:
    """What validation and ``ssdm test`` score: the left and right views' WTA disparities (``"wta"``,
    ``"wta_right"``) and, with ``config``, the pipeline's (``"pipeline"``), each ``(B, H, W)``.

    The pipeline's map is :func:`predict_pair`'s with ``PredictOptions(dense=False)`` (the preset exactly as
    written, :func:`pipeline_disparity`), so ``ssdm test`` scores what ``ssdm predict --dense false`` writes.
    Without a pipeline the volume goes in bands of rows where it would not fit (:func:`wta_disparities`); the
    pipeline needs it whole, so a pair that would not fit is refused first (``hint`` says what to do).
    """
    if config is None:
        wta, wta_right = wta_disparities(metric, left, right, max_disparity)
        return {"wta": wta, "wta_right": wta_right}
    check_memory(left.shape[0], left.shape[2], left.shape[3], max_disparity, config, left.device, hint=hint)
    volume = _metric_volume(metric, left, right, max_disparity, _kept_volume(workspace, left, max_disparity, False))
    wta, wta_right, _ = left_right_wta(volume)
    out = {"wta": wta, "wta_right": wta_right}
    # the preset as written: predict's dense=False map (disparity_and_labels), without the labels' extra view
    out["pipeline"] = pipeline_disparity(volume, left, right, config, workspace)
    return out


def predict_pair(
    metric: torch.nn.Module,
    left: torch.Tensor,
    right: torch.Tensor,
    max_disparity: int,
    config: PipelineConfig | None,
    options: PredictOptions,
    kind: str,
    workspace: PipelineWorkspace | None = None,
    keep_volume: bool = False,
) -> Prediction:
    """The metric's volume, then :func:`predict_volume`; ``left``/``right`` ``(B, 1, H, W)`` normalised.

    With ``options.band_rows`` the rows go in bands (see :class:`PredictOptions`). Raises
    :class:`NotEnoughMemoryError` before any work where the volumes would not fit in free memory."""
    start = time.perf_counter()
    batch, _, height, width = left.shape
    band = options.band_for(height)
    margin = band_margin(metric, config, options.dense)
    check_memory(batch, height, width, max_disparity, config, left.device, band, margin, keep_volume=keep_volume)
    try:
        disp, mask, volume = _predict_bands(
            metric, left, right, max_disparity, config, options, kind, workspace, keep_volume, band, margin
        )
    except torch.OutOfMemoryError:
        # CUDA's allocator ran out (the estimate is CPU's): the same refusal as before the work, with a band
        # that fits in what was free before the attempt
        if workspace is not None:
            workspace.clear()
        if left.device.type == "cuda":
            torch.cuda.empty_cache()
        free = available_memory(left.device) or 0
        check_memory(
            batch,
            height,
            width,
            max_disparity,
            config,
            left.device,
            band,
            margin,
            free,
            ran_out=True,
            keep_volume=keep_volume,
        )
        raise  # not reached: check_memory raised
    mask &= textured(left, int(getattr(metric, "receptive_field", 1)))
    if disp.device.type == "cuda":
        torch.cuda.synchronize(disp.device)
    return Prediction(disp, mask, volume if keep_volume else None, time.perf_counter() - start)


def _predict_bands(
    metric: torch.nn.Module,
    left: torch.Tensor,
    right: torch.Tensor,
    max_disparity: int,
    config: PipelineConfig | None,
    options: PredictOptions,
    kind: str,
    workspace: PipelineWorkspace | None,
    keep_volume: bool,
    band: int | None,
    margin: int,
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor | None]:
    """:func:`predict_pair`'s work: whole images (``band`` None) or bands of ``band`` rows."""
    batch, _, height, width = left.shape
    volume_of = _volume_function(metric, options, left, max_disparity)
    if band is None:
        volume = volume_of(left, right, _kept_volume(workspace, left, max_disparity, keep_volume))
        disp, mask = predict_volume(volume, left, right, config, options, kind, workspace)
    else:
        disp = torch.empty((batch, height, width), dtype=torch.float32, device=left.device)
        mask = torch.empty((batch, height, width), dtype=torch.bool, device=left.device)
        # the zoo's layout (disparity innermost), so that the bands copy in row blocks
        volume = left.new_empty((batch, height, width, max_disparity + 1)).permute(0, 3, 1, 2) if keep_volume else None
        for r0, r1, lo, hi in band_windows(height, band, margin):
            part = volume_of(left[:, :, lo:hi], right[:, :, lo:hi])
            d, m = predict_volume(part, left[:, :, lo:hi], right[:, :, lo:hi], config, options, kind, workspace)
            disp[:, r0:r1], mask[:, r0:r1] = d[:, r0 - lo : r1 - lo], m[:, r0 - lo : r1 - lo]
            if volume is not None:
                volume[:, :, r0:r1] = part[:, :, r0 - lo : r1 - lo]
            del part
    return disp, mask, volume


@functools.cache
def _say_once(line: str) -> None:
    print(line, flush=True)


def _volume_function(metric: torch.nn.Module, options: PredictOptions, left: torch.Tensor, max_disparity: int):
    """``(left, right) -> (B, D+1, H, W)``: the metric's volume with the towers' precision and backend of
    ``options`` (:func:`~ssdm_lightning.inference.onnx_towers.volume_function`: torch wherever onnxruntime
    cannot run); ``left`` is the first image, on which ``"auto"`` times the two engines."""
    from ssdm_lightning.inference.onnx_towers import volume_function

    dtype = _tower_dtype(options.precision, left.device)

    def torch_volume(
        left: torch.Tensor, right: torch.Tensor, max_disparity: int, out: torch.Tensor | None = None
    ) -> torch.Tensor:
        autocast = contextlib.nullcontext() if dtype is None else torch.autocast(left.device.type, dtype=dtype)
        with torch.no_grad(), autocast:
            return _metric_volume(metric, left, right, max_disparity, out)

    volume_of = volume_function(metric, options.tower_backend, left.device, dtype is not None, torch_volume, left)
    return lambda left, right, out=None: volume_of(left, right, max_disparity, out=out)


def _metric_volume(
    metric: torch.nn.Module, left: torch.Tensor, right: torch.Tensor, max_disparity: int, out: torch.Tensor | None
) -> torch.Tensor:
    """``metric.cost_volume(left, right, max_disparity)``, written into ``out`` where one is given and the
    metric's ``cost_volume`` takes it (every zoo metric does; a user's own metric may not)."""
    if out is not None and "out" in inspect.signature(metric.cost_volume).parameters:
        return metric.cost_volume(left, right, max_disparity, out=out)
    return metric.cost_volume(left, right, max_disparity)


def _kept_volume(
    workspace: PipelineWorkspace | None, left: torch.Tensor, max_disparity: int, keep_volume: bool
) -> torch.Tensor | None:
    """The similarity volume's buffer ``(B, H, W, D+1)`` kept in ``workspace`` from one pair to the next (a
    stream of one size then writes each volume into the same memory: no first touch of fresh pages), or None
    where there is no workspace, the volume goes back to the caller (it would be overwritten by the next
    pair) or the pair is not a float32 CPU pair (the workspace holds float32 CPU buffers)."""
    if workspace is None or keep_volume or left.device.type != "cpu" or left.dtype != torch.float32:
        return None
    batch, _, height, width = left.shape
    return workspace.get("similarity", (batch, height, width, max_disparity + 1))


def _tower_dtype(precision: str, device: torch.device) -> torch.dtype | None:
    """The towers' autocast dtype where ``precision`` picks bf16, else None (float32)
    (:func:`~ssdm_lightning.system.hardware.tower_precision`; its line printed once per process)."""
    from ssdm_lightning.system.hardware import tower_precision

    dtype, line = tower_precision(precision, device)
    if line is not None:
        _say_once(line)
    return dtype
