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


def _classes(edges: torch.Tensor, tau_so: float, neither: int) -> torch.Tensor:
    """Edge class per pixel, uint8: 0 below ``tau_so``, 1 above, ``neither`` otherwise (equal, NaN)."""
    out = torch.full(edges.shape, neither, dtype=torch.uint8, device=edges.device)
    out.masked_fill_(edges < tau_so, 0)
    return out.masked_fill_(edges > tau_so, 1)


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
            one per batch item is allowed, so both views of a pair run as one batch.
        directions: ``(dx, dy)`` scans to run, a subset of :data:`DIRECTIONS` (all four by default).

    Returns:
        ``(B, D+1, H, W)``: the mean over ``directions`` of the aggregated costs, stored disparity-innermost
        (a ``(B, H, W, D+1)`` contiguous tensor permuted), the layout of the zoo's ``cost_volume``.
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
    accum: dict[bool, torch.Tensor] = {}  # one sum per axis: the result is (horizontal + vertical) / n as before
    for dx, dy in directions:
        horizontal = dy == 0
        if horizontal:
            lo_scale, hi_scale = pi1, pi1
        else:  # MC-CNN: P1 / alpha1 on the d-1 term going down, on the d+1 term going up
            lo_scale, hi_scale = (pi1 / alpha1, pi1) if dy > 0 else (pi1, pi1 / alpha1)
        # P1 / P2 (exactly MC-CNN's float products) where both edges agree (small-small, big-big) or not
        pen = torch.stack([pi2 * inv, lo_scale * inv, hi_scale * inv])  # (3, 3): term x edge class
        c1 = _classes(_edges(ref, dx, dy), tau_so, 3)  # (B, H, W); 3 never equals an other-image class
        agree = pen[:, c1.clamp(max=1).long()]  # (3, B, H, W): each term's penalty where the classes agree
        agree = agree.masked_fill_((c1 == 3).unsqueeze(0), 0)  # unused there
        other_pen = pen[:, 2]  # (3,): penalty where they do not
        # The other image's edge class at the match u = x + s d, padded with the class of the outside edge
        # (10) for D+1 columns past each side, and mirrored for s = -1, so that the classes met along d
        # at one scan step are a forward window of it.
        c2 = _classes(_edges(oth, dx, dy), tau_so, 2)
        outside = _classes(torch.tensor([_OUTSIDE_EDGE], dtype=dtype, device=device), tau_so, 2)
        pad = outside.expand(batch, height, ndisp)
        src = [torch.cat([c2[b] if s > 0 else c2[b].flip(-1), pad[b]], dim=-1) for b, s in enumerate(signs)]
        if horizontal:
            vol_s = vol.transpose(1, 2)  # (B, W, H, D+1) view: step t reads vol_s[:, t] = (B, H, D+1)
            agree_s = agree.transpose(2, 3)  # (3, B, W, H)
            c1_s = c1.transpose(1, 2)
        else:
            vol_s, agree_s, c1_s = vol, agree, c1
        length, lanes = vol_s.shape[1], vol_s.shape[2]
        if horizontal not in accum:
            first_pass = True
            accum[horizontal] = torch.empty_like(vol)
        else:
            first_pass = False
        acc_s = accum[horizontal].transpose(1, 2) if horizontal else accum[horizontal]
        order = range(length) if (dx + dy) > 0 else range(length - 1, -1, -1)
        # prev lives in a buffer padded with +inf at d = -1 and d = D+1, so both neighbours are views;
        # two buffers alternate (the new costs are written straight into the other one).
        bufs = [torch.full((batch, lanes, ndisp + 2), float("inf"), dtype=dtype, device=device) for _ in range(2)]
        low = torch.empty(batch, lanes, 1, dtype=dtype, device=device)
        agree_mask = torch.empty(batch, lanes, ndisp, dtype=torch.bool, device=device)
        p2 = torch.empty(batch, lanes, ndisp, dtype=dtype, device=device)
        p1 = torch.empty_like(p2)
        tmp = torch.empty_like(p2)
        cur = bufs[0][..., 1:-1]
        t0 = order[0]
        cur.copy_(vol_s[:, t0])
        if first_pass:
            acc_s[:, t0].copy_(cur)
        else:
            acc_s[:, t0].add_(cur)
        torch.amin(cur, dim=-1, keepdim=True, out=low)
        for k, t in enumerate(order[1:]):
            prev_buf, next_buf = bufs[k % 2], bufs[(k + 1) % 2]
            prev = prev_buf[..., 1:-1]
            best = next_buf[..., 1:-1]
            for b, s in enumerate(signs):  # where the two edges' classes agree, (lanes, D+1)
                if horizontal:
                    start = t if s > 0 else width - 1 - t
                    window = src[b][:, start : start + ndisp]
                    torch.eq(window, c1_s[b, t].unsqueeze(-1), out=agree_mask[b])
                elif s > 0:
                    window = src[b][t].as_strided((width, ndisp), (1, 1))
                    torch.eq(window, c1_s[b, t].unsqueeze(-1), out=agree_mask[b])
                else:  # u = x - d: a forward window in mirrored x, mirrored back
                    window = src[b][t].as_strided((width, ndisp), (1, 1))
                    agree_mask[b] = torch.eq(window, c1_s[b, t].flip(0).unsqueeze(-1)).flip(0)
            torch.where(agree_mask, agree_s[0, :, t].unsqueeze(-1), other_pen[0], out=p2)
            torch.add(low, p2, out=best)  # min_k L(p', k) + P2
            torch.minimum(best, prev, out=best)
            torch.where(agree_mask, agree_s[1, :, t].unsqueeze(-1), other_pen[1], out=p1)
            if lo_scale == hi_scale:  # min(a + p, b + p) == min(a, b) + p exactly: rounding is monotonic
                torch.minimum(prev_buf[..., :-2], prev_buf[..., 2:], out=tmp)
                tmp.add_(p1)
            else:
                torch.add(prev_buf[..., :-2], p1, out=tmp)  # from L(p', d-1)
                torch.minimum(best, tmp, out=best)
                torch.where(agree_mask, agree_s[2, :, t].unsqueeze(-1), other_pen[2], out=p1)
                torch.add(prev_buf[..., 2:], p1, out=tmp)  # from L(p', d+1)
            torch.minimum(best, tmp, out=best)
            best.add_(vol_s[:, t]).sub_(low)
            if first_pass:
                acc_s[:, t].copy_(best)
            else:
                acc_s[:, t].add_(best)
            torch.amin(best, dim=-1, keepdim=True, out=low)
    sums = list(accum.values())
    out = sums[0]
    for extra in sums[1:]:
        out.add_(extra)
    return out.div_(len(directions)).permute(0, 3, 1, 2)
