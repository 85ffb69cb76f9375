"""The compiled SGM of the pipeline: a view's costs converted once from the similarity volume into a padded
buffer (:func:`view_costs`, :func:`fill_worst`), the edge classes and penalties of the four directions
(:func:`direction_setup`), then one pass per direction over the costs, the lanes of a scan in parallel over numba's
threads (see :mod:`ssdm_lightning.pipeline.kernels` for why and how exact).

Imports numba: only :func:`~ssdm_lightning.pipeline.kernels.numba_kernels` imports this module, once numba
is known to be importable.
"""

from __future__ import annotations

import numba
import numpy as np

__all__ = ["view_costs", "largest_cost", "fill_worst", "direction_setup", "sgm_rows", "sgm_columns"]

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
def scan_start(cost, prev, acc, first, box, box_f):  # pragma: no cover - compiled
    for d in range(cost.shape[0]):
        prev[d + 1] = cost[d]
    return accumulate(prev, acc, first, box, box_f)


# the order key below every float's (:func:`order_key` of -NaN's bits is -2**31, of -inf's -2139095041)
_NO_KEY = -0x7FFFFFFF
_INF_KEY = 0x7F800000  # +inf's bits, its own key


@numba.njit(inline="always", fastmath=_SCAN_MATH)
def convert_pixel(cells, cell_bits, scale, offset, out):  # pragma: no cover - compiled
    """``out[d]`` = the cost ``cells[d] * scale + offset`` of one pixel's ``(D+1,)`` cells, +inf where that is
    not finite (the caller puts the worst cost there); returns the :func:`order_key` of the largest finite cost
    (``_NO_KEY`` if none) and whether a cell was not finite. Finiteness is read from the float32 bits (``nnan``
    would fold a float test away); the maximum runs on integer keys, which LLVM vectorises."""
    inf = np.float32(np.inf)
    bad = 0
    for d in range(cells.shape[0]):
        c = cells[d] * scale + offset
        ok = (cell_bits[d] & 0x7F800000) != 0x7F800000 and np.abs(c) < inf  # (the map can overflow a huge cell)
        out[d] = c if ok else inf
        bad += 0 if ok else 1
    keys = out.view(np.int32)
    high = np.int32(_NO_KEY)
    for d in range(cells.shape[0]):
        k = order_key(keys[d])
        k = k if k != _INF_KEY else np.int32(_NO_KEY)  # +inf: not finite, never the largest
        high = k if k > high else high
    return high, bad > 0


@numba.njit(parallel=True, cache=True, fastmath=_SCAN_MATH)
def view_costs(src, bits, scale, offset, shift, out, flagged):  # pragma: no cover - compiled
    """One view's costs, once, for all its scans: ``out[y, x, :D+1]`` = ``src * scale + offset`` (+inf where not
    finite), ``out[y, x, D+1:]`` = +inf (the scans' padding, ``sgm.padded_disparities``); ``flagged[y, x]`` where a
    cell was not finite. With ``shift`` the left view's cells ``src`` are read as the right view's: cell d of
    pixel x is ``src[y, x + d, d]`` (not finite where ``x + d`` leaves the image). Rows in parallel.

    src, bits ``(H, W, D+1)`` float32 cells and their bits; out ``(H, W, P)`` float32; flagged ``(H, W)`` bool.
    Returns ``(H,)`` int32: per row the :func:`order_key` of the largest finite cost (``_NO_KEY`` if none), which
    :func:`largest_cost` reads: for the left view the largest of all cells, for the right view of those with
    ``x >= d``, MC-CNN's value for impossible cells (:func:`fill_worst`)."""
    height, width, ndisp = src.shape
    padded = out.shape[2]
    inf = np.float32(np.inf)
    row_high = np.empty(height, dtype=np.int32)
    for y in numba.prange(height):
        gathered = np.empty(ndisp, dtype=np.float32)
        gathered_bits = gathered.view(np.uint32)
        high = np.int32(_NO_KEY)
        for x in range(width):
            cost = out[y, x]
            if shift:
                inside = min(ndisp, width - x)
                for d in range(inside):
                    gathered[d] = src[y, x + d, d]
                for d in range(inside, ndisp):
                    gathered_bits[d] = _INF_KEY  # outside the image
                h, bad = convert_pixel(gathered, gathered_bits, scale, offset, cost[:ndisp])
            else:
                h, bad = convert_pixel(src[y, x], bits[y, x], scale, offset, cost[:ndisp])
            flagged[y, x] = bad
            high = h if h > high else high
            for d in range(ndisp, padded):
                cost[d] = inf
        row_high[y] = high
    return row_high


