"""The compiled SGM scans of the pipeline: one pass per direction over the similarity volume, the lanes of a
scan in parallel over numba's threads (see :mod:`ssdm_lightning.pipeline.kernels` for why and how exact).

Imports numba: only :func:`~ssdm_lightning.pipeline.kernels.numba_kernels` imports this module, once numba
is known to be importable.
"""

from __future__ import annotations

import numba
import numpy as np

__all__ = ["worst_costs", "sgm_rows", "sgm_columns"]

# The scans assume no NaN (the costs are filled first), which lets LLVM vectorise the minimum over d;
# no other fast-math flag: no reassociation, so the floats stay those of the torch scan.
_SCAN_MATH = {"nnan"}

# Inside the loops over d every index is d plus a constant: an offset known only at run time makes numba
# check it for wraparound, which stops LLVM vectorising; so the helpers take 1-D views of a pixel.


@numba.njit(inline="always", fastmath=_SCAN_MATH)
def scan_step(
    cost, oc, rc, a2, alo, ahi, m2, mlo, mhi, three, low, prev, cur, acc, first, box, box_f
):  # pragma: no cover - compiled
    """One SGM step at one pixel, its costs ``cost`` ``(D+1,)`` and the other image's edge classes at
    its matches ``oc`` ``(D+1,)``, from ``prev`` (``(D+3,)``, padded with +inf at both ends) into
    ``cur``, added to (``first``: written into) ``acc``; returns the new minimum. The float operations
    are those of the torch scan, in its order. Two loops (the recursion as compare-selects, then the
    sum) each vectorise over d; one loop with both does not. ``three`` picks one of two loops: a test of it
    inside the loop was if-converted, both branches computed and blended (15% slower)."""
    ndisp = cost.shape[0]
    low_agree = low + a2
    low_mixed = low + m2
    if three:
        for d in range(ndisp):
            agree = oc[d] == rc
            best = low_agree if agree else low_mixed
            p = prev[d + 1]
            best = p if p < best else best
            t = prev[d] + (alo if agree else mlo)
            best = t if t < best else best
            t = prev[d + 2] + (ahi if agree else mhi)
            best = t if t < best else best
            cur[d + 1] = (best + cost[d]) - low
    else:
        for d in range(ndisp):
            agree = oc[d] == rc
            best = low_agree if agree else low_mixed
            p = prev[d + 1]
            best = p if p < best else best
            lo = prev[d]
            hi = prev[d + 2]
            t = (lo if lo < hi else hi) + (alo if agree else mlo)
            best = t if t < best else best
            cur[d + 1] = (best + cost[d]) - low
    return accumulate(cur, acc, first, box, box_f)


@numba.njit(inline="always")
def order_key(bits):  # pragma: no cover - compiled
    """The int32 bits of a float32 made a monotonic integer key (``a < b`` as floats iff as keys, for
    every non-NaN float; -0 < +0); its own inverse, so it also turns a key back into the float's bits."""
    return bits ^ ((bits >> 31) & 0x7FFFFFFF)


@numba.njit(inline="always")
def key_float(key, box, box_f):  # pragma: no cover - compiled
    """The float32 whose :func:`order_key` is ``key``, through ``box`` / ``box_f`` (an int32 and its view)."""
    box[0] = order_key(key)
    return box_f[0]


@numba.njit(inline="always", fastmath=_SCAN_MATH)
def accumulate(cur, acc, first, box, box_f):  # pragma: no cover - compiled
    """``acc (+)= cur[1:-1]``; returns ``min(cur[1:-1])``. The minimum runs on :func:`order_key` of the
    floats' bits (exact for every non-NaN float): LLVM vectorises an integer minimum, not a float one.
    ``box`` / ``box_f``: one int32 and its float32 view."""
    ndisp = acc.shape[0]
    keys = cur.view(np.int32)
    low_key = 0x7FFFFFFF
    if first:
        for d in range(ndisp):
            acc[d] = cur[d + 1]
            k = order_key(keys[d + 1])
            low_key = k if k < low_key else low_key
    else:
        for d in range(ndisp):
            acc[d] += cur[d + 1]
            k = order_key(keys[d + 1])
            low_key = k if k < low_key else low_key
    return key_float(low_key, box, box_f)


