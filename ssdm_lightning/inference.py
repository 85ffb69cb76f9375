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
import os
import re
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch

import zoo

from .pipeline import (
    CORRECT,
    PipelineConfig,
    PipelineWorkspace,
    fill_mismatches,
    fill_occlusions,
    lr_check,
    run_pipeline,
)
from .pipeline.volume import SIMILARITY_KINDS

__all__ = [
    "PredictOptions",
    "Prediction",
    "cost_ratio",
    "validity_mask",
    "textured",
    "predict_pair",
    "predict_volume",
    "disparity_and_labels",
    "disparity",
    "load_weights",
    "check_image_size",
    "default_max_disparity",
    "similarity_kind",
    "NotEnoughMemoryError",
    "naming_pair",
    "MemoryLimitError",
    "memory_limit",
    "check_memory",
    "available_memory",
    "peak_volume_factor",
    "band_margin",
    "wta_disparities",
    "band_windows",
]

# the cost (offset + scale * similarity) of a perfect match, per similarity kind: -1 for -cos; 0 for the
# negated costs of the zoo's other metrics (distances and counts)
_PERFECT_COST = {"cosine01": -1.0, "negate": 0.0}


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
        lr_threshold: left-right consistency, ``|d_left - d_right| <`` this (MC-CNN's 1.1).
        band_rows: None: the whole image at once; N: bands of N rows, each computed with a margin of rows
            above and below (:func:`band_margin`) and cropped, so that the similarity volume of a large image
            never exists whole. Without fills or a pipeline (``dense=False``, no preset) the map and the mask
            are the whole image's; the fills and a pipeline's SGM reach further than any margin, so theirs
            can differ near the bands' borders (a few pixels in 10,000 on Motorcycle, a few in 100 on a
            textureless wall, nearly all of them pixels the mask rejects).
        precision: the towers' precision (:func:`~ssdm_lightning.hardware.tower_precision`): ``"32"``
            (float32), ``"bf16"`` (bf16 autocast) or ``"auto"`` (bf16 where the CPU or GPU computes it
            natively, else float32, said in one line). The similarities are float32 from the descriptors.
    """

    dense: bool = True
    confidence_threshold: float = 0.85
    lr_threshold: float = 1.1
    band_rows: int | None = None
    precision: str = "32"

    def __post_init__(self) -> None:
        if not 0 < self.confidence_threshold <= 1:
            raise ValueError(f"confidence_threshold must be in (0, 1], got {self.confidence_threshold}")
        if self.lr_threshold <= 0:
            raise ValueError(f"lr_threshold must be > 0, got {self.lr_threshold}")
        if self.band_rows is not None and (
            isinstance(self.band_rows, bool) or not isinstance(self.band_rows, int) or self.band_rows < 1
        ):
            raise ValueError(f"band_rows must be an int >= 1 (or null: the whole image), got {self.band_rows!r}")
        from .hardware import PRECISIONS

        if self.precision not in PRECISIONS:
            raise ValueError(f"precision must be one of {', '.join(PRECISIONS)}, got {self.precision!r}")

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
    similarity: torch.Tensor, disparity: torch.Tensor, kind: str = "cosine01", rows: int = 16
) -> torch.Tensor:
    """Cost at the chosen disparity over the lowest cost more than one pixel away from it.

    Args:
        similarity: ``(B, D+1, H, W)``, higher = better, ``-inf`` where impossible.
        disparity: ``(B, H, W)``; rounded to the nearest integer.
        kind: a key of ``SIMILARITY_KINDS`` (how the similarity becomes a cost).
        rows: rows processed at a time (memory bound only).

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
    perfect = _PERFECT_COST[kind]
    ndisp = similarity.shape[1]
    d_hat = disparity.round().long().clamp(0, ndisp - 1)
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