@numba.njit(cache=True)
def largest_cost(row_keys):  # pragma: no cover - compiled
    """The float32 of :func:`view_costs`' largest row key and whether there was one (a finite cell). (Not inside
    ``view_costs``: numba's parfor pass fails on a reduction after its parallel loop.)"""
    largest = row_keys.max()
    box = np.empty(1, dtype=np.int32)
    return key_float(largest, box, box.view(np.float32)), largest != _NO_KEY


@numba.njit(parallel=True, cache=True, fastmath=_SCAN_MATH)
def fill_worst(costs, flagged, worst, ndisp):  # pragma: no cover - compiled
    """The +inf cells of the ``flagged`` pixels (those :func:`view_costs` found not finite) set to ``worst``,
    among the first ``ndisp`` cells (the padding stays +inf); rows in parallel."""
    height, width = flagged.shape
    inf = np.float32(np.inf)
    for y in numba.prange(height):
        for x in range(width):
            if flagged[y, x]:
                cost = costs[y, x]
                for d in range(ndisp):
                    cost[d] = worst if cost[d] == inf else cost[d]


@numba.njit(inline="always")
def edge_class(edge, tau, neither):  # pragma: no cover - compiled
    """0 below ``tau``, 1 above, ``neither`` otherwise (at ``tau``, or NaN)."""
    return np.float32(0.0) if edge < tau else (np.float32(1.0) if edge > tau else neither)


@numba.njit(parallel=True, cache=True)
def direction_setup(ref, oth, sign, run, pens, tau, ndisp, ref_codes, oth_codes, agree):  # pragma: no cover
    """What the scans of the ``run`` directions need (``sgm._Direction``'s values, in its float32 operations):
    the edge classes of the reference image ``ref_codes`` ``(4, H, W)`` (0 small, 1 big, 3 neither), of the other
    image ``oth_codes`` ``(4, H, W + P)`` (0, 1, 2; mirrored in x for ``sign < 0``, then ``ndisp`` columns of the
    outside edge's class and zeros to P), and ``agree`` ``(4, 3, H, W)``, each term's penalty where the edges
    agree: ``pens[r, j, 0]`` at small-small, ``pens[r, j, 1]`` at big-big, 0 where the reference edge is neither.
    ref, oth ``(H, W)`` float32. The edge of pixel p along direction r is ``|I(p) - I(p - r)|``, 10 where
    ``p - r`` is outside. Lines (direction, row) in parallel."""
    height, width = ref.shape
    outside = np.float32(10.0)
    outside_class = edge_class(outside, tau, np.float32(2.0))
    total = oth_codes.shape[2]
    for task in numba.prange(4 * height):
        r = task // height
        y = task % height
        if not run[r]:
            continue
        dx = 1 if r == 0 else (-1 if r == 1 else 0)
        dy = 1 if r == 2 else (-1 if r == 3 else 0)
        yp = y - dy
        for x in range(width):
            xp = x - dx
            inside = 0 <= yp < height and 0 <= xp < width
            code = edge_class(np.abs(ref[y, x] - ref[yp, xp]) if inside else outside, tau, np.float32(3.0))
            ref_codes[r, y, x] = code
            small = np.float32(1.0) if code == 0.0 else np.float32(0.0)
            big = np.float32(1.0) if code == 1.0 else np.float32(0.0)
            for j in range(3):
                agree[r, j, y, x] = small * pens[r, j, 0] + big * pens[r, j, 1]  # exact: one term is 0
            u = x if sign > 0 else width - 1 - x
            oth_codes[r, y, u] = edge_class(np.abs(oth[y, x] - oth[yp, xp]) if inside else outside, tau,
                                            np.float32(2.0))  # fmt: skip
        for u in range(width, width + ndisp):
            oth_codes[r, y, u] = outside_class
        for u in range(width + ndisp, total):
            oth_codes[r, y, u] = np.float32(0.0)