@numba.njit(inline="always", fastmath=_SCAN_MATH)
def copy_costs(source, target):  # pragma: no cover - compiled
    """``target[:D+1] = source`` (a slice assignment is several times slower than this loop)."""
    for d in range(source.shape[0]):
        target[d] = source[d]


@numba.njit(inline="always")
def padded_length(ndisp):  # pragma: no cover - compiled
    """D+1 rounded up to a multiple of 16: the scans run over whole vectors, the padding +inf (no
    scalar remainder loop, which cost a third of the time at D+1 = 229)."""
    return (ndisp + 15) // 16 * 16


@numba.njit(inline="always", fastmath=_SCAN_MATH)
def scan_start(cost, prev, acc, first, box, box_f):  # pragma: no cover - compiled
    for d in range(cost.shape[0]):
        prev[d + 1] = cost[d]
    return accumulate(prev, acc, first, box, box_f)


@numba.njit(inline="always", fastmath=_SCAN_MATH)
def read_costs(src, bits, scale, offset, worst, out):  # pragma: no cover - compiled
    """``out[d]`` = the cost ``src[d] * scale + offset`` of one pixel's cells, ``worst`` where that is not
    finite. Finiteness is read from the float32 bits (``nnan`` would fold a float test away)."""
    for d in range(out.shape[0]):
        c = src[d] * scale + offset
        finite = (bits[d] & 0x7F800000) != 0x7F800000
        out[d] = c if finite and np.abs(c) < np.inf else worst  # (the map can overflow a huge cell)


@numba.njit(inline="always", fastmath=_SCAN_MATH)
def read_shifted_costs(src_row, bits_row, x, scale, offset, worst, out):  # pragma: no cover - compiled
    """:func:`read_costs` of the right view's pixel ``x`` from the left view's row of cells ``src_row``
    ``(W, D+1)``: cell d is ``src_row[x + d, d]``, ``worst`` where ``x + d`` leaves the image."""
    inside = min(out.shape[0], src_row.shape[0] - x)
    for d in range(inside):
        c = src_row[x + d, d] * scale + offset
        finite = (bits_row[x + d, d] & 0x7F800000) != 0x7F800000
        out[d] = c if finite and np.abs(c) < np.inf else worst
    for d in range(max(inside, 0), out.shape[0]):
        out[d] = worst


@numba.njit(inline="always", fastmath=_SCAN_MATH)
def halving_max(tmp):  # pragma: no cover - compiled
    """The maximum of ``tmp`` (a power of two >= 16 long), which it overwrites."""
    m = tmp.shape[0]
    while m > 16:
        h = m // 2
        for d in range(h):
            p = tmp[d]
            q = tmp[d + h]
            tmp[d] = p if p > q else q
        m = h
    high = np.float32(-np.inf)
    for d in range(m):
        p = tmp[d]
        high = p if p > high else high
    return high


@numba.njit(parallel=True, cache=True, fastmath=_SCAN_MATH)
def worst_costs(src, bits, scale, offset):  # pragma: no cover - compiled
    """The largest finite ``src * scale + offset`` of ``(H, W, D+1)`` float32 cells, and of those with
    ``x >= d`` (the cells of the right view's volume); -inf where there is none. A pixel's costs go
    through a buffer (-inf where not finite) whose maximum is found by halving, which vectorises."""
    height, width, ndisp = src.shape
    row_all = np.full(height, -np.inf, dtype=np.float32)
    row_shift = np.full(height, -np.inf, dtype=np.float32)
    for y in numba.prange(height):
        tmp = np.empty(ndisp, dtype=np.float32)
        size = 16  # a power of two >= D+1: the halvings write below size / 2 < D+1, the tail stays -inf
        while size < ndisp:
            size *= 2
        buf = np.full(size, -np.inf, dtype=np.float32)
        m_all = np.float32(-np.inf)
        m_shift = np.float32(-np.inf)
        for x in range(width):
            cells = src[y, x]
            cell_bits = bits[y, x]
            for d in range(ndisp):
                c = cells[d] * scale + offset
                finite = (cell_bits[d] & 0x7F800000) != 0x7F800000
                tmp[d] = c if finite and np.abs(c) < np.inf else np.float32(-np.inf)
            for d in range(ndisp):
                buf[d] = tmp[d]
            high = halving_max(buf)
            m_all = high if high > m_all else m_all
            if x < ndisp - 1:  # the right view has only d <= x here
                for d in range(ndisp):
                    buf[d] = tmp[d] if d <= x else np.float32(-np.inf)
                high = halving_max(buf)
            m_shift = high if high > m_shift else m_shift
        row_all[y] = m_all
        row_shift[y] = m_shift
    return row_all.max(), row_shift.max()