def _wta_labels(volume: torch.Tensor, lr_threshold: float) -> tuple[torch.Tensor, torch.Tensor]:
    """WTA disparity of the left view and its left-right labels against the right view's WTA."""
    from .metrics import right_wta_disparity, wta_disparity

    # row by row: neither a NaN-free copy nor the right view's volume is ever whole (1x the volume, not 3x)
    disp = wta_disparity(volume)
    disp_right = right_wta_disparity(volume)
    return disp, lr_check(disp, disp_right, volume.shape[1], lr_threshold)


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
    if config is None:
        disp, labels = _wta_labels(volume, options.lr_threshold)
        if options.dense:
            disp = fill_mismatches(fill_occlusions(disp, labels), labels)
        return disp, labels
    if options.dense:
        config = dataclasses.replace(config, lr_check=True, fill_occlusions=True, fill_mismatches=True)
    config = dataclasses.replace(config, lr_threshold=options.lr_threshold)
    details: dict[str, Any] = {}
    with torch.autocast(volume.device.type, enabled=False):
        disp = run_pipeline(volume, None, left.float(), right.float(), config, workspace, details=details)
    labels = details.get("labels")
    if labels is None:  # a config stopped before the check: check the raw WTA instead
        labels = _wta_labels(volume, options.lr_threshold)[1]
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
    disp, labels = disparity_and_labels(volume, left, right, config, options, workspace)
    mask = validity_mask(labels, cost_ratio(volume, disp, kind), options.confidence_threshold)
    return disp, mask


class NotEnoughMemoryError(MemoryError):
    """A prediction's similarity volume would not fit in the memory that is free (raised before any work)."""


@contextlib.contextmanager
def naming_pair(name: str) -> Iterator[None]:
    """Prefix a :class:`NotEnoughMemoryError` raised inside with ``pair NAME:``, for the user's one line."""
    try:
        yield
    except NotEnoughMemoryError as err:
        raise NotEnoughMemoryError(f"pair {name}: {err}") from None


# Peak memory of a prediction over its similarity volume's bytes, measured on CPU (2026-12-20, AMD EPYC,
# Motorcycle upscaled 2x at D 192, volume 1.14 GB, /usr/bin/time's peak less the process before it):
# winner-take-all 1.23x (the volume, descriptors, row chunks); the MC-CNN presets 3.2x (SGM's sums of both
# views); 5.3x with shiftable windows and adaptive support weights (each a new volume beside the network's).
_PEAK_WTA = 1.25
_PEAK_SGM = 2.0
_PEAK_SHIFT = 1.0
_PEAK_ASW = 1.1
# With freed memory kept in the process (the `ssdm` command, hardware.retain_freed_memory: 1.4x faster here)
# the heap holds more than the live tensors: full-size Motorcycle (2000x2964, D 280) in bands of 496 rows with
# `middlebury` peaked at 9.7 GB against 7.3 GB without (estimate 6.9 GB of volumes): 1.3x on CPU.
_RETAINED_OVERHEAD = 1.3
# rows that the fills (without a pipeline) and a pipeline's SGM and fills reach beyond the windows, inside a
# band's margin (see band_margin). Motorcycle quarter, bands of 100 rows (2026-12-20): the dense WTA equal to
# the whole image's from 32 rows on; at 64, 0.005% of the pixels differ by more than 0.5 px with `middlebury`,
# none with `kitti2015`, 0.057% (at most 2.85 px) with `middlebury_shift_asw` (at 8 rows: 0.05-0.21%, up to 36 px).
# Textureless walls carry SGM and the fills further: OAK-D `corridor` in bands of 120 rows, 3.8% / 6.1% of the
# pixels (`middlebury` / `middlebury_shift_asw`), 0.06% / 0.12% of those the mask keeps; 128 rows: 0.6% / 1.8%.
_FILL_MARGIN = 32
_PIPELINE_MARGIN = 64


def peak_volume_factor(config: PipelineConfig | None) -> float:
    """Peak bytes of a prediction over those of its similarity volume (``B (D+1) H W`` float32)."""
    factor = _PEAK_WTA
    if config is None:
        return factor
    if config.shift_radius and config.runs("shift"):
        factor += _PEAK_SHIFT
    if config.asw and config.runs("asw"):
        factor += _PEAK_ASW
    return factor + _PEAK_SGM


