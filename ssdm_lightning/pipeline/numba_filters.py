"""The compiled post-processing filters of the pipeline: mismatch filling, the median and the bilateral
filter, pixels (or rows) in parallel over numba's threads.

Imports numba: only :func:`~ssdm_lightning.pipeline.kernels.numba_kernels` imports this module, once numba
is known to be importable.
"""

from __future__ import annotations

import numba
import numpy as np

__all__ = ["fill_mismatches", "median_filter", "median_at", "bilateral_filter"]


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


@numba.njit(inline="always")
def window_median(disp, y, x, radius, window):  # pragma: no cover - compiled
    """The upper median ``sorted[n // 2]`` of the ``n`` finite in-image values of the ``(2 radius + 1)^2``
    window at ``(y, x)`` (+inf where there is none); ``window`` a scratch buffer of that many values."""
    height, width = disp.shape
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
    return window[n // 2] if n > 0 else np.inf


@numba.njit(parallel=True, cache=True)
def median_filter(disp, radius, out):  # pragma: no cover - compiled
    """:func:`window_median` of every pixel (outside the image and non-finite values do not count), the
    value ``median_filter`` picks."""
    height, width = disp.shape
    size = 2 * radius + 1
    for y in numba.prange(height):
        window = np.empty(size * size, dtype=disp.dtype)
        for x in range(width):
            out[y, x] = window_median(disp, y, x, radius, window)


@numba.njit(parallel=True, cache=True)
def median_at(disp, radius, ys, xs, out):  # pragma: no cover - compiled
    """:func:`window_median` of the pixels ``(ys[i], xs[i])`` only, into ``out``."""
    size = 2 * radius + 1
    for i in numba.prange(ys.shape[0]):
        window = np.empty(size * size, dtype=disp.dtype)
        out[ys[i], xs[i]] = window_median(disp, ys[i], xs[i], radius, window)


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
