"""Exact maximum-MEAN monotone path through a banded similarity matrix (CONTRASTIVE-DP's matching step).

A path lives in dense coordinates (row i = reference pixel, column j = positive pixel, d = i - j); its
steps are right (0, +1), down (+1, 0) and diagonal (+1, +1); it starts in the first column (a cell
(i, 0), i = 0..D) and ends in the last row (a cell (W - 1, j)); it never visits a ``-inf`` cell.
We look for the path of maximum MEAN similarity (paper eq. dprog_objective), exactly.

Method (Dinkelbach's parametric search): with ``F(lam) = max_p sum_{c in p} (S_c - lam)`` (an ordinary
max-sum DP), ``F`` is decreasing and ``F(lam*) = 0`` at the best mean ``lam*``. From any ``lam``, the
max-sum path ``p`` of ``S - lam`` has mean ``>= lam`` whenever ``F(lam) >= 0``; iterating
``lam <- mean(p)`` increases strictly until ``F(lam) = 0``, where ``p`` is optimal. It converges in a
handful of iterations (superlinearly). All arithmetic is float64.

The original Lua code instead kept the "best average so far" per cell, a greedy recursion that is not
exact (and truncated the first-row sums to integers).

Two backends: ``"torch"`` (CPU and CUDA, the reference: a wavefront over anti-diagonals t = i + j,
vectorised over lines and disparities; right and down moves change t by 1, diagonal ones by 2, so one
anti-diagonal depends only on the two before it) and ``"numba"`` (CPU, one thread per line; used by
``"auto"`` when numba is importable, CUDA inputs are copied to the CPU and the mask copied back).
"""

from __future__ import annotations

import functools
from dataclasses import dataclass
from typing import Any

import torch

from ssdm_lightning.system.accelerator import (  # noqa: F401 (re-exported: dp's API before accelerator.py)
    BACKENDS,
    NEEDS_NUMBA,
    check_backend,
    follow_torch_threads,
    numba_available,
    numba_module,
    use_numba,
)

from ._band import check_band

__all__ = ["max_mean_path", "solve_max_mean_path", "MaxMeanPath", "BACKENDS", "numba_available", "path_rows"]

# move codes, in tie-breaking order (first wins): start here, diagonal, down, right
_START, _DIAG, _DOWN, _RIGHT = 0, 1, 2, 3
_MAX_ITER = 100


@dataclass
class MaxMeanPath:
    """Result of :func:`solve_max_mean_path`.

    Attributes:
        mask: bool ``(B, W, D+1)``, True on the path's cells (all False for a line without any path).
        mean: float64 ``(B,)``, the path's mean similarity (``-inf`` for a line without any path).
        iterations: int64 ``(B,)``, Dinkelbach iterations (max-sum DPs) each line needed.
        rows: ``(d_min, d_max)`` int32 ``(B, W)``, each row's run of path disparities (-1 where the path does
            not pass), when asked for (``want_rows``); see :func:`path_rows`.
    """

    mask: torch.Tensor | None
    mean: torch.Tensor
    iterations: torch.Tensor
    rows: tuple[torch.Tensor, torch.Tensor] | None = None


def _tolerance(lam: torch.Tensor) -> torch.Tensor:
    # relative stop test: sums of a few thousand float64 terms are exact to ~1e-13 relative
    return 1e-11 * lam.abs().clamp(min=1.0)


def _initial_lambda(sim: torch.Tensor) -> torch.Tensor:
    """Start ``(B,)`` float64: the mean of the row maxima over the rows ``i >= D`` (every disparity inside).

    On trained and untrained similarities alike this lies within about 0.01 of the best mean (a WTA match per
    row is what the best path mostly follows), so few max-sum DPs follow. It may lie above the optimum:
    the iteration then takes the first path's mean, which is feasible, and goes on from below (see
    :func:`_converged`). Rows without a finite cell are left out; a line without any finite row maximum
    starts at its smallest finite cell (or -inf: no path).
    """
    s = sim.to(torch.float64)
    n_disp = s.shape[2]
    top = s[:, n_disp - 1 :].amax(dim=2)  # (B, W - D)
    finite = torch.isfinite(top)
    zero = torch.zeros((), dtype=s.dtype, device=s.device)
    estimate = torch.where(finite, top, zero).sum(dim=1) / finite.sum(dim=1).clamp(min=1)
    lowest = torch.where(torch.isfinite(s), s, torch.full_like(s, float("inf"))).amin(dim=(1, 2))
    lowest = torch.where(torch.isfinite(lowest), lowest, torch.full_like(lowest, float("-inf")))
    return torch.where(finite.any(dim=1), estimate, lowest)