def _peak_factor(config: PipelineConfig | None, device: torch.device) -> float:
    """:func:`peak_volume_factor`, times the heap's overhead where freed CPU memory is retained."""
    from .hardware import freed_memory_retained

    retained = device.type == "cpu" and freed_memory_retained()
    return peak_volume_factor(config) * (_RETAINED_OVERHEAD if retained else 1.0)


def band_margin(metric: torch.nn.Module, config: PipelineConfig | None, dense: bool = True) -> int:
    """Rows computed above and below each band and then dropped.

    The receptive field's half makes each band's similarity volume, so its winner-take-all map and mask,
    equal to the whole image's. The fills (``dense``) search along 16 directions, and a pipeline's SGM runs
    along columns: neither has a fixed reach, so 32 rows (fills) or 64 (a pipeline, after its shiftable and
    ASW windows) are added, which leave their maps equal, or nearly, to the whole image's (measured above).
    """
    margin = int(getattr(metric, "receptive_field", 1)) // 2
    if config is None:
        return margin + (_FILL_MARGIN if dense else 0)
    margin += config.shift_radius if config.runs("shift") else 0
    margin += config.asw_radius if config.asw and config.runs("asw") else 0
    return margin + _PIPELINE_MARGIN


class MemoryLimitError(ValueError):
    """``SSDM_MEMORY_LIMIT`` is not a size."""


_SIZE_UNITS = {"": 1, "k": 2**10, "m": 2**20, "g": 2**30, "t": 2**40}


def memory_limit() -> int | None:
    """Bytes that a prediction may use, from the environment variable ``SSDM_MEMORY_LIMIT`` (``8G``,
    ``512M``, ``1.5GiB``, or bytes; for a shared machine); None where it is not set."""
    value = os.environ.get("SSDM_MEMORY_LIMIT", "").strip()
    if not value:
        return None
    match = re.fullmatch(r"([0-9]*\.?[0-9]+)\s*([kmgt]?)(i?b)?", value.lower())
    if match is None or float(match.group(1)) <= 0:
        raise MemoryLimitError(
            f"SSDM_MEMORY_LIMIT={value!r} is not a size: give bytes or a number with K, M, G or T (e.g. 8G)"
        )
    return int(float(match.group(1)) * _SIZE_UNITS[match.group(2)])


def available_memory(device: torch.device) -> int | None:
    """Bytes free for new tensors on ``device``: ``MemAvailable`` of ``/proc/meminfo`` on CPU, the free
    device memory plus the allocator's cached blocks on CUDA, at most :func:`memory_limit`; None where it
    cannot be read and no limit is set."""
    limit = memory_limit()
    free: int | None = None
    if device.type == "cuda":
        free_device, _ = torch.cuda.mem_get_info(device)
        free = int(free_device + torch.cuda.memory_reserved(device) - torch.cuda.memory_allocated(device))
    elif device.type == "cpu":
        try:
            with open("/proc/meminfo") as handle:
                for line in handle:
                    if line.startswith("MemAvailable:"):
                        free = int(line.split()[1]) * 1024
                        break
        except (OSError, ValueError, IndexError):
            free = None
    if free is None:
        return limit
    return free if limit is None else min(free, limit)


