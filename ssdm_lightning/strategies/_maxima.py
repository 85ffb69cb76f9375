"""Row and column maxima of a band outside one excluded interval, without autograd: where the losses'
hinges take their cells (see :mod:`.terms`).

``band_maxima(band, row_lo, row_hi, col_lo, col_hi)`` gives, for every dense row i, the largest
``band[b, i, d]`` with d outside ``[row_lo, row_hi]``, and for every dense column j the largest
``band[b, j + d, d]`` (``j + d < W``) with d outside ``[col_lo, col_hi]`` (an interval with lo > hi excludes
nothing), with the d where it lies (the first one on ties). ``-inf`` (and d = 0) where nothing finite is
left. Two backends as the DP: torch (CPU and CUDA; a few passes over the band) and numba (one pass in row
order, the columns' running maxima kept in a W-long array, in parallel over lines).
"""

from __future__ import annotations

import functools
from typing import Any

import torch

from ssdm_lightning.system.accelerator import check_backend, numba_module, use_numba

from ._band import column_band

__all__ = ["band_maxima", "NOTHING"]

NOTHING = (1, 0)  # an empty exclusion: lo > hi


def _torch_maxima(band: torch.Tensor, lo: torch.Tensor, hi: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    d = torch.arange(band.shape[2], device=band.device)
    excluded = (d >= lo[..., None]) & (d <= hi[..., None])
    return band.masked_fill(excluded | torch.isnan(band), float("-inf")).max(dim=2)


@functools.lru_cache(maxsize=1)
def _numba_maxima() -> Any:
    numba = numba_module()  # optional accelerator: imported only when asked for
    import numpy as np

    @numba.njit(parallel=True, cache=True)
    def maxima(band, row_lo, row_hi, col_lo, col_hi, row_v, row_d, col_v, col_d):  # pragma: no cover
        batch, width, n_disp = band.shape
        for b in numba.prange(batch):
            for j in range(width):
                col_v[b, j] = -np.inf
                col_d[b, j] = 0
            for i in range(width):
                best = -np.inf
                arg = 0
                lo, hi = row_lo[b, i], row_hi[b, i]
                for d in range(min(i, n_disp - 1) + 1):  # d > i: outside the image
                    v = band[b, i, d]
                    if v > best and (d < lo or d > hi):
                        best = v
                        arg = d
                    j = i - d
                    if v > col_v[b, j] and (d < col_lo[b, j] or d > col_hi[b, j]):
                        col_v[b, j] = v
                        col_d[b, j] = d
                row_v[b, i] = best
                row_d[b, i] = arg

    return maxima


@torch.no_grad()
def band_maxima(
    band: torch.Tensor,
    row_lo: torch.Tensor | int = NOTHING[0],
    row_hi: torch.Tensor | int = NOTHING[1],
    col_lo: torch.Tensor | int = NOTHING[0],
    col_hi: torch.Tensor | int = NOTHING[1],
    backend: str = "auto",
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
    """Row and column maxima of ``band`` ``(B, W, D+1)`` outside the excluded d intervals.

    Args:
        band: banded similarity, ``-inf`` at invalid cells (NaN cells are skipped).
        row_lo, row_hi: ``(B, W)`` (or scalars) excluded d interval of each dense row i (inclusive).
        col_lo, col_hi: the same for each dense column j.
        backend: ``"auto"`` (numba on CPU when importable), ``"torch"`` or ``"numba"``.

    Returns:
        ``row_value``, ``row_d``, ``col_value``, ``col_d``, each ``(B, W)`` (values in the band's dtype).
    """
    check_backend(backend)
    batch, width, n_disp = band.shape
    full = lambda v: torch.as_tensor(v, device=band.device).expand(batch, width)  # noqa: E731
    row_lo, row_hi, col_lo, col_hi = (full(v) for v in (row_lo, row_hi, col_lo, col_hi))
    if use_numba(band.device, backend):
        import numpy as np

        src = band.detach().to("cpu").contiguous().numpy()
        as_np = lambda t: t.to(device="cpu", dtype=torch.int64).contiguous().numpy()  # noqa: E731
        row_v = np.empty((batch, width), dtype=src.dtype)
        col_v = np.empty_like(row_v)
        row_d = np.empty((batch, width), dtype=np.int64)
        col_d = np.empty_like(row_d)
        _numba_maxima()(src, as_np(row_lo), as_np(row_hi), as_np(col_lo), as_np(col_hi), row_v, row_d, col_v, col_d)
        dev = band.device
        return (
            torch.from_numpy(row_v).to(dev),
            torch.from_numpy(row_d).to(dev),
            torch.from_numpy(col_v).to(dev),
            torch.from_numpy(col_d).to(dev),
        )
    row_v, row_d = _torch_maxima(band, row_lo, row_hi)
    col_v, col_d = _torch_maxima(column_band(band), col_lo, col_hi)
    return row_v, row_d, col_v, col_d
