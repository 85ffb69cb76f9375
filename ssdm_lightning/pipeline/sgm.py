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
    sign: int = -1,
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
        sign: the match of reference pixel ``x`` at ``d`` is ``x + sign * d`` (-1 left view, +1 right view).
        directions: ``(dx, dy)`` scans to run, a subset of :data:`DIRECTIONS` (all four by default).

    Returns:
        ``(B, D+1, H, W)``: the mean over ``directions`` of the aggregated costs.
    """
    check_volume(cost, "cost")
    check_image(ref_image, cost, "ref_image")
    check_image(other_image, cost, "other_image")
    if sign not in (-1, 1):
        raise ValueError(f"sign must be -1 (left view) or +1 (right view), got {sign}")
    unknown = [r for r in directions if tuple(r) not in DIRECTIONS]
    if unknown or not directions:
        raise ValueError(f"directions must be a non-empty subset of {DIRECTIONS}, got {list(directions)}")
    batch, ndisp, height, width = cost.shape
    device = cost.device
    ref = ref_image[:, 0].to(cost.dtype)
    oth = other_image[:, 0].to(cost.dtype)
    d = torch.arange(ndisp, device=device).view(1, ndisp, 1, 1)
    x = torch.arange(width, device=device).view(1, 1, 1, width)
    u = x + sign * d  # the match's column, (1, D+1, 1, W)
    u_index = u.clamp(0, width - 1).expand(batch, ndisp, height, width)
    # Scan-major contiguous copies (scan axis first): a step then reads one contiguous (B, D+1, N) block,
    # where slicing the (B, D+1, H, W) volume along W would stride through memory at every step.
    layouts = {True: (3, 0, 1, 2), False: (2, 0, 1, 3)}  # horizontal: (W, B, D+1, H); vertical: (H, B, D+1, W)
    scan_cost: dict[bool, torch.Tensor] = {}
    scan_out: dict[bool, torch.Tensor] = {}
    for dx, dy in directions:
        horizontal = dy == 0
        e1 = _edges(ref, dx, dy).unsqueeze(1)  # (B, 1, H, W)
        e_oth = _edges(oth, dx, dy).unsqueeze(1).expand(batch, ndisp, height, width)
        ok = (u >= 0) & (u < width) & (u - dx >= 0) & (u - dx < width)
        e2 = torch.where(ok, e_oth.gather(3, u_index), torch.full_like(cost, _OUTSIDE_EDGE))
        both_small = (e1 < tau_so) & (e2 < tau_so)
        both_big = (e1 > tau_so) & (e2 > tau_so)
        del e2
        # 1 / divisor of P1 and P2 at every cell, for the step that arrives there along this direction
        scalars = torch.tensor([1.0, 1.0 / (q1 * q2), 1.0 / q1], dtype=cost.dtype, device=device)
        inv = torch.where(both_small, scalars[0], torch.where(both_big, scalars[1], scalars[2]))
        del both_small, both_big
        inv = inv.permute(*layouts[horizontal]).contiguous()
        if horizontal not in scan_cost:
            scan_cost[horizontal] = cost.permute(*layouts[horizontal]).contiguous()
            scan_out[horizontal] = torch.zeros_like(scan_cost[horizontal])
        c_s, o_s = scan_cost[horizontal], scan_out[horizontal]
        length = c_s.shape[0]
        order = list(range(length)) if (dx + dy) > 0 else list(range(length - 1, -1, -1))
        if horizontal:
            lo_scale, hi_scale = pi1, pi1
        else:  # MC-CNN: P1 / alpha1 on the d-1 term going down, on the d+1 term going up
            lo_scale, hi_scale = (pi1 / alpha1, pi1) if dy > 0 else (pi1, pi1 / alpha1)
        first = c_s[order[0]]
        # prev lives in a buffer padded with +inf at d = -1 and d = D+1, so both neighbours are views
        buf = torch.full((batch, ndisp + 2, first.shape[-1]), float("inf"), dtype=cost.dtype, device=device)
        prev = buf[:, 1:-1]
        prev.copy_(first)
        o_s[order[0]].add_(first)
        for t in order[1:]:
            inv_t = inv[t]
            low = prev.amin(1, keepdim=True)
            best = torch.minimum(prev, low + pi2 * inv_t)
            best = torch.minimum(best, buf[:, :-2] + lo_scale * inv_t)  # from L(p', d-1)
            best = torch.minimum(best, buf[:, 2:] + hi_scale * inv_t)  # from L(p', d+1)
            cur = best.add_(c_s[t]).sub_(low)
            o_s[t].add_(cur)
            prev.copy_(cur)
        del inv
    out = torch.zeros_like(cost)
    for horizontal, o_s in scan_out.items():
        inverse = (1, 2, 3, 0) if horizontal else (1, 2, 0, 3)
        out += o_s.permute(*inverse)
    return out / len(directions)