def check_memory(
    batch: int,
    height: int,
    width: int,
    max_disparity: int,
    config: PipelineConfig | None,
    device: torch.device,
    band_rows: int | None = None,
    margin: int = 0,
    available: int | None = None,
    hint: str | None = None,
    ran_out: bool = False,
    keep_volume: bool = False,
) -> None:
    """Refuse, before any work, a prediction whose volumes would not fit in free memory.

    Args:
        batch, height, width, max_disparity: the pair(s) and the range searched.
        config: the pipeline (None: winner-take-all); sets :func:`peak_volume_factor`.
        device: where the volume lives.
        band_rows, margin: bands of ``band_rows`` rows with ``margin`` rows each side (None: whole images).
        available: free bytes; None reads :func:`available_memory` (and checks nothing where it is unknown).
        hint: what the message tells the user to do; None: a ``band_rows`` that fits.
        ran_out: the attempt itself ran out of memory (CUDA's allocator): refuse whatever the estimate says.
        keep_volume: the whole volume is also kept (``save_cost_volume``), bands or not.

    Raises:
        NotEnoughMemoryError: naming the size, the memory needed and free, and a ``band_rows`` that fits.
    """
    available = available_memory(device) if available is None else available
    if available is None:
        return
    factor = _peak_factor(config, device)
    cells = _volume_row_bytes(batch, width, max_disparity)
    rows = height if band_rows is None else min(height, band_rows + 2 * margin)
    kept = cells * height if keep_volume and band_rows is not None else 0  # whole images: the volume itself
    needed = factor * cells * rows + kept
    if needed <= available and not ran_out:
        return
    if hint is None:
        fits = _rows_that_fit(available - kept, factor * cells, margin)
        hint = (
            f"predict in bands of rows: band_rows {min(fits, height)} (--band_rows in `ssdm predict`)"
            if fits >= 1
            else "not even one band row fits: lower max_disparity or downscale the images"
        )
    shape = f"{height}x{width}" + (f" (bands of {band_rows} rows + {margin} each side)" if band_rows else "")
    limit = memory_limit()
    free = "is free" if limit is None or limit > available else "is allowed (SSDM_MEMORY_LIMIT)"
    what = f"ran out of {device.type} memory: " if ran_out else ""
    raise NotEnoughMemoryError(
        f"{what}a {shape} image at max_disparity {max_disparity} needs about {_size(needed)} on {device.type} "
        f"({factor:.2f}x its similarity volume), and {_size(available)} {free}: {hint}"
    )


def _volume_row_bytes(batch: int, width: int, max_disparity: int) -> int:
    """Bytes of one image row of a float32 similarity volume."""
    return batch * width * (max_disparity + 1) * 4


def _rows_that_fit(available: float, row_bytes: float, margin: int) -> int:
    """Rows of a band whose volumes, margins included, fill at most 0.8 of ``available`` bytes (a fifth is
    left for everything else); < 1 where not even one row fits."""
    return int(0.8 * available / row_bytes) - 2 * margin


@torch.no_grad()
def wta_disparities(
    metric: torch.nn.Module, left: torch.Tensor, right: torch.Tensor, max_disparity: int
) -> tuple[torch.Tensor, torch.Tensor]:
    """The left and right views' WTA disparities ``(B, H, W)`` of a pair, from the metric's similarity volume
    (the right view's from the same volume, :func:`~ssdm_lightning.metrics.right_wta_disparity`).

    Where the whole volume would not fit in free memory (:func:`available_memory`) the volume is computed in
    bands of rows with the receptive field's half as margin, which give the same maps (the zoo's metrics are
    row-local), so evaluation never refuses a large pair for want of memory.
    """
    from .metrics import right_wta_disparity, wta_disparity

    batch, _, height, width = left.shape
    row_bytes = _peak_factor(None, left.device) * _volume_row_bytes(batch, width, max_disparity)
    available = available_memory(left.device)
    if available is None or row_bytes * height <= available:
        volume = metric.cost_volume(left, right, max_disparity)
        return wta_disparity(volume), right_wta_disparity(volume)
    margin = int(getattr(metric, "receptive_field", 1)) // 2
    band = _rows_that_fit(available, row_bytes, margin)
    if band < 1:  # refused where one row and its margins exceed what is free, else one row at a time
        check_memory(batch, height, width, max_disparity, None, left.device, 1, margin, available)
        band = 1
    disp = torch.empty((batch, height, width), dtype=torch.float32, device=left.device)
    disp_right = torch.empty_like(disp)
    for r0, r1, lo, hi in band_windows(height, band, margin):
        part = metric.cost_volume(left[:, :, lo:hi], right[:, :, lo:hi], max_disparity)
        disp[:, r0:r1] = wta_disparity(part)[:, r0 - lo : r1 - lo]
        disp_right[:, r0:r1] = right_wta_disparity(part)[:, r0 - lo : r1 - lo]
        del part
    return disp, disp_right