@numba.njit(parallel=True, cache=True, fastmath=_SCAN_MATH)
def sgm_rows(
    src,
    bits,
    scale,
    offset,
    worst,
    shift,
    ref_codes,
    oth_codes,
    sign,
    agree,
    mixed,
    three,
    run,
    acc,
    n_chunks,
    costs_out,
):  # pragma: no cover - compiled
    """The horizontal scans (directions 0: left-to-right, 1: right-to-left, where ``run``) of every row:
    ``acc[y, x, :] = L_0 + L_1``; chunks of rows in parallel.

    src, bits ``(H, W, D+1)`` float32 cells and their bits (with ``shift`` the left view's, read as the
    right view's: :func:`read_shifted_costs`; ``costs_out`` ``(H, W, D+1)`` then receives the right view's
    costs, which the vertical scans read: their reads of a diagonal of the left view's cells would fetch
    each row from memory once per block of columns); ref_codes ``(4, H, W)``; oth_codes
    ``(4, H, W + D+1)``; agree ``(4, 3, H, W)`` (P2, P1 low, P1 high where the edges agree); mixed
    ``(4, 3)``; three, run ``(4,)``; acc ``(H, W, D+1)``.
    """
    height, width, ndisp = acc.shape
    inf = np.float32(np.inf)
    padded = padded_length(ndisp)
    for chunk in numba.prange(n_chunks):
        cost = np.full(padded, inf, dtype=np.float32)  # one pixel's costs, +inf padding
        box = np.empty(1, dtype=np.int32)
        box_f = box.view(np.float32)
        prev = np.full(padded + 2, inf, dtype=np.float32)
        cur = np.full(padded + 2, inf, dtype=np.float32)
        for y in range(chunk * height // n_chunks, (chunk + 1) * height // n_chunks):
            if shift:  # the right view's costs of the row, straight into their volume
                for x in range(width):
                    read_shifted_costs(src[y], bits[y], x, scale, offset, worst, costs_out[y, x])
            first = True
            for r in range(2):
                if not run[r]:
                    continue
                forward = r == 0
                oc_row = oth_codes[r, y]
                # a pixel's costs are converted again in each scan: a buffer of the whole row's (with
                # the row's sums, 2.3 MB) would not stay in a 2 MB L2 cache
                for k in range(width):
                    x = k if forward else width - 1 - k
                    if shift:
                        copy_costs(costs_out[y, x], cost)
                    else:
                        read_costs(src[y, x], bits[y, x], scale, offset, worst, cost[:ndisp])
                    if k == 0:
                        low = scan_start(cost, prev, acc[y, x], first, box, box_f)
                        continue
                    start = x if sign > 0 else width - 1 - x
                    low = scan_step(cost, oc_row[start : start + padded], ref_codes[r, y, x], agree[r, 0, y, x],
                                    agree[r, 1, y, x], agree[r, 2, y, x], mixed[r, 0], mixed[r, 1],
                                    mixed[r, 2], three[r], low, prev, cur, acc[y, x], first, box, box_f)  # fmt: skip
                    prev, cur = cur, prev
                first = False


@numba.njit(parallel=True, cache=True, fastmath=_SCAN_MATH)
def sgm_columns(
    src,
    bits,
    scale,
    offset,
    worst,
    shift,
    ref_codes,
    oth_codes,
    sign,
    agree,
    mixed,
    three,
    run,
    acc,
    has_rows,
    n_dirs,
    block,
    disp,
    store_mean,
):  # pragma: no cover - compiled
    """The vertical scans (directions 2: top-down, 3: bottom-up, where ``run``) of blocks of ``block``
    columns in parallel, then the mean: ``acc = (acc + (L_2 + L_3)) / n_dirs`` (``acc`` holds the
    horizontal sum where ``has_rows``), the grouping of the torch scans; ``disp[y, x]`` = its argmin
    (the first minimum); without ``store_mean`` only the argmin is written (the right view's). The
    vertical sums of a block wait in a buffer that stays in cache."""
    height, width, ndisp = acc.shape
    inf = np.float32(np.inf)
    n_blocks = (width + block - 1) // block
    divisor = np.float32(n_dirs)
    # x / n == x * (1 / n) exactly where 1 / n is a power of two (both the rounded x / n); else divide
    scale_by = np.float32(1.0 / n_dirs) if n_dirs in (1, 2, 4) else np.float32(0.0)
    padded = padded_length(ndisp)
    for blk in numba.prange(n_blocks):
        x0 = blk * block
        x1 = min(width, x0 + block)
        lanes = x1 - x0
        down = np.empty((height * lanes, padded), dtype=np.float32)  # row y * lanes + i
        prev = np.full((lanes, padded + 2), inf, dtype=np.float32)
        cur = np.full((lanes, padded + 2), inf, dtype=np.float32)
        lows = np.empty(lanes, dtype=np.float32)
        cost = np.full(padded, inf, dtype=np.float32)
        total = np.full(padded, inf, dtype=np.float32)
        box = np.empty(1, dtype=np.int32)
        box_f = box.view(np.float32)
        scanned = False
        for r in range(2, 4):
            if not run[r]:
                continue
            forward = r == 2
            for k in range(height):
                y = k if forward else height - 1 - k
                oc_row = oth_codes[r, y]
                for i in range(lanes):
                    x = x0 + i
                    if shift:
                        read_shifted_costs(src[y], bits[y], x, scale, offset, worst, cost[:ndisp])
                    else:
                        read_costs(src[y, x], bits[y, x], scale, offset, worst, cost[:ndisp])
                    if k == 0:
                        lows[i] = scan_start(cost, prev[i], down[y * lanes + i], not scanned, box, box_f)
                    else:
                        start = x if sign > 0 else width - 1 - x
                        lows[i] = scan_step(cost, oc_row[start : start + padded], ref_codes[r, y, x],
                                            agree[r, 0, y, x], agree[r, 1, y, x], agree[r, 2, y, x],
                                            mixed[r, 0], mixed[r, 1], mixed[r, 2], three[r], lows[i], prev[i],
                                            cur[i], down[y * lanes + i], not scanned, box, box_f)  # fmt: skip
                if k > 0:
                    prev, cur = cur, prev
            scanned = True
        # the mean and its argmin, pixel by pixel
        total_keys = total.view(np.int32)
        for y in range(height):
            for i in range(lanes):
                out = acc[y, x0 + i]
                vertical = down[y * lanes + i]
                if scanned and has_rows:
                    for d in range(ndisp):
                        total[d] = out[d] + vertical[d]
                elif scanned:
                    for d in range(ndisp):
                        total[d] = vertical[d]
                else:
                    for d in range(ndisp):
                        total[d] = out[d]
                if scale_by > 0:
                    for d in range(ndisp):
                        total[d] = total[d] * scale_by
                else:
                    for d in range(ndisp):
                        total[d] = total[d] / divisor
                if store_mean:
                    for d in range(ndisp):
                        out[d] = total[d]
                low_key = 0x7FFFFFFF  # the minimum on monotonic integer keys, as in accumulate
                for d in range(padded):  # the padding stays +inf
                    k = order_key(total_keys[d])
                    low_key = k if k < low_key else low_key
                lowest = key_float(low_key, box, box_f)
                best = padded  # the first d at the minimum (-0 == +0, as torch's argmin): an integer min
                for d in range(padded):
                    best = d if (total[d] == lowest and d < best) else best
                disp[y, x0 + i] = best if best < ndisp else 0