def _converged(mean: torch.Tensor, lam: torch.Tensor) -> torch.Tensor:
    """Dinkelbach's stop test: the path's mean equals the parameter (to float64 rounding of long sums).

    From below (``lam <= lam*``) the mean only rises until it stops; from above (a start over the
    optimum) the first path's mean falls below ``lam``, is feasible, and the iteration goes on from there.
    """
    return (mean - lam).abs() <= _tolerance(lam)


# -- torch backend -------------------------------------------------------------------------------------
def _skew_diagonals(sim: torch.Tensor) -> torch.Tensor:
    """Anti-diagonal layout ``(B, W, D+1)`` -> ``(B, 2W - 1, D+1)``: ``[b, t, d]`` is dense cell
    (i, j) = ((t + d) / 2, (t - d) / 2), ``-inf`` where that cell does not exist (wrong parity, i > W - 1
    or j < 0). Half the entries are padding; the gain is one contiguous slice per wavefront step."""
    batch, width, n_disp = sim.shape
    t = torch.arange(2 * width - 1, device=sim.device)[:, None]
    d = torch.arange(n_disp, device=sim.device)[None, :]
    i = (t + d) // 2
    exists = ((t + d) % 2 == 0) & (t >= d) & (i <= width - 1)
    out = torch.gather(sim, 1, i.clamp(max=width - 1)[None].expand(batch, -1, -1))
    return out.masked_fill(~exists, float("-inf"))