def band_windows(height: int, band: int, margin: int) -> list[tuple[int, int, int, int]]:
    """``(r0, r1, lo, hi)`` per band: rows ``r0..r1-1`` are kept from the rows ``lo..hi-1`` computed.

    Every window has the same ``band + 2 margin`` rows (at the image's top and bottom it is shifted inwards,
    so the kept rows keep at least ``margin`` rows on each side that the image has): one shape for every
    band, so the allocator and the pipeline's workspace reuse the same blocks from band to band.
    """
    if band < 1 or margin < 0:
        raise ValueError(f"band must be >= 1 and margin >= 0, got {band} and {margin}")
    size = min(height, band + 2 * margin)
    windows = []
    for r0 in range(0, height, band):
        r1 = min(height, r0 + band)
        lo = min(max(0, r0 - margin), height - size)
        windows.append((r0, r1, lo, lo + size))
    return windows


def _size(n: float) -> str:
    for unit, scale in (("GiB", 2**30), ("MiB", 2**20)):
        if n >= scale:
            return f"{n / scale:.1f} {unit}"
    return f"{n / 2**10:.0f} KiB"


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
    towers = _tower_precision(options.precision, left.device)
    if band is None:
        with torch.no_grad(), towers():
            volume = metric.cost_volume(left, right, max_disparity)
        disp, mask = predict_volume(volume, left, right, config, options, kind, workspace)
    else:
        disp = torch.empty((batch, height, width), dtype=torch.float32, device=left.device)
        mask = torch.empty((batch, height, width), dtype=torch.bool, device=left.device)
        # the zoo's layout (disparity innermost), so that the bands copy in row blocks
        volume = left.new_empty((batch, height, width, max_disparity + 1)).permute(0, 3, 1, 2) if keep_volume else None
        for r0, r1, lo, hi in band_windows(height, band, margin):
            with torch.no_grad(), towers():
                part = metric.cost_volume(left[:, :, lo:hi], right[:, :, lo:hi], max_disparity)
            d, m = predict_volume(part, left[:, :, lo:hi], right[:, :, lo:hi], config, options, kind, workspace)
            disp[:, r0:r1], mask[:, r0:r1] = d[:, r0 - lo : r1 - lo], m[:, r0 - lo : r1 - lo]
            if volume is not None:
                volume[:, :, r0:r1] = part[:, :, r0 - lo : r1 - lo]
            del part
    return disp, mask, volume


@functools.cache
def _say_once(line: str) -> None:
    print(line, flush=True)


def _tower_precision(precision: str, device: torch.device):
    """A context factory: bf16 autocast around the metric's volume where ``precision`` picks it
    (:func:`~ssdm_lightning.hardware.tower_precision`; its line printed once per process), else nothing."""
    from .hardware import tower_precision

    dtype, line = tower_precision(precision, device)
    if line is not None:
        _say_once(line)
    if dtype is None:
        return contextlib.nullcontext
    return lambda: torch.autocast(device.type, dtype=dtype)


# -- one call from Python -------------------------------------------------------------------------------
ImageLike = str | Path | np.ndarray | torch.Tensor

# the datamodules' KITTI range; other pipelines search a quarter of the width
_KITTI_MAX_DISPARITY = 228


