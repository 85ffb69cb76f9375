"""Semi-global matching, MC-CNN's variant (``sgm2`` in its ``adcensus.cu``), vectorised along the scan line.

Four directions (left-to-right, right-to-left, top-down, bottom-up). Along direction ``r``, with ``p' = p - r``::

    L(p, d) = C(p, d) + min(L(p', d), L(p', d-1) + P1a, L(p', d+1) + P1b, min_k L(p', k) + P2) - min_k L(p', k)

``L = C`` on the first pixel of a scan. P1 = pi1, P2 = pi2 where both the reference edge
``D1 = |I_ref(p) - I_ref(p')|`` and the other image's edge ``D2 = |I_oth(p + s d) - I_oth(p' + s d)|`` are
below ``tau_so``; both divided by ``q1 * q2`` where both are above it; by ``q1`` otherwise (D2 = 10 where the
match leaves the image). MC-CNN's vertical variant divides P1 by ``alpha1`` on one side only: for the
top-down scan on the ``d-1`` term, for the bottom-up scan on the ``d+1`` term (kept as it is). The result
is the mean of the four directions. The loop runs over the scan length, every pixel of a line at once.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import torch

from ssdm_lightning.system.accelerator import BACKENDS, check_backend, use_numba

from .kernels import ready_kernels
from .volume import SIMILARITY_KINDS, check_image, check_volume, cost_from_similarity, right_volume_from_left

__all__ = ["sgm", "use_numba", "disparity_innermost", "DIRECTIONS", "BACKENDS"]

# (dx, dy): right, left, down, up (MC-CNN's sgm_direction 0..3)
DIRECTIONS = ((1, 0), (-1, 0), (0, 1), (0, -1))
_OUTSIDE_EDGE = 10.0


def _edges(image: torch.Tensor, dx: int, dy: int) -> torch.Tensor:
    """``|I(p) - I(p - r)|``: ``(B, H, W)``, ``_OUTSIDE_EDGE`` where ``p - r`` is outside the image."""
    out = torch.full_like(image, _OUTSIDE_EDGE)
    h, w = image.shape[-2:]
    ys, yp = (slice(dy, h), slice(0, h - dy)) if dy >= 0 else (slice(0, h + dy), slice(-dy, h))
    xs, xp = (slice(dx, w), slice(0, w - dx)) if dx >= 0 else (slice(0, w + dx), slice(-dx, w))
    out[:, ys, xs] = (image[:, ys, xs] - image[:, yp, xp]).abs()
    return out


def _edge_codes(
    ref_edges: torch.Tensor, oth_edges: torch.Tensor, tau_so: float, ndisp: int, signs: list[int]
) -> tuple[torch.Tensor, torch.Tensor]:
    """Edge classes as float codes, so that one scan step finds where the reference edge and the other
    image's edge at the match agree (both small or both big) with one ``eq`` through views (a per-cell
    ``where`` or a bool -> float cast is several times slower on CPU).

    Returns ``ref_code`` ``(B, H, W)`` (0 below ``tau_so``, 1 above, 3 otherwise: never agrees) and
    ``oth_code`` ``(B, H, W + D+1)`` (0, 1, 2 otherwise) at ``u``, mirrored in ``u`` for ``s = -1`` (column
    ``W-1-u``) and padded after the image with the class of the outside edge (10), so that the matches
    ``u = x + s d``, ``d = 0..D``, of column ``x`` are the forward window starting at ``x`` (``s = +1``) or
    ``W-1-x`` (``s = -1``).
    """

    def code(edges: torch.Tensor, neither: float) -> torch.Tensor:
        out = torch.full_like(edges, neither)
        return out.masked_fill_(edges < tau_so, 0.0).masked_fill_(edges > tau_so, 1.0)

    outside = torch.full_like(oth_edges[..., :1], _OUTSIDE_EDGE).expand(*oth_edges.shape[:-1], ndisp)
    mirrored = torch.stack([e if s > 0 else e.flip(-1) for e, s in zip(oth_edges, signs)])
    return code(ref_edges, 3.0), code(torch.cat([mirrored, outside], dim=-1), 2.0)


def _penalties(pi1, pi2, q1, q2, alpha1, dy, dtype=torch.float32, device=None) -> list[torch.Tensor]:
    """The penalties of a scan direction, the exact float products MC-CNN's per-cell code forms: per term (P2,
    P1 on the d-1 side, P1 on the d+1 side, the last only where the two P1 differ) a ``(3,)`` tensor of the value
    where the edges agree small-small (pen * 1), big-big (pen / (q1 q2)), and where they are mixed (pen / q1)."""
    if dy == 0:
        lo_scale, hi_scale = pi1, pi1
    else:  # MC-CNN: P1 / alpha1 on the d-1 term going down, on the d+1 term going up
        lo_scale, hi_scale = (pi1 / alpha1, pi1) if dy > 0 else (pi1, pi1 / alpha1)
    inv = torch.tensor([1.0, 1.0 / (q1 * q2), 1.0 / q1], dtype=dtype, device=device)  # small, big, mixed
    return [pi2 * inv, lo_scale * inv, hi_scale * inv] if lo_scale != hi_scale else [pi2 * inv, lo_scale * inv]


class _Direction:
    """What one scan direction needs: edge classes and the penalties (see :func:`_edge_codes`)."""

    def __init__(self, ref, oth, dx, dy, pi1, pi2, q1, q2, alpha1, tau_so, ndisp, signs):
        self.horizontal = dy == 0
        dtype = ref.dtype
        pens = _penalties(pi1, pi2, q1, q2, alpha1, dy, dtype, ref.device)
        self.three = len(pens) == 3
        self.ref_code, self.oth_code = _edge_codes(_edges(ref, dx, dy), _edges(oth, dx, dy), tau_so, ndisp, signs)
        small, big = (self.ref_code == 0).to(dtype), (self.ref_code == 1).to(dtype)
        self.agree_pen = [small * p[0] + big * p[1] for p in pens]  # (B, H, W), exact: one term is 0
        self.mixed_pen = [p[2] for p in pens]  # 0-dim
        self.forward = (dx + dy) > 0


def _check_sgm_args(cost, ref_image, other_image, sign, directions, backend) -> list[int]:
    check_volume(cost, "cost")
    check_image(ref_image, cost, "ref_image")
    check_image(other_image, cost, "other_image")
    batch = cost.shape[0]
    signs = [sign] * batch if isinstance(sign, int) else list(sign)
    if len(signs) != batch or any(s not in (-1, 1) for s in signs):
        raise ValueError(f"sign must be -1 (left view) or +1 (right view), one or one per batch item; got {sign}")
    unknown = [r for r in directions if tuple(r) not in DIRECTIONS]
    if unknown or not directions:
        raise ValueError(f"directions must be a non-empty subset of {DIRECTIONS}, got {list(directions)}")
    check_backend(backend, "SGM backend")
    return signs


def sgm(
    cost: torch.Tensor,
    ref_image: torch.Tensor,
    other_image: torch.Tensor,
    pi1: float,
    pi2: float,
    q1: float = 1.0,
    q2: float = 1.0,
    alpha1: float = 1.0,
    tau_so: float = float("inf"),
    sign: int | Sequence[int] = -1,
    directions: Sequence[tuple[int, int]] = DIRECTIONS,
    backend: str = "auto",
) -> torch.Tensor:
    """Semi-global matching of a cost volume (MC-CNN units: see :mod:`ssdm_lightning.pipeline.volume`).

    Args:
        cost: ``(B, D+1, H, W)`` finite costs, lower = better.
        ref_image, other_image: ``(B, 1, H, W)`` gray, MC-CNN-normalised (``tau_so`` is in those units).
        pi1, pi2: penalties for a disparity change of 1 and of more than 1.
        q1, q2: divisors at intensity edges (see the module docstring).
        alpha1: divides P1 on one side of the vertical scans.
        tau_so: edge threshold.
        sign: the match of reference pixel ``x`` at ``d`` is ``x + sign * d`` (-1 left view, +1 right view);
            a sequence gives one per batch item.
        directions: ``(dx, dy)`` scans to run, a subset of :data:`DIRECTIONS` (all four by default).
        backend: ``"torch"`` (CPU and CUDA), ``"numba"`` (compiled CPU kernels, ``ssdm[fast]``; the same
            floats) or ``"auto"`` (numba for CPU volumes when it is importable).

    Returns:
        ``(B, D+1, H, W)``: the mean over ``directions`` of the aggregated costs, stored disparity-innermost
        (a contiguous ``(B, H, W, D+1)`` tensor, permuted), the layout of the zoo's ``cost_volume``.
    """
    signs = _check_sgm_args(cost, ref_image, other_image, sign, directions, backend)
    if use_numba(cost.device, backend) and (backend == "numba" or cost.dtype == torch.float32):
        sources = [
            (_numpy_cells(cost[b].permute(1, 2, 0)), 1.0, 0.0, float("inf"), False) for b in range(cost.shape[0])
        ]
        out, _ = _sgm_numba(sources, ref_image, other_image, (pi1, pi2, q1, q2, alpha1, tau_so), signs, directions)
        return out.to(cost.device)
    return _sgm_torch(cost, ref_image, other_image, (pi1, pi2, q1, q2, alpha1, tau_so), signs, directions)


def aggregate_similarity(
    similarity: torch.Tensor,
    ref_image: torch.Tensor,
    other_image: torch.Tensor,
    params: tuple[float, float, float, float, float, float],
    kind: str,
    sign: int,
    shift: bool,
    backend: str = "auto",
    out: torch.Tensor | None = None,
    with_costs: bool = True,
    costs_buffer: torch.Tensor | None = None,
) -> tuple[torch.Tensor | None, torch.Tensor]:
    """SGM of one view's cost and its WTA disparity, as :func:`run_pipeline` needs them.

    Args:
        similarity: ``(B, D+1, H, W)``: the view's own similarities, or the left view's with ``shift``
            (the right view is then ``right_volume_from_left(similarity)``).
        params: ``(pi1, pi2, q1, q2, alpha1, tau_so)``.
        sign: -1 for the left view, +1 for the right view.
        out: a ``(B, H, W, D+1)`` float32 CPU buffer the compiled backend works in (one buffer for both
            views: the first touch of fresh memory is not free).
        with_costs: False: the disparity alone (the costs come back as None).
        costs_buffer: a float32 CPU ``(H, W, P)`` tensor (P: :func:`padded_disparities`) the compiled backend
            converts the view's costs into.

    Returns:
        ``(B, D+1, H, W)`` aggregated costs (or None) and ``(B, H, W)`` int64 argmin over d (the first
        minimum), on the input's device.
    """
    if kind not in SIMILARITY_KINDS:
        raise ValueError(f"unknown similarity kind {kind!r}; valid: {', '.join(sorted(SIMILARITY_KINDS))}")
    signs = [sign] * similarity.shape[0]
    if not use_numba(similarity.device, backend):
        volume = right_volume_from_left(similarity) if shift else similarity
        cost = _sgm_torch(cost_from_similarity(volume, kind), ref_image, other_image, params, signs, DIRECTIONS)
        return (cost if with_costs else None), cost.argmin(dim=1)
    offset, scale = SIMILARITY_KINDS[kind]
    # impossible cells take the view's largest finite cost (MC-CNN's fill), found as its costs are converted
    sources = [(_numpy_cells(similarity[b].permute(1, 2, 0)), scale, offset, None, shift) for b in range(len(signs))]
    cost, disp = _sgm_numba(sources, ref_image, other_image, params, signs, DIRECTIONS, out, with_costs, costs_buffer)
    return (cost.to(similarity.device) if cost is not None else None), disp.to(similarity.device)


def disparity_innermost(volume: torch.Tensor) -> torch.Tensor:
    """``volume`` ``(B, D+1, H, W)`` as the compiled kernels read it without a copy: float32 on the CPU, stored
    as a contiguous ``(B, H, W, D+1)`` (the layout of the zoo's ``cost_volume``). The input itself where it
    already is; else one copy, so that a volume of another layout (a user's own, read from a file) is copied
    once for both views instead of once for each."""
    if in_kernel_layout(volume):
        return volume
    cells = volume.detach().permute(0, 2, 3, 1)
    return torch.empty(cells.shape, dtype=torch.float32).copy_(cells).permute(0, 3, 1, 2)


def in_kernel_layout(volume: torch.Tensor) -> bool:
    """Whether the compiled kernels read ``volume`` ``(B, D+1, H, W)`` without a copy: float32 on the CPU,
    stored as a contiguous ``(B, H, W, D+1)``."""
    return volume.dtype == torch.float32 and volume.device.type == "cpu" and volume.permute(0, 2, 3, 1).is_contiguous()


def _numpy_cells(volume: torch.Tensor) -> np.ndarray:
    """``(H, W, D+1)`` cells as a C-contiguous float32 numpy array on the CPU (a view where the layout allows)."""
    return np.ascontiguousarray(volume.detach().cpu().float().numpy())


COLUMN_BLOCK = 16  # columns per vertical-scan task; its vertical sums, (H, block, D+1), wait in a local buffer


def padded_disparities(ndisp: int) -> int:
    """``ndisp`` (D+1) rounded up to a multiple of 16: the compiled scans' padded disparity range (their costs
    are ``(H, W, P)``, +inf beyond D): they run over whole vectors, with no scalar remainder loop (which cost a
    third of the time at D+1 = 229)."""
    return (ndisp + 15) // 16 * 16


def _compiled_penalties(params, directions) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """:func:`_penalties` of each direction as the compiled scans take them: ``pens`` ``(4, 3, 2)`` (term j's
    small-small and big-big values; j = P2, P1 low, P1 high, the last = P1 low where the two are equal), ``mixed``
    ``(4, 3)``, and ``three``, ``run`` ``(4,)`` bool."""
    pi1, pi2, q1, q2, alpha1, _ = params
    pens = np.zeros((4, 3, 2), dtype=np.float32)
    mixed = np.zeros((4, 3), dtype=np.float32)
    three = np.zeros(4, dtype=np.bool_)
    run = np.zeros(4, dtype=np.bool_)
    for dx, dy in directions:
        r = DIRECTIONS.index((dx, dy))
        terms = [t.numpy() for t in _penalties(pi1, pi2, q1, q2, alpha1, dy)]
        run[r], three[r] = True, len(terms) == 3
        for j, k in enumerate((0, 1, 2 if three[r] else 1)):
            pens[r, j], mixed[r, j] = terms[k][:2], terms[k][2]
    return pens, mixed, three, run


def _sgm_numba(
    sources, ref_image, other_image, params, signs, directions, out=None, store_mean=True, costs_buffer=None
) -> tuple[torch.Tensor | None, torch.Tensor]:
    """The compiled scans. ``sources``: per batch item ``(cells, scale, offset, worst, shift)``: C-contiguous
    float32 ``(H, W, D+1)`` cells whose costs are ``cells * scale + offset``, ``worst`` where not finite (None:
    the view's largest finite cost, 0.0 if none; with ``shift``, the left view's cells read as the right
    view's). ``out``: an optional buffer; without ``store_mean`` only the argmin is computed (the costs come
    back as None); ``costs_buffer``: an optional float32 ``(H, W, P)`` tensor for the view's converted costs.

    Returns the mean aggregated costs ``(B, D+1, H, W)`` (disparity-innermost) and their argmin
    ``(B, H, W)`` int64, on the CPU."""
    kernels = ready_kernels()
    threads = torch.get_num_threads()
    batch, _, height, width = ref_image.shape
    ndisp = sources[0][0].shape[-1]
    padded = padded_disparities(ndisp)
    ref = ref_image[:, 0].detach().float().cpu()
    oth = other_image[:, 0].detach().float().cpu()
    pens, mixed, three, run = _compiled_penalties(params, directions)
    tau_so = np.float32(params[5])
    ref_codes = np.empty((4, height, width), dtype=np.float32)  # the runs' directions are written, read
    oth_codes = np.empty((4, height, width + padded), dtype=np.float32)  # (the scans' windows read this far)
    agree = np.empty((4, 3, height, width), dtype=np.float32)
    shape = (batch, height, width, ndisp)
    acc = out if out is not None and tuple(out.shape) == shape and out.dtype == torch.float32 else torch.empty(shape)
    disp = torch.empty(batch, height, width, dtype=torch.int32)
    fits = costs_buffer is not None and tuple(costs_buffer.shape) == (height, width, padded)
    costs = costs_buffer.numpy() if fits else np.empty((height, width, padded), dtype=np.float32)
    flagged = np.empty((height, width), dtype=np.bool_)
    has_rows = bool(run[0] or run[1])
    for b, (cells, scale, offset, worst, shift) in enumerate(sources):
        kernels.direction_setup(ref[b].numpy(), oth[b].numpy(), signs[b], run, pens, tau_so, ndisp, ref_codes,
                                oth_codes, agree)  # fmt: skip
        keys = kernels.view_costs(cells, cells.view(np.uint32), np.float32(scale), np.float32(offset), shift, costs,
                                  flagged)  # fmt: skip
        largest, found = kernels.largest_cost(keys)
        fill = (largest if found else np.float32(0.0)) if worst is None else np.float32(worst)
        if fill != np.inf:  # (+inf: what the conversion left there)
            kernels.fill_worst(costs, flagged, fill, ndisp)
        args = (costs, ref_codes, oth_codes, signs[b], agree, mixed, three, run, acc[b].numpy())
        if has_rows:
            kernels.sgm_rows(*args, min(height, 4 * threads))
        kernels.sgm_columns(*args, has_rows, len(directions), COLUMN_BLOCK, disp[b].numpy(), store_mean)
    return (acc.permute(0, 3, 1, 2) if store_mean else None), disp.long()


def _sgm_torch(cost, ref_image, other_image, params, signs, directions) -> torch.Tensor:
    """The scans in torch: every lane of a scan line at once, one step per position along it."""
    pi1, pi2, q1, q2, alpha1, tau_so = params
    batch, ndisp, height, width = cost.shape
    device, dtype = cost.device, cost.dtype
    # Disparity-innermost (B, H, W, D+1): the zoo's volumes already are (a free view then). A horizontal step
    # reads H runs of D+1 contiguous costs, a vertical step one contiguous (W, D+1) block; no transposed copy.
    vol = cost.permute(0, 2, 3, 1)
    if vol.stride(-1) != 1:
        vol = vol.contiguous()
    ref = ref_image[:, 0].to(dtype)
    oth = other_image[:, 0].to(dtype)
    accum: dict[bool, torch.Tensor] = {}  # one sum per axis: (horizontal + vertical) / n, MC-CNN's order
    for dx, dy in directions:
        setup = _Direction(ref, oth, dx, dy, pi1, pi2, q1, q2, alpha1, tau_so, ndisp, signs)
        horizontal = setup.horizontal
        ref_code, oth_code, agree_pen, mixed_pen = setup.ref_code, setup.oth_code, setup.agree_pen, setup.mixed_pen
        pens = agree_pen  # only its length is used below
        if horizontal:  # step t over x: lanes are rows; (B, W, ...) views put the scanned axis first
            vol_s = vol.transpose(1, 2)
            ref_code = ref_code.transpose(1, 2)
            agree_pen = [a.transpose(1, 2) for a in agree_pen]
        else:
            vol_s = vol
        length, lanes = vol_s.shape[1], vol_s.shape[2]
        first_pass = horizontal not in accum
        if first_pass:
            accum[horizontal] = torch.empty_like(vol)
        acc_s = accum[horizontal].transpose(1, 2) if horizontal else accum[horizontal]
        order = range(length) if setup.forward else range(length - 1, -1, -1)
        # prev lives in a buffer padded with +inf at d = -1 and d = D+1, so both neighbours are views;
        # two buffers alternate (a step writes its costs straight into the other one).
        bufs = [torch.full((batch, lanes, ndisp + 2), float("inf"), dtype=dtype, device=device) for _ in range(2)]
        low = torch.empty(batch, lanes, 1, dtype=dtype, device=device)
        agree = torch.empty(batch, lanes, ndisp, dtype=dtype, device=device)  # 1.0 / 0.0
        mixed = torch.empty_like(agree)  # 1 - agree
        pen = torch.empty_like(agree)
        tmp = torch.empty_like(agree)
        cur = bufs[0][..., 1:-1]
        t0 = order[0]
        cur.copy_(vol_s[:, t0])
        acc_s[:, t0].copy_(cur) if first_pass else acc_s[:, t0].add_(cur)
        torch.amin(cur, dim=-1, keepdim=True, out=low)
        for k, t in enumerate(order[1:]):
            prev_buf, next_buf = bufs[k % 2], bufs[(k + 1) % 2]
            prev, best = prev_buf[..., 1:-1], next_buf[..., 1:-1]
            for b, s in enumerate(signs):  # agree[b, lane, d] = 1.0 where the classes at u = x + s d agree
                if horizontal:
                    start = t if s > 0 else width - 1 - t
                    window = oth_code[b, :, start : start + ndisp]
                    torch.eq(window, ref_code[b, t].unsqueeze(-1), out=agree[b])
                    torch.ne(window, ref_code[b, t].unsqueeze(-1), out=mixed[b])
                elif s > 0:
                    window = oth_code[b, t].as_strided((width, ndisp), (1, 1))
                    torch.eq(window, ref_code[b, t].unsqueeze(-1), out=agree[b])
                    torch.ne(window, ref_code[b, t].unsqueeze(-1), out=mixed[b])
                else:  # u = x - d is a forward window in mirrored x: compare there, mirror back
                    window = oth_code[b, t].as_strided((width, ndisp), (1, 1))
                    torch.eq(window, ref_code[b, t].flip(0).unsqueeze(-1), out=pen[b])  # pen: scratch here
                    agree[b] = pen[b].flip(0)
                    torch.ne(agree[b], 1.0, out=mixed[b])
            # P2 term: agree * (low + A) + mixed * (low + M) is exactly low + (agree ? A : M) (one term is 0)
            low_agree = low + agree_pen[0][:, t].unsqueeze(-1)
            torch.mul(agree, low_agree, out=best).addcmul_(mixed, low + mixed_pen[0])
            torch.minimum(best, prev, out=best)
            torch.mul(agree, agree_pen[1][:, t].unsqueeze(-1), out=pen).add_(mixed, alpha=float(mixed_pen[1]))
            if len(pens) == 2:  # min(a + p, b + p) == min(a, b) + p exactly: rounding is monotonic
                torch.minimum(prev_buf[..., :-2], prev_buf[..., 2:], out=tmp).add_(pen)
            else:
                torch.add(prev_buf[..., :-2], pen, out=tmp)  # from L(p', d-1)
                torch.minimum(best, tmp, out=best)
                torch.mul(agree, agree_pen[2][:, t].unsqueeze(-1), out=pen).add_(mixed, alpha=float(mixed_pen[2]))
                torch.add(prev_buf[..., 2:], pen, out=tmp)  # from L(p', d+1)
            torch.minimum(best, tmp, out=best)
            best.add_(vol_s[:, t]).sub_(low)
            acc_s[:, t].copy_(best) if first_pass else acc_s[:, t].add_(best)
            torch.amin(best, dim=-1, keepdim=True, out=low)
    sums = list(accum.values())
    out = sums[0]
    for extra in sums[1:]:
        out.add_(extra)
    return out.div_(len(directions)).permute(0, 3, 1, 2)
