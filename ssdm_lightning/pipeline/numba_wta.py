"""The compiled winner-take-all maps of a similarity volume: the left view's argmax, the right view's argmax
read from the left view's cells, and the confidence ratio of the mask, rows in parallel over numba's threads.

The torch steps make one pass over the ``H * W * (D+1)`` cells for the left argmax, a shifted copy of every
row block for the right one and a cost copy for the ratio (KITTI, D 228: 0.09 + 0.53 + 0.18 s on 2 cores);
here a row's cells are read once, from cache, for all three. The values are torch's: the first maximum
(NaN never wins), the right view's cells ``left[y, x + d, d]`` (-inf beyond the image), the ratio's float32
operations in torch's order.

Imports numba: only :func:`~ssdm_lightning.pipeline.kernels.numba_kernels` imports this module, once numba
is known to be importable.
"""

from __future__ import annotations

import numba
import numpy as np

__all__ = ["wta_maps", "cost_ratios"]


@numba.njit(inline="always")
def ratio_of(cells, bits, d_hat, scale, offset, buf, buf_keys):  # pragma: no cover - compiled
    """The cost ratio of one pixel (:func:`~ssdm_lightning.inference.pair.cost_ratio`): cells ``(D+1,)``
    similarities and ``bits`` their int32 view, ``d_hat`` the chosen disparity in ``[0, D]``, a cell's cost
    ``s * scale + offset`` (``offset`` less the perfect match's cost), ``inf`` where not finite, at least 0.
    ``buf`` ``(D+1,)`` float32 and ``buf_keys`` its int32 view: the costs, whose minimum runs on their bits
    (costs are >= +0, whose bits order as the floats do): LLVM vectorises an integer minimum, not a float one.
    """
    ndisp = cells.shape[0]
    inf = np.float32(np.inf)
    zero = np.float32(0.0)
    for d in range(ndisp):
        c = cells[d] * scale + offset
        # finiteness from the similarity's bits (NaN or +-inf), then the map's overflow
        finite = (bits[d] & 0x7F800000) != 0x7F800000 and np.abs(c) < inf
        buf[d] = (c if c > zero else zero) if finite else inf  # (c > 0: -0.0 becomes +0.0)
    low = 0x7F800000  # +inf's bits
    for d in range(0, d_hat - 1):  # the choice and its two neighbours are no alternative
        k = buf_keys[d]
        low = k if k < low else low
    for d in range(d_hat + 2, ndisp):
        k = buf_keys[d]
        low = k if k < low else low
    c_hat = buf[d_hat]
    buf_keys[d_hat] = low  # (the buffer is rewritten for the next pixel) the alternative's float, from its bits
    c_alt = buf[d_hat]
    if not (c_alt < inf and c_hat < inf) or not c_alt > zero:
        return inf
    tiny = np.float32(1e-12)
    return c_hat / (c_alt if c_alt > tiny else tiny)


@numba.njit(parallel=True, cache=True)
def wta_maps(cells, bits, with_right, with_ratio, scale, offset, left, right, ratio):  # pragma: no cover - compiled
    """``cells`` ``(H, W, D+1)`` float32 similarities of the left view (``bits``: their int32 view); writes
    ``left`` ``(H, W)`` its argmax over d, ``right`` (``with_right``) the right view's, whose cell d at ``x``
    is ``cells[y, x + d, d]``, and ``ratio`` (``with_ratio``) :func:`ratio_of` at the left argmax. Rows in
    parallel."""
    height, width, ndisp = cells.shape
    neg = np.float32(-np.inf)
    for y in numba.prange(height):
        # the right view's running maxima, indexed by W - 1 - x_right = W - 1 - x + d: as x grows, a right
        # pixel's candidates come in increasing d, so a strict ">" keeps the first maximum, as argmax does
        best_right = np.full(width + ndisp, neg, dtype=np.float32)
        arg_right = np.zeros(width + ndisp, dtype=np.int32)
        buf = np.empty(ndisp, dtype=np.float32)
        buf_keys = buf.view(np.int32)
        for x in range(width):
            row = cells[y, x]
            high = neg
            arg = 0
            for d in range(ndisp):
                v = row[d]
                if v > high:  # NaN compares false: never the maximum
                    high = v
                    arg = d
            left[y, x] = arg
            if with_ratio:
                ratio[y, x] = ratio_of(row, bits[y, x], arg, scale, offset, buf, buf_keys)
            if with_right:
                base = width - 1 - x
                for d in range(ndisp):
                    v = row[d]
                    q = base + d
                    if v > best_right[q]:
                        best_right[q] = v
                        arg_right[q] = d
        if with_right:
            for x in range(width):
                right[y, x] = arg_right[width - 1 - x]


@numba.njit(parallel=True, cache=True)
def cost_ratios(cells, bits, chosen, scale, offset, ratio):  # pragma: no cover - compiled
    """``ratio[y, x]`` = :func:`ratio_of` of ``cells`` ``(H, W, D+1)`` (``bits``: their int32 view) at
    ``chosen`` ``(H, W)`` int64 disparities (in ``[0, D]``). Rows in parallel."""
    height, width, ndisp = cells.shape
    for y in numba.prange(height):
        buf = np.empty(ndisp, dtype=np.float32)
        buf_keys = buf.view(np.int32)
        for x in range(width):
            ratio[y, x] = ratio_of(cells[y, x], bits[y, x], chosen[y, x], scale, offset, buf, buf_keys)