def default_max_disparity(pipeline: str | None, width: int) -> int:
    """The disparity range searched when none is given: 228 for the KITTI presets, else ``width // 4``
    (both below ``width``)."""
    if pipeline is not None and str(pipeline).startswith("kitti"):
        return min(_KITTI_MAX_DISPARITY, width - 1)
    return max(1, min(width // 4, width - 1))


def _gray(image: ImageLike, name: str) -> np.ndarray:
    """``(H, W)`` float32 gray from a path or an ``(H, W)`` / ``(H, W, 3)`` array (8 or 16 bit, or float)."""
    from datamodules.formats import read_gray
    from datamodules.pairs import to_gray

    if isinstance(image, (str, Path)):
        return read_gray(image)
    if isinstance(image, torch.Tensor):
        image = image.detach().cpu().numpy()
    if not isinstance(image, np.ndarray):
        raise TypeError(f"{name}: expected a path or an (H, W) / (H, W, 3) array, got {type(image).__name__}")
    if image.ndim not in (2, 3):
        raise ValueError(f"{name}: expected an (H, W) or (H, W, 3) image, got shape {image.shape}")
    if image.dtype == np.uint16:
        image = image.astype(np.float32) / 257.0  # as read_gray: the same scale as 8-bit files
    return to_gray(image, f"{name} image")


def check_image_size(metric: torch.nn.Module, shape: tuple[int, int], name: str) -> None:
    """``ValueError`` for an ``(H, W)`` image smaller than the metric's receptive field: every patch would be
    mostly padding, and its map noise that the mask half keeps (``fit`` refuses such a pair too)."""
    field = int(getattr(metric, "receptive_field", 1))
    if min(shape) < field:
        raise ValueError(
            f"{name}: the image is {shape[1]}x{shape[0]} (width x height), smaller than the receptive field "
            f"{field}x{field} of {zoo.metric_name(metric) if isinstance(metric, zoo.StereoMetric) else type(metric).__name__}: "
            "give larger images"
        )


def load_weights(weights: str | Path) -> tuple[torch.nn.Module, str]:
    """A metric in eval mode and its zoo name, from a shipped name (``zoo.list_pretrained()``), a zoo model
    without parameters (``"ad"``, ``"census"``) or an ``ssdm fit`` checkpoint file."""
    text = str(weights)
    if text in zoo.PRETRAINED:
        return zoo.pretrained(text), zoo.PRETRAINED[text][0]
    if text in zoo.list_models():
        metric = zoo.get_model(text)
        if metric.trainable:
            raise ValueError(
                f"weights {text!r} names an untrained network; give shipped weights "
                f"({', '.join(zoo.list_pretrained())}) or a checkpoint file"
            )
        return metric.eval(), text
    if Path(text).is_dir():
        found = sorted(Path(text).rglob("*.ckpt"))
        hint = f" (it holds {len(found)}, e.g. {str(found[0])!r})" if found else ""
        raise ValueError(f"weights {text!r} is a folder: give a checkpoint file{hint} or a shipped name")
    if text.endswith(".ckpt"):
        if not Path(text).is_file():
            raise FileNotFoundError(f"checkpoint {text!r} does not exist")
        from .module import metric_from_checkpoint

        metric = metric_from_checkpoint(text)  # weights_only: a checkpoint holding code is refused, not run
        return metric, zoo.metric_name(metric)
    valid = zoo.list_pretrained() + [m for m in zoo.list_models() if not zoo.get_model(m).trainable]
    raise ValueError(f"unknown weights {text!r}; valid: {', '.join(valid)} or a .ckpt file")


def disparity(
    left: ImageLike,
    right: ImageLike,
    weights: str | Path = "mccnn_fst_kitti",
    pipeline: str | None = "kitti2015",
    max_disparity: int | None = None,
    *,
    dense: bool = True,
    confidence_threshold: float = PredictOptions.confidence_threshold,
    device: str | torch.device | None = None,
    return_mask: bool = False,
    return_cost_volume: bool = False,
    band_rows: int | None = None,
    precision: str = "32",
) -> np.ndarray | tuple[np.ndarray, ...]:
    """Disparity map of one rectified pair, in one call (the numbers of ``ssdm predict``).

    Args:
        left, right: paths, or ``(H, W)`` gray / ``(H, W, 3)`` RGB arrays, uint8, uint16 or float (each image
            is normalised to zero mean, unit std, so the scale does not matter).
        weights: shipped weights (:func:`zoo.list_pretrained`: ``"mccnn_fst_kitti"`` for driving scenes,
            ``"mccnn_fst_mb"`` indoors, ...), ``"ad"`` / ``"census"``, or an ``ssdm fit`` checkpoint (``.ckpt``).
        pipeline: MC-CNN post-processing preset (``kitti2012``, ``kitti2015``, ``middlebury``; ``middlebury_asw``
            with adaptive support weights first, ``middlebury_shift_asw`` with shiftable windows before those) or
            YAML file; with shipped ``weights`` a preset takes the settings chosen for them on the validation
            pool (``zoo.pipeline_settings``); None: winner-take-all.
        max_disparity: largest disparity searched; None: :func:`default_max_disparity`.
        dense: fill every pixel (see the module docstring); False: the preset's exact output.
        confidence_threshold: the mask's best / second-best cost ratio (:class:`PredictOptions`).
        device: ``"cpu"``, ``"cuda"``...; None: CUDA when available, else CPU.
        return_mask: also return the ``(H, W)`` bool validity mask.
        return_cost_volume: also return the ``(D+1, H, W)`` float32 similarity volume.
        band_rows: None: the whole image at once; N: bands of N rows, for images whose similarity volume
            does not fit in memory (:class:`PredictOptions`; a :class:`NotEnoughMemoryError` names a size
            that fits).
        precision: the towers' precision, ``"32"``, ``"bf16"`` or ``"auto"`` (bf16 autocast where the
            hardware computes it natively, else float32: :class:`PredictOptions`).

    Returns:
        ``(H, W)`` float32 disparity, or a tuple ``(disparity, mask[, cost_volume])`` / ``(disparity,
        cost_volume)`` as asked.

    Example:
        >>> from skimage.data import stereo_motorcycle
        >>> left, right, gt = stereo_motorcycle()
        >>> d, mask = disparity(left, right, "mccnn_fst_mb", "middlebury", max_disparity=64, device="cpu",
        ...                     return_mask=True)
        >>> d.shape, mask.dtype
        ((500, 741), dtype('bool'))
        >>> ok = mask & np.isfinite(gt)
        >>> float(np.mean(np.abs(d[ok] - gt[ok]) > 3)) < 0.05  # bad-3 on the pixels the mask keeps
        True
    """
    from datamodules.lines import pair_to_sample
    from datamodules.pairs import StereoPair, check_max_disparity

    from .pipeline import load_pipeline_config

    left_gray, right_gray = _gray(left, "left"), _gray(right, "right")
    if left_gray.shape != right_gray.shape:
        raise ValueError(f"left and right images differ in size: {left_gray.shape} vs {right_gray.shape}")
    width = left_gray.shape[1]
    if max_disparity is None:
        max_disparity = default_max_disparity(pipeline, width)
    # 16.9 is not 16 and True is not 1: an int or nothing (numpy ints pass), checked against the width
    max_disparity = check_max_disparity(max_disparity, width, "disparity()")
    metric, _ = load_weights(weights)
    check_image_size(metric, left_gray.shape, "disparity()")
    kind = similarity_kind(metric)
    # shipped weights carry the settings chosen for them on the validation pool (zoo.pipeline_settings)
    config = None if pipeline is None else load_pipeline_config(pipeline, weights=str(weights), similarity=kind)
    options = PredictOptions(
        dense=dense, confidence_threshold=confidence_threshold, band_rows=band_rows, precision=precision
    )
    sample = pair_to_sample(StereoPair("pair", left_gray, right_gray, int(max_disparity)))
    device = torch.device(device if device is not None else ("cuda" if torch.cuda.is_available() else "cpu"))
    metric = metric.to(device)
    result = predict_pair(
        metric, sample["left"][None].to(device), sample["right"][None].to(device), int(max_disparity), config,
        options, kind, keep_volume=return_cost_volume,
    )  # fmt: skip
    out: list[np.ndarray] = [result.disparity[0].cpu().numpy()]
    if return_mask:
        out.append(result.mask[0].cpu().numpy())
    if return_cost_volume:
        out.append(result.cost_volume[0].float().cpu().numpy())
    return out[0] if len(out) == 1 else tuple(out)
