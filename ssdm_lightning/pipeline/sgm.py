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

import torch

from .volume import check_image, check_volume

__all__ = ["sgm", "DIRECTIONS"]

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

    Returns:
        ``(B, D+1, H, W)``: the mean over ``directions`` of the aggregated costs, stored disparity-innermost
        (a contiguous ``(B, H, W, D+1)`` tensor, permuted), the layout of the zoo's ``cost_volume``.
    """
    check_volume(cost, "cost")
    check_image(ref_image, cost, "ref_image")
    check_image(other_image, cost, "other_image")
    batch, ndisp, height, width = cost.shape
    signs = [sign] * batch if isinstance(sign, int) else list(sign)
    if len(signs) != batch or any(s not in (-1, 1) for s in signs):
        raise ValueError(f"sign must be -1 (left view) or +1 (right view), one or one per batch item; got {sign}")
    unknown = [r for r in directions if tuple(r) not in DIRECTIONS]
    if unknown or not directions:
        raise ValueError(f"directions must be a non-empty subset of {DIRECTIONS}, got {list(directions)}")
    device, dtype = cost.device, cost.dtype
    # Disparity-innermost (B, H, W, D+1): the zoo's volumes already are (a free view then). A horizontal step
    # reads H runs of D+1 contiguous costs, a vertical step one contiguous (W, D+1) block; no transposed copy.
    vol = cost.permute(0, 2, 3, 1)
    if vol.stride(-1) != 1:
        vol = vol.contiguous()
    ref = ref_image[:, 0].to(dtype)
    oth = other_image[:, 0].to(dtype)
    inv = torch.tensor([1.0, 1.0 / (q1 * q2), 1.0 / q1], dtype=dtype, device=device)  # small, big, mixed edges
    accum: dict[bool, torch.Tensor] = {}  # one sum per axis: (horizontal + vertical) / n, MC-CNN's order
    for dx, dy in directions:
        horizontal = dy == 0
        if horizontal:
            lo_scale, hi_scale = pi1, pi1
        else:  # MC-CNN: P1 / alpha1 on the d-1 term going down, on the d+1 term going up
            lo_scale, hi_scale = (pi1 / alpha1, pi1) if dy > 0 else (pi1, pi1 / alpha1)
        # Penalties, the exact float products MC-CNN's per-cell code forms: per reference pixel the value
        # where the edges agree (small-small: pen * 1, big-big: pen / (q1 q2)), and the mixed value.
        pens = [pi2 * inv, lo_scale * inv, hi_scale * inv] if lo_scale != hi_scale else [pi2 * inv, lo_scale * inv]
        ref_code, oth_code = _edge_codes(_edges(ref, dx, dy), _edges(oth, dx, dy), tau_so, ndisp, signs)
        small, big = (ref_code == 0).to(dtype), (ref_code == 1).to(dtype)
        agree_pen = [small * p[0] + big * p[1] for p in pens]  # (B, H, W), exact: one term is 0
        mixed_pen = [p[2] for p in pens]  # 0-dim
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
        order = range(length) if (dx + dy) > 0 else range(length - 1, -1, -1)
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
