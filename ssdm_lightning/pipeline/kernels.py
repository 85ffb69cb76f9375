"""Compiled CPU kernels of the pipeline (numba, the optional ``ssdm[fast]`` extra).

The torch steps are vectorised along a scan line or over pixels, and on CPU they pay for every
elementwise pass over a volume of ``H * W * (D+1)`` cells: SGM makes about twenty per scan step. These
kernels make one pass per direction, every lane of a scan in parallel over numba's threads, and build a
view's cost volume from the similarity volume in one pass (the conversion, the right view's shift and the
fill of impossible cells together), so that the pipeline costs about what the cost volume did.

They give the same floats as the torch steps: the same float32 operations in the same order (no fast-math),
which the tests check cell for cell.
"""

from __future__ import annotations

import functools
from types import SimpleNamespace
from typing import Any

__all__ = ["numba_kernels", "numba_available", "set_kernel_threads"]

_VERTICAL_BLOCK = 32  # columns a vertical-scan task owns: (block, D+1) rows of state stay in cache


def numba_available() -> bool:
    """Whether the compiled kernels can be used (numba importable)."""
    return numba_kernels() is not None


def set_kernel_threads(threads: int) -> None:
    """Use at most ``threads`` numba threads (the pipeline follows ``torch.get_num_threads()``)."""
    kernels = numba_kernels()
    if kernels is not None:
        import numba

        numba.set_num_threads(max(1, min(int(threads), numba.config.NUMBA_NUM_THREADS)))