@numba.njit(parallel=True, cache=True, fastmath=_SCAN_MATH)
def sgm_rows(costs, ref_codes, oth_codes, sign, agree, mixed, three, run, acc, n_chunks):  # pragma: no cover - compiled
    """The horizontal scans (directions 0: left-to-right, 1: right-to-left, where ``run``) of every row:
    ``acc[y, x, :] = L_0 + L_1``; chunks of rows in parallel.

    costs ``(H, W, P)`` float32, the view's padded costs (:func:`view_costs`); ref_codes ``(4, H, W)``; oth_codes
    ``(4, H, W + P)``; agree ``(4, 3, H, W)`` (P2, P1 low, P1 high where the edges agree); mixed ``(4, 3)``;
    three, run ``(4,)``; acc ``(H, W, D+1)``.
    """
    height, width, ndisp = acc.shape
    inf = np.float32(np.inf)
    padded = costs.shape[2]
    for chunk in numba.prange(n_chunks):
        box = np.empty(1, dtype=np.int32)
        box_f = box.view(np.float32)
        prev = np.full(padded + 2, inf, dtype=np.float32)
        cur = np.full(padded + 2, inf, dtype=np.float32)
        for y in range(chunk * height // n_chunks, (chunk + 1) * height // n_chunks):
            first = True
            for r in range(2):
                if not run[r]:
                    continue
                forward = r == 0
                oc_row = oth_codes[r, y]
                for k in range(width):
                    x = k if forward else width - 1 - k
                    cost = costs[y, x]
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
    costs, ref_codes, oth_codes, sign, agree, mixed, three, run, acc, has_rows, n_dirs, block, disp, store_mean
):  # pragma: no cover - compiled
    """The vertical scans (directions 2: top-down, 3: bottom-up, where ``run``) of blocks of ``block``
    columns in parallel, then the mean: ``acc = (acc + (L_2 + L_3)) / n_dirs`` (``acc`` holds the
    horizontal sum where ``has_rows``), the grouping of the torch scans; ``disp[y, x]`` = its argmin
    (the first minimum); without ``store_mean`` only the argmin is written (the right view's). The
    vertical sums of a block wait in a buffer that stays in cache. ``costs``: as :func:`sgm_rows` reads them."""
    height, width, ndisp = acc.shape
    inf = np.float32(np.inf)
    n_blocks = (width + block - 1) // block
    divisor = np.float32(n_dirs)
    # x / n == x * (1 / n) exactly where 1 / n is a power of two (both the rounded x / n); else divide
    scale_by = np.float32(1.0 / n_dirs) if n_dirs in (1, 2, 4) else np.float32(0.0)
    padded = costs.shape[2]
    for blk in numba.prange(n_blocks):
        x0 = blk * block
        x1 = min(width, x0 + block)
        lanes = x1 - x0
        down = np.empty((height * lanes, padded), dtype=np.float32)  # row y * lanes + i
        prev = np.full((lanes, padded + 2), inf, dtype=np.float32)
        cur = np.full((lanes, padded + 2), inf, dtype=np.float32)
        lows = np.empty(lanes, dtype=np.float32)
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
                    cost = costs[y, x]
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