def _dp_torch(xs: torch.Tensor, lam: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
    """One max-sum DP of S - lam over the anti-diagonal layout ``xs`` ``(B, 2W - 1, D+1)``.

    Args:
        xs: skewed similarities (see :func:`_skew_diagonals`), any floating dtype.
        lam: float64 ``(B,)``.

    Returns:
        value ``(B,)`` float64 (F(lam), -inf without a path), length ``(B,)`` float64 (cells of the best
        path), end disparity ``(B,)`` (the path's last cell is (W - 1, d)), choices int8 ``(B, 2W - 1, D+1)``.
    """
    batch, n_diag, n_disp = xs.shape
    width = (n_diag + 1) // 2
    dev = xs.device
    neg = float("-inf")
    f64 = torch.float64
    # ring of three anti-diagonals (values and lengths), padded by one -inf cell on each side of d, so the
    # three predecessors of every cell are plain slices: diagonal v[t-2][d], down v[t-1][d-1], right v[t-1][d+1]
    vals = torch.full((3, batch, n_disp + 2), neg, dtype=f64, device=dev)
    lens = torch.zeros((3, batch, n_disp + 2), dtype=f64, device=dev)
    end_v = torch.full((batch, n_disp), neg, dtype=f64, device=dev)
    end_l = torch.zeros((batch, n_disp), dtype=f64, device=dev)
    choices = torch.empty((batch, n_diag, n_disp), dtype=torch.int8, device=dev)
    neg_lam = (-lam)[:, None]
    for t in range(n_diag):
        v2, v1, v0 = vals[(t - 2) % 3], vals[(t - 1) % 3], vals[t % 3]
        l2, l1, l0 = lens[(t - 2) % 3], lens[(t - 1) % 3], lens[t % 3]
        diag, down, right = v2[:, 1:-1], v1[:, :-2], v1[:, 2:]
        # elementwise maxima of slices (no stacking copies); ties prefer diagonal, then down, then right
        use_down = down >= right
        side = torch.maximum(down, right)
        use_diag = diag >= side
        best = torch.maximum(diag, side)
        side_len = torch.where(use_down, l1[:, :-2], l1[:, 2:])
        length = torch.where(use_diag, l2[:, 1:-1], side_len)
        arg = torch.where(use_diag, _DIAG, torch.where(use_down, _DOWN, _RIGHT)).to(torch.int8)
        if t < n_disp:  # the first-column cell (t, 0) has d = t: a path may start there (ties prefer it)
            fresh = best[:, t] <= 0.0
            best[:, t] = torch.where(fresh, 0.0, best[:, t])
            length[:, t] = torch.where(fresh, 0.0, length[:, t])
            arg[:, t] = torch.where(fresh, _START, arg[:, t])
        value = v0[:, 1:-1]
        torch.add(best, xs[:, t], out=value)
        value.add_(neg_lam)
        torch.add(length, 1.0, out=l0[:, 1:-1])
        choices[:, t] = arg
        d_end = 2 * (width - 1) - t  # the last-row cell on this anti-diagonal
        if 0 <= d_end < n_disp:
            end_v[:, d_end] = value[:, d_end]
            end_l[:, d_end] = l0[:, 1 + d_end]
    val, d_best = end_v.max(dim=1)
    return val, end_l.gather(1, d_best[:, None]).squeeze(1), d_best, choices


def _backtrack_torch(choices: torch.Tensor, d_end: torch.Tensor, found: torch.Tensor, width: int) -> torch.Tensor:
    """Follow the stored moves back from (W - 1, d_end): bool mask ``(B, W, D+1)``."""
    batch, n_diag, n_disp = choices.shape
    dev = choices.device
    cur_d = d_end.clone()
    cur_t = 2 * (width - 1) - d_end
    alive = found.clone()
    on_path = torch.full((batch, n_diag), -1, dtype=torch.long, device=dev)
    for t in range(n_diag - 1, -1, -1):  # a path visits each anti-diagonal at most once
        here = alive & (cur_t == t)
        on_path[:, t] = torch.where(here, cur_d, on_path[:, t])
        move = choices[:, t].gather(1, cur_d.clamp(0, n_disp - 1)[:, None]).squeeze(1).long()
        step_t = torch.where(move == _DIAG, 2, 1)
        step_d = torch.where(move == _DOWN, -1, torch.where(move == _RIGHT, 1, 0))
        cur_t = torch.where(here, cur_t - step_t, cur_t)
        cur_d = torch.where(here, cur_d + step_d, cur_d)
        alive = alive & ~(here & (move == _START))
    mask = torch.zeros((batch, width, n_disp), dtype=torch.bool, device=dev)
    b, t = torch.nonzero(on_path >= 0, as_tuple=True)
    d = on_path[b, t]
    mask[b, (t + d) // 2, d] = True
    return mask


def _solve_torch(sim: torch.Tensor) -> MaxMeanPath:
    batch, width, n_disp = sim.shape
    s = sim.detach()
    xs = _skew_diagonals(s)
    lam = _initial_lambda(s.to(torch.float64))
    mean = torch.full((batch,), float("-inf"), dtype=torch.float64, device=s.device)
    iters = torch.zeros(batch, dtype=torch.long, device=s.device)
    d_end = torch.zeros(batch, dtype=torch.long, device=s.device)
    found = torch.zeros(batch, dtype=torch.bool, device=s.device)
    choices = torch.zeros((batch, 2 * width - 1, n_disp), dtype=torch.int8, device=s.device)
    active = torch.arange(batch, device=s.device)
    for _ in range(_MAX_ITER):
        if active.numel() == 0:
            break
        val, length, d_a, ch = _dp_torch(xs[active], lam[active])
        ok = torch.isfinite(val)
        m = torch.where(ok, val / length.clamp(min=1.0) + lam[active], torch.full_like(val, float("-inf")))
        iters[active] += 1
        choices[active] = ch
        d_end[active] = d_a
        found[active] = ok
        mean[active] = m
        go_on = ok & ~_converged(m, lam[active])
        lam[active] = torch.where(go_on, m, lam[active])
        active = active[go_on]
    return MaxMeanPath(_backtrack_torch(choices, d_end, found, width), mean, iters)


# -- numba backend -------------------------------------------------------------------------------------
@functools.lru_cache(maxsize=1)
def _numba_kernel() -> Any:
    numba = numba_module()  # optional accelerator: imported only when asked for
    if numba is None:
        return None
    import numpy as np

    @numba.njit(cache=True, nogil=True)
    def skew(s, xs):  # pragma: no cover - compiled
        """Lay a line ``(W, D+1)`` out by anti-diagonals, and return its start (as :func:`_initial_lambda`).

        ``xs[t, 1 + d // 2] = s[(t + d) / 2, d]`` for the cells of anti-diagonal ``t = i + j = 2 i - d``
        (all of one parity of d), ``-inf`` elsewhere (columns 0 and ``K + 1`` are padding, so the DP reads
        its neighbours without a bounds test). Rows are read in order; the writes stay in cache.
        """
        width, n_disp = s.shape
        xs[:] = -np.inf
        total = 0.0
        rows = 0
        lowest = np.inf
        for i in range(width):
            top = -np.inf
            for d in range(min(i, n_disp - 1) + 1):
                v = s[i, d]
                xs[2 * i - d, 1 + d // 2] = v
                if v > top:
                    top = v
                if v < lowest and v > -np.inf:
                    lowest = v
            if i >= n_disp - 1 and top > -np.inf and top < np.inf:
                total += top
                rows += 1
        if rows > 0:
            return total / rows
        return lowest if lowest < np.inf else -np.inf

    @numba.njit(cache=True, nogil=True)
    def dp_wave(xs, width, n_disp, lam, choice, ring):  # pragma: no cover - compiled
        """One max-sum DP of ``s - lam`` over the skewed line ``xs``; returns (F(lam), end disparity).

        Anti-diagonal by anti-diagonal: every cell of one depends only on the two before it (diagonal
        move: t - 2, same d; down: t - 1, d - 1; right: t - 1, d + 1), so the loop over a diagonal's cells
        has no chain and runs at a few cycles per cell. ``ring`` ``(3, K + 2)`` holds the last three
        diagonals' values. Ties prefer start, diagonal, down, right, as the torch backend; the end is the
        last-row cell of the largest value, the smallest d on ties.
        """
        n_diag = xs.shape[0]
        neg = -np.inf
        ring[:, :] = neg
        end_best = neg
        end_d = 0
        for t in range(n_diag):
            p = t & 1
            cur = ring[t % 3]
            prev1 = ring[(t - 1) % 3]
            prev2 = ring[(t - 2) % 3]
            xt = xs[t]
            ch = choice[t]
            # cells d = 2k + p with d <= t (j >= 0), d <= D and i = (t + d) / 2 <= W - 1
            d_top = min(t, n_disp - 1, 2 * width - 2 - t)
            k_top = (d_top - p) // 2 if d_top >= p else -1
            for k in range(k_top + 1):
                dg = prev2[k + 1]  # (i - 1, j - 1): same d
                dn = prev1[k + p]  # (i - 1, j): d - 1, the other parity
                rt = prev1[k + p + 1]  # (i, j - 1): d + 1
                code = np.int8(_DOWN) if dn > dg else np.int8(_DIAG)
                best = dn if dn > dg else dg
                code = np.int8(_RIGHT) if rt > best else code
                best = rt if rt > best else best
                cur[k + 1] = best + (np.float64(xt[k + 1]) - lam)
                ch[k + 1] = code
            if t <= n_disp - 1:  # the first-column cell (t, 0), d = t: a path may start here (ties prefer it)
                k = (t - p) // 2
                dg, dn, rt = prev2[k + 1], prev1[k + p], prev1[k + p + 1]
                best = max(dg, dn, rt)
                if not best > 0.0:
                    cur[k + 1] = 0.0 + (np.float64(xt[k + 1]) - lam)
                    ch[k + 1] = _START
            for k in range(k_top + 1, xs.shape[1] - 1):
                cur[k + 1] = neg  # beyond the diagonal's last cell: read as -inf by the next two
            d_end = 2 * width - 2 - t  # the last-row cell of this diagonal
            if 0 <= d_end <= n_disp - 1:
                value = cur[1 + d_end // 2]
                if value >= end_best and value > neg:
                    end_best = value
                    end_d = d_end
        return end_best, end_d

    @numba.njit(cache=True, nogil=True)
    def trace(s, choice, d_end, mask, d_min, d_max):  # pragma: no cover - compiled
        """Walk back from (W - 1, d_end); mark ``mask`` and the rows' disparity runs where they are not
        empty; return (sum, length)."""
        i = s.shape[0] - 1
        d = d_end
        total = 0.0
        n = 0
        while True:
            total += np.float64(s[i, d])
            n += 1
            if mask.shape[0] > 0:
                mask[i, d] = True
            if d_min.shape[0] > 0:
                if d < d_min[i] or d_min[i] < 0:
                    d_min[i] = d
                if d > d_max[i]:
                    d_max[i] = d
            code = choice[2 * i - d, 1 + d // 2]
            if code == _START:
                break
            if code == _DIAG:
                i -= 1
            elif code == _DOWN:
                i -= 1
                d -= 1
            else:
                d += 1
        return total, n

    @numba.njit(parallel=True, cache=True)
    def solve(s, mask, d_min, d_max, mean, iters):  # pragma: no cover - compiled
        batch, width, n_disp = s.shape
        cols = n_disp // 2 + 3  # the diagonals' cells (D // 2 + 1 at most) and a padding column each side
        for b in numba.prange(batch):
            sb = s[b]
            xs = np.empty((2 * width - 1, cols), dtype=sb.dtype)  # the band's own precision
            choice = np.zeros((2 * width - 1, cols), dtype=np.int8)
            ring = np.empty((3, cols))
            lam = skew(sb, xs)
            mean[b] = -np.inf
            d_best = -1
            for _ in range(_MAX_ITER):
                value, d_end = dp_wave(xs, width, n_disp, lam, choice, ring)
                iters[b] += 1
                if not np.isfinite(value):
                    d_best = -1
                    break  # no path: the mask stays empty, the mean -inf
                total, n = trace(sb, choice, d_end, mask[b, :0], d_min[b, :0], d_max[b, :0])
                m = total / n
                d_best = d_end
                mean[b] = m
                if abs(m - lam) <= 1e-11 * max(abs(lam), 1.0):
                    break
                lam = m
            if d_best >= 0:
                trace(sb, choice, d_best, mask[b], d_min[b], d_max[b])

    return solve


def _solve_numba(sim: torch.Tensor, want_mask: bool = True, want_rows: bool = False) -> MaxMeanPath:
    solve = _numba_kernel()
    if solve is None:
        raise ValueError(NEEDS_NUMBA)
    follow_torch_threads()
    import numpy as np

    # float32 bands are read as they are (each value widened to float64 in the kernel, exactly): no copy
    dtype = torch.float32 if sim.dtype in (torch.float32, torch.float16, torch.bfloat16) else torch.float64
    s = sim.detach().to(device="cpu", dtype=dtype).contiguous().numpy()
    batch, width, n_disp = s.shape
    # arrays the caller does not want are (B, 0, ...): the kernel writes nothing into them
    mask = np.zeros(s.shape if want_mask else (batch, 0, n_disp), dtype=np.bool_)
    d_min = np.full((batch, width if want_rows else 0), -1, dtype=np.int32)
    d_max = np.full((batch, width if want_rows else 0), -1, dtype=np.int32)
    mean = np.empty(batch, dtype=np.float64)
    iters = np.zeros(batch, dtype=np.int64)
    solve(s, mask, d_min, d_max, mean, iters)
    dev = sim.device
    rows = (torch.from_numpy(d_min).to(dev), torch.from_numpy(d_max).to(dev)) if want_rows else None
    return MaxMeanPath(
        torch.from_numpy(mask).to(dev) if want_mask else None,
        torch.from_numpy(mean).to(dev),
        torch.from_numpy(iters).to(dev),
        rows,
    )


def path_rows(mask: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """The disparity run of every row of a path: bool ``(B, W, D+1)`` -> ``d_min``, ``d_max`` int32 ``(B, W)``
    (-1 for rows the path does not visit). A monotone path's cells in one row are consecutive."""
    n_disp = mask.shape[2]
    any_cell = mask.any(dim=2)
    d = torch.arange(n_disp, device=mask.device, dtype=torch.int32)
    first = torch.where(mask, d, torch.full_like(d, n_disp)).amin(dim=2)
    last = torch.where(mask, d, torch.full_like(d, -1)).amax(dim=2)
    minus = torch.full_like(first, -1)
    return torch.where(any_cell, first, minus).int(), torch.where(any_cell, last, minus).int()


# -- public API ----------------------------------------------------------------------------------------
@torch.no_grad()
def solve_max_mean_path(
    similarity: torch.Tensor, backend: str = "auto", want_mask: bool = True, want_rows: bool = False
) -> MaxMeanPath:
    """Maximum-mean path of every line, with its mean and the iterations it took.

    Args:
        similarity: banded ``(B, W, D+1)`` (``band[b, i, d] = S(ref_i, pos_{i-d})``), ``-inf`` at invalid cells.
        backend: ``"torch"``, ``"numba"`` (CPU; CUDA inputs are copied) or ``"auto"`` (numba when importable).
        want_mask: build the ``(B, W, D+1)`` mask (the training step needs only the rows).
        want_rows: also return each row's disparity run.

    Returns:
        :class:`MaxMeanPath` (mask ``(B, W, D+1)`` on the input's device).
    """
    check_band(similarity, "similarity")
    check_backend(backend)
    if use_numba(similarity.device, backend, auto_on_cuda=True):
        return _solve_numba(similarity, want_mask, want_rows)
    result = _solve_torch(similarity)
    if want_rows:
        result.rows = path_rows(result.mask)
    if not want_mask:
        result.mask = None
    return result


def max_mean_path(similarity: torch.Tensor, backend: str = "auto") -> torch.Tensor:
    """Bool mask ``(B, W, D+1)`` of the path of maximum mean similarity in each line (exact).

    See the module docstring for the path's moves, start and end. Runs without autograd.

    Example:
        >>> s = torch.full((1, 4, 2), 0.0); s[:, :, 0] = 1.0; s[:, 0, 1] = float("-inf")
        >>> max_mean_path(s, backend="torch")[0, :, 0].tolist()
        [True, True, True, True]
    """
    return solve_max_mean_path(similarity, backend).mask