@functools.lru_cache(maxsize=1)
def numba_kernels() -> Any:
    """The compiled kernels as a namespace, or None without numba."""
    try:
        import numba  # optional accelerator: imported only when asked for
    except ImportError:
        return None
    import numpy as np

    # The scans assume no NaN (the costs are filled first), which lets LLVM vectorise the minimum over d;
    # no other fast-math flag: no reassociation, so the floats stay those of the torch scan.
    scan_math = {"nnan"}

    # Inside the loops over d every index is d plus a constant: an offset known only at run time makes numba
    # check it for wraparound, which stops LLVM vectorising; so the helpers take 1-D views of a pixel.

    @numba.njit(inline="always", fastmath=scan_math)
    def scan_step(cost, oc, rc, a2, alo, ahi, m2, mlo, mhi, three, low, prev, cur, acc, first,
                  tmp):  # pragma: no cover - compiled
        """One SGM step at one pixel, its costs ``cost`` ``(D+1,)`` and the other image's edge classes at
        its matches ``oc`` ``(D+1,)``, from ``prev`` (``(D+3,)``, padded with +inf at both ends) into
        ``cur``, added to (``first``: written into) ``acc``; returns the new minimum. The float operations
        are those of the torch scan, in its order. Two loops (the recursion as compare-selects, then the
        sum) each vectorise over d; one loop with both does not."""
        ndisp = cost.shape[0]
        low_agree = low + a2
        low_mixed = low + m2
        for d in range(ndisp):
            agree = oc[d] == rc
            best = low_agree if agree else low_mixed
            p = prev[d + 1]
            best = p if p < best else best
            if three:
                t = prev[d] + (alo if agree else mlo)
                best = t if t < best else best
                t = prev[d + 2] + (ahi if agree else mhi)
                best = t if t < best else best
            else:
                lo = prev[d]
                hi = prev[d + 2]
                t = (lo if lo < hi else hi) + (alo if agree else mlo)
                best = t if t < best else best
            cur[d + 1] = (best + cost[d]) - low
        return accumulate(cur, acc, first, tmp)

    @numba.njit(inline="always", fastmath=scan_math)
    def accumulate(cur, acc, first, tmp):  # pragma: no cover - compiled
        """``acc (+)= cur[1:-1]``; returns ``min(cur[1:-1])``."""
        ndisp = acc.shape[0]
        if first:
            for d in range(ndisp):
                v = cur[d + 1]
                acc[d] = v
                tmp[d] = v
        else:
            for d in range(ndisp):
                v = cur[d + 1]
                acc[d] += v
                tmp[d] = v
        return halving_min(tmp)

    @numba.njit(inline="always", fastmath=scan_math)
    def halving_min(tmp):  # pragma: no cover - compiled
        """The minimum of ``tmp`` (a power of two >= 16 long, +inf past D+1), which it overwrites: LLVM
        vectorises the halvings but not a running float minimum, and a minimum is exact in any order."""
        m = tmp.shape[0]
        while m > 16:  # the halvings write below m / 2 < D+1 only: the +inf tail stays
            h = m // 2
            for d in range(h):
                p = tmp[d]
                q = tmp[d + h]
                tmp[d] = p if p < q else q
            m = h
        low = np.float32(np.inf)
        for d in range(m):
            p = tmp[d]
            low = p if p < low else low
        return low

    @numba.njit(inline="always")
    def padded_length(ndisp):  # pragma: no cover - compiled
        """D+1 rounded up to a multiple of 16: the scans run over whole vectors, the padding +inf (no
        scalar remainder loop, which cost a third of the time at D+1 = 229)."""
        return (ndisp + 15) // 16 * 16

    @numba.njit(inline="always")
    def min_scratch(ndisp):  # pragma: no cover - compiled
        size = 16
        while size < ndisp:
            size *= 2
        return np.full(size, np.inf, dtype=np.float32)

    @numba.njit(inline="always", fastmath=scan_math)
    def scan_start(cost, prev, acc, first, tmp):  # pragma: no cover - compiled
        for d in range(cost.shape[0]):
            prev[d + 1] = cost[d]
        return accumulate(prev, acc, first, tmp)

    @numba.njit(inline="always", fastmath=scan_math)
    def read_costs(src, bits, scale, offset, worst, out):  # pragma: no cover - compiled
        """``out[d]`` = the cost ``src[d] * scale + offset`` of one pixel's cells, ``worst`` where that is not
        finite. Finiteness is read from the float32 bits (``nnan`` would fold a float test away)."""
        for d in range(out.shape[0]):
            c = src[d] * scale + offset
            finite = (bits[d] & 0x7F800000) != 0x7F800000
            out[d] = c if finite and np.abs(c) < np.inf else worst  # (the map can overflow a huge cell)

    @numba.njit(inline="always", fastmath=scan_math)
    def read_shifted_costs(src_row, bits_row, x, scale, offset, worst, out):  # pragma: no cover - compiled
        """:func:`read_costs` of the right view's pixel ``x`` from the left view's row of cells ``src_row``
        ``(W, D+1)``: cell d is ``src_row[x + d, d]``, ``worst`` where ``x + d`` leaves the image."""
        width = src_row.shape[0]
        for d in range(out.shape[0]):
            xx = x + d
            if xx < width:
                c = src_row[xx, d] * scale + offset
                finite = (bits_row[xx, d] & 0x7F800000) != 0x7F800000
                out[d] = c if finite and np.abs(c) < np.inf else worst
            else:
                out[d] = worst

    @numba.njit(parallel=True, cache=True)
    def worst_costs(src, scale, offset):  # pragma: no cover - compiled
        """The largest finite ``src * scale + offset`` of ``(H, W, D+1)`` float32 cells, and of those with
        ``x >= d`` (the cells of the right view's volume); -inf where there is none."""
        height, width, ndisp = src.shape
        row_all = np.full(height, -np.inf, dtype=np.float32)
        row_shift = np.full(height, -np.inf, dtype=np.float32)
        for y in numba.prange(height):
            m_all = np.float32(-np.inf)
            m_shift = np.float32(-np.inf)
            for x in range(width):
                for d in range(ndisp):
                    c = src[y, x, d] * scale + offset
                    if np.isfinite(c):
                        if c > m_all:
                            m_all = c
                        if x >= d and c > m_shift:
                            m_shift = c
            row_all[y] = m_all
            row_shift[y] = m_shift
        return row_all.max(), row_shift.max()

    @numba.njit(parallel=True, cache=True, fastmath=scan_math)
    def sgm_rows(src, bits, scale, offset, worst, shift, ref_codes, oth_codes, sign, agree, mixed, three, run,
                 acc, n_chunks, costs_out):  # pragma: no cover - compiled
        """The horizontal scans (directions 0: left-to-right, 1: right-to-left, where ``run``) of every row:
        ``acc[y, x, :] = L_0 + L_1``. A row's costs are converted once into a buffer that stays in cache
        for both scans, its sum is copied out once; chunks of rows in parallel.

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
            row = np.full((width, padded), inf, dtype=np.float32)
            total = np.empty((width, padded), dtype=np.float32)
            tmp = min_scratch(padded)
            prev = np.full(padded + 2, inf, dtype=np.float32)
            cur = np.full(padded + 2, inf, dtype=np.float32)
            for y in range(chunk * height // n_chunks, (chunk + 1) * height // n_chunks):
                for x in range(width):
                    if shift:
                        read_shifted_costs(src[y], bits[y], x, scale, offset, worst, row[x, :ndisp])
                    else:
                        read_costs(src[y, x], bits[y, x], scale, offset, worst, row[x, :ndisp])
                if shift:
                    costs_out[y] = row[:, :ndisp]
                first = True
                for r in range(2):
                    if not run[r]:
                        continue
                    forward = r == 0
                    x = 0 if forward else width - 1
                    low = scan_start(row[x], prev, total[x], first, tmp)
                    oc_row = oth_codes[r, y]
                    for k in range(1, width):
                        x = k if forward else width - 1 - k
                        start = x if sign > 0 else width - 1 - x
                        low = scan_step(row[x], oc_row[start : start + padded], ref_codes[r, y, x], agree[r, 0, y, x],
                                        agree[r, 1, y, x], agree[r, 2, y, x], mixed[r, 0], mixed[r, 1],
                                        mixed[r, 2], three[r], low, prev, cur, total[x], first, tmp)  # fmt: skip
                        prev, cur = cur, prev
                    first = False
                if not first:
                    acc[y] = total[:, :ndisp]

    @numba.njit(parallel=True, cache=True, fastmath=scan_math)
    def sgm_columns(src, bits, scale, offset, worst, shift, ref_codes, oth_codes, sign, agree, mixed, three, run,
                    acc, has_rows, n_dirs, block, disp, store_mean):  # pragma: no cover - compiled
        """The vertical scans (directions 2: top-down, 3: bottom-up, where ``run``) of blocks of ``block``
        columns in parallel, then the mean: ``acc = (acc + (L_2 + L_3)) / n_dirs`` (``acc`` holds the
        horizontal sum where ``has_rows``), the grouping of the torch scans; ``disp[y, x]`` = its argmin
        (the first minimum); without ``store_mean`` only the argmin is written (the right view's). The
        vertical sums of a block wait in a buffer that stays in cache."""
        height, width, ndisp = acc.shape
        inf = np.float32(np.inf)
        n_blocks = (width + block - 1) // block
        divisor = np.float32(n_dirs)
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
            tmp = min_scratch(padded)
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
                            lows[i] = scan_start(cost, prev[i], down[y * lanes + i], not scanned, tmp)
                        else:
                            start = x if sign > 0 else width - 1 - x
                            lows[i] = scan_step(cost, oc_row[start : start + padded], ref_codes[r, y, x],
                                                agree[r, 0, y, x], agree[r, 1, y, x], agree[r, 2, y, x],
                                                mixed[r, 0], mixed[r, 1], mixed[r, 2], three[r], lows[i], prev[i],
                                                cur[i], down[y * lanes + i], not scanned, tmp)  # fmt: skip
                    if k > 0:
                        prev, cur = cur, prev
                scanned = True
            # the mean and its argmin, pixel by pixel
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
                    for d in range(padded):  # the padding stays +inf
                        value = total[d] / divisor
                        total[d] = value
                        tmp[d] = value
                    if store_mean:
                        for d in range(ndisp):
                            out[d] = total[d]
                    lowest = halving_min(tmp)
                    best = padded  # the first d at the minimum: an integer minimum, which vectorises
                    for d in range(padded):
                        best = d if (total[d] == lowest and d < best) else best
                    disp[y, x0 + i] = best if best < ndisp else 0

    @numba.njit(parallel=True, cache=True)
    def fill_mismatches(disp, labels, ys, xs, dirs, mismatch, out):  # pragma: no cover - compiled
        """The median of the first non-mismatched pixels along ``dirs`` rays of each mismatched (ys, xs)."""
        height, width = disp.shape
        n_dirs = dirs.shape[0]
        for i in numba.prange(ys.shape[0]):
            y0 = ys[i]
            x0 = xs[i]
            found = np.empty(n_dirs, dtype=disp.dtype)
            n = 0
            for r in range(n_dirs):
                step = 1
                while True:
                    fx = x0 + step * dirs[r, 0]
                    fy = y0 + step * dirs[r, 1]
                    # CUDA's round() (half away from zero), MC-CNN's
                    xx = int(np.sign(fx) * np.floor(abs(fx) + 0.5))
                    yy = int(np.sign(fy) * np.floor(abs(fy) + 0.5))
                    if xx < 0 or xx >= width or yy < 0 or yy >= height:
                        break
                    if labels[yy, xx] != mismatch:
                        found[n] = disp[yy, xx]
                        n += 1
                        break
                    step += 1
            if n > 0:
                values = np.sort(found[:n])
                out[y0, x0] = values[n // 2]

    @numba.njit(parallel=True, cache=True)
    def median_filter(disp, radius, out):  # pragma: no cover - compiled
        """The upper median of the finite values of each ``(2 radius + 1)^2`` window (outside = +inf), the
        value ``median_filter`` picks: ``sorted[n // 2]`` of the ``n`` finite values."""
        height, width = disp.shape
        size = 2 * radius + 1
        for y in numba.prange(height):
            window = np.empty(size * size, dtype=disp.dtype)
            for x in range(width):
                n = 0
                for ky in range(y - radius, y + radius + 1):
                    for kx in range(x - radius, x + radius + 1):
                        if 0 <= ky < height and 0 <= kx < width and np.isfinite(disp[ky, kx]):
                            v = disp[ky, kx]
                            j = n  # insertion into the sorted prefix
                            while j > 0 and window[j - 1] > v:
                                window[j] = window[j - 1]
                                j -= 1
                            window[j] = v
                            n += 1
                out[y, x] = window[n // 2] if n > 0 else np.inf

    @numba.njit(parallel=True, cache=True)
    def bilateral_filter(disp, weights, threshold, out):  # pragma: no cover - compiled
        """MC-CNN's ``mean2d``: the ``weights``-weighted mean (``(2r+1, 2r+1)``) of the in-image neighbours
        within ``threshold`` of the centre's value. Vectorised along the row: every pixel of a row takes
        one window offset at a time (the sum runs over offsets in row-major order, in float32)."""
        height, width = disp.shape
        r = weights.shape[0] // 2
        for y in numba.prange(height):
            total = np.zeros(width, dtype=np.float32)
            norm = np.zeros(width, dtype=np.float32)
            centre = disp[y]
            for ky in range(-r, r + 1):
                yy = y + ky
                if yy < 0 or yy >= height:
                    continue
                source = disp[yy]
                for kx in range(-r, r + 1):
                    w = weights[ky + r, kx + r]
                    x_lo = max(0, -kx)
                    x_hi = min(width, width - kx)
                    # views, so that the loop indexes by i alone (a run-time offset would block vectorising)
                    neighbour = source[x_lo + kx : x_hi + kx]
                    mine = centre[x_lo:x_hi]
                    tot = total[x_lo:x_hi]
                    nrm = norm[x_lo:x_hi]
                    for i in range(x_hi - x_lo):
                        q = neighbour[i]
                        keep = np.abs(q - mine[i]) < threshold
                        tot[i] += w * q if keep else np.float32(0.0)
                        nrm[i] += w if keep else np.float32(0.0)
            for x in range(width):
                out[y, x] = total[x] / norm[x]

    return SimpleNamespace(
        sgm_rows=sgm_rows, sgm_columns=sgm_columns, worst_costs=worst_costs,
        fill_mismatches=fill_mismatches, median_filter=median_filter, bilateral_filter=bilateral_filter,
    )  # fmt: skip
