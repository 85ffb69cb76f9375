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

from ._band import check_band

__all__ = ["max_mean_path", "solve_max_mean_path", "MaxMeanPath", "BACKENDS", "numba_available"]

BACKENDS = ("auto", "torch", "numba")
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
    """

    mask: torch.Tensor
    mean: torch.Tensor
    iterations: torch.Tensor


def _tolerance(lam: torch.Tensor) -> torch.Tensor:
    # relative stop test: sums of a few thousand float64 terms are exact to ~1e-13 relative
    return 1e-11 * lam.abs().clamp(min=1.0)


def _initial_lambda(sim: torch.Tensor) -> torch.Tensor:
    """Mean of the finite cells of each line ``(B,)`` float64 (any start works; this one is cheap)."""
    finite = torch.isfinite(sim)
    total = torch.where(finite, sim, torch.zeros((), dtype=sim.dtype, device=sim.device)).sum(dim=(1, 2))
    count = finite.sum(dim=(1, 2)).clamp(min=1)
    return total / count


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
        go_on = ok & (m > lam[active] + _tolerance(lam[active]))
        lam[active] = torch.where(go_on, m, lam[active])
        active = active[go_on]
    return MaxMeanPath(_backtrack_torch(choices, d_end, found, width), mean, iters)


# -- numba backend -------------------------------------------------------------------------------------
def numba_available() -> bool:
    """Whether the numba accelerator can be used (numba importable)."""
    return _numba_kernel() is not None


@functools.lru_cache(maxsize=1)
def _numba_kernel() -> Any:
    try:
        import numba  # optional accelerator: imported only when asked for
    except ImportError:
        return None
    import numpy as np

    @numba.njit(cache=True, nogil=True)
    def dp_line(s, lam, choice, v_prev, v_cur, l_prev, l_cur):  # pragma: no cover - compiled
        width, n_disp = s.shape
        neg = -np.inf
        for i in range(width):
            for d in range(n_disp - 1, -1, -1):  # right moves come from d + 1 of the same row
                best = neg
                blen = 0.0
                code = 0
                if d == i:  # first column (j = 0): a path may start here
                    best = 0.0
                    code = _START
                if i > 0:
                    if v_prev[d] > best:
                        best, blen, code = v_prev[d], l_prev[d], _DIAG
                    if d > 0 and v_prev[d - 1] > best:
                        best, blen, code = v_prev[d - 1], l_prev[d - 1], _DOWN
                if d + 1 < n_disp and v_cur[d + 1] > best:
                    best, blen, code = v_cur[d + 1], l_cur[d + 1], _RIGHT
                v_cur[d] = best + (s[i, d] - lam)
                l_cur[d] = blen + 1.0
                choice[i, d] = code
            for d in range(n_disp):
                v_prev[d] = v_cur[d]
                l_prev[d] = l_cur[d]
                v_cur[d] = neg
        best = neg
        d_end = 0
        for d in range(n_disp):
            if v_prev[d] > best:
                best = v_prev[d]
                d_end = d
        return best, d_end

    @numba.njit(cache=True, nogil=True)
    def trace(s, choice, d_end, mask):  # pragma: no cover - compiled
        """Walk back from (W - 1, d_end); mark ``mask`` if given; return (sum, length)."""
        i = s.shape[0] - 1
        d = d_end
        total = 0.0
        n = 0
        while True:
            total += s[i, d]
            n += 1
            if mask is not None:
                mask[i, d] = True
            code = choice[i, d]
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
    def solve(s, lam0, mask, mean, iters):  # pragma: no cover - compiled
        batch, width, n_disp = s.shape
        for b in numba.prange(batch):
            sb = s[b]
            choice = np.zeros((width, n_disp), dtype=np.int8)
            v_prev = np.full(n_disp, -np.inf)
            v_cur = np.full(n_disp, -np.inf)
            l_prev = np.zeros(n_disp)
            l_cur = np.zeros(n_disp)
            lam = lam0[b]
            mean[b] = -np.inf
            d_best = -1
            for _ in range(_MAX_ITER):
                v_prev[:] = -np.inf
                v_cur[:] = -np.inf
                val, d_end = dp_line(sb, lam, choice, v_prev, v_cur, l_prev, l_cur)
                iters[b] += 1
                if not np.isfinite(val):
                    d_best = -1
                    break
                total, n = trace(sb, choice, d_end, None)
                m = total / n
                d_best = d_end
                mean[b] = m
                if not m > lam + 1e-11 * max(abs(lam), 1.0):
                    break
                lam = m
            if d_best >= 0:
                trace(sb, choice, d_best, mask[b])

    return solve


def _solve_numba(sim: torch.Tensor) -> MaxMeanPath:
    solve = _numba_kernel()
    if solve is None:
        raise ValueError("backend 'numba' needs numba (pip install 'ssdm[fast]'); use backend='torch'")
    import numpy as np

    s = sim.detach().to(device="cpu", dtype=torch.float64).contiguous().numpy()
    lam0 = _initial_lambda(torch.from_numpy(s)).numpy()
    mask = np.zeros(s.shape, dtype=np.bool_)
    mean = np.empty(s.shape[0], dtype=np.float64)
    iters = np.zeros(s.shape[0], dtype=np.int64)
    solve(s, lam0, mask, mean, iters)
    dev = sim.device
    return MaxMeanPath(torch.from_numpy(mask).to(dev), torch.from_numpy(mean).to(dev), torch.from_numpy(iters).to(dev))


# -- public API ----------------------------------------------------------------------------------------
@torch.no_grad()
def solve_max_mean_path(similarity: torch.Tensor, backend: str = "auto") -> MaxMeanPath:
    """Maximum-mean path of every line, with its mean and the iterations it took.

    Args:
        similarity: banded ``(B, W, D+1)`` (``band[b, i, d] = S(ref_i, pos_{i-d})``), ``-inf`` at invalid cells.
        backend: ``"torch"``, ``"numba"`` (CPU; CUDA inputs are copied) or ``"auto"`` (numba when importable).

    Returns:
        :class:`MaxMeanPath` (mask ``(B, W, D+1)`` on the input's device).
    """
    check_band(similarity, "similarity")
    if backend not in BACKENDS:
        raise ValueError(f"unknown backend {backend!r}; valid: {', '.join(BACKENDS)}")
    if backend == "auto":
        backend = "numba" if numba_available() else "torch"
    if backend == "numba":
        return _solve_numba(similarity)
    return _solve_torch(similarity)


def max_mean_path(similarity: torch.Tensor, backend: str = "auto") -> torch.Tensor:
    """Bool mask ``(B, W, D+1)`` of the path of maximum mean similarity in each line (exact).

    See the module docstring for the path's moves, start and end. Runs without autograd.

    Example:
        >>> s = torch.full((1, 4, 2), 0.0); s[:, :, 0] = 1.0; s[:, 0, 1] = float("-inf")
        >>> max_mean_path(s, backend="torch")[0, :, 0].tolist()
        [True, True, True, True]
    """
    return solve_max_mean_path(similarity, backend).mask
