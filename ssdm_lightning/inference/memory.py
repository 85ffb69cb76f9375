"""Memory checks of a prediction: the peak memory of a pair's similarity volume and pipeline, the
free memory (``SSDM_MEMORY_LIMIT`` caps it), one-line refusals before any work, and the bands of rows
that fit."""

from __future__ import annotations

import contextlib
import os
import re
from collections.abc import Iterator

import torch

from ssdm_lightning.pipeline import (
    PipelineConfig,
)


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
    from ssdm_lightning.system.hardware import freed_memory_retained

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
