"""Cost aggregation, vectorised: cross-based (Zhang et al. 2009, as MC-CNN's ``cross`` and ``cbca``),
adaptive support weights (Yoon & Kweon 2006, :func:`adaptive_support`) and shiftable windows
(:func:`shiftable_windows`).

A pixel's cross has four arms; an arm grows while the intensity differs from the centre's by less than
``tau1`` and the distance stays below ``l1`` (the first neighbour always joins, as in MC-CNN). The support
region at disparity ``d`` intersects the reference pixel's cross with the cross of its match in the other
image (``x + sign * d``): the vertical arm bounds the rows, and on every row the two horizontal arms of
that row bound the columns. Costs are averaged over the region; cells whose match falls outside the other
image keep their cost.
"""

from __future__ import annotations

import math

import torch

from .volume import check_image, check_volume

__all__ = ["adaptive_support", "cross", "cbca", "shiftable_windows"]


def _shifted(image: torch.Tensor, k: int, dim: int) -> torch.Tensor:
    """``out[..., i, ...] = image[..., i + k, ...]`` along ``dim``, NaN outside the image."""
    size = image.shape[dim]
    out = torch.full_like(image, float("nan"))
    if abs(k) >= size:
        return out
    if k >= 0:
        out.narrow(dim, 0, size - k).copy_(image.narrow(dim, k, size - k))
    else:
        out.narrow(dim, -k, size + k).copy_(image.narrow(dim, 0, size + k))
    return out


def cross(image: torch.Tensor, l1: int, tau1: float) -> torch.Tensor:
    """Cross arms of every pixel, as the exclusive coordinates where each arm stops.

    Args:
        image: ``(B, 1, H, W)`` gray (MC-CNN-normalised: ``tau1`` is in those units).
        l1: arm length limit (pixels at distance >= l1 are out).
        tau1: intensity limit (``|I(p) - I(q)| >= tau1`` stops the arm).

    Returns:
        ``(B, 4, H, W)`` long: ``[left x, right x, up y, down y]``; the support is strictly between them
        (``left < x' < right``), so ``-1`` / ``W`` mean the arm reached the border.
    """
    if image.dim() != 4 or image.shape[1] != 1:
        raise ValueError(f"image: expected (B, 1, H, W), got {tuple(image.shape)}")
    img = image.float()
    _, _, height, width = img.shape
    x = torch.arange(width, device=img.device).view(1, 1, 1, width)
    y = torch.arange(height, device=img.device).view(1, 1, height, 1)
    arms = []
    for dim, sign, coord, size in ((3, -1, x, width), (3, 1, x, width), (2, -1, y, height), (2, 1, y, height)):
        alive = torch.ones_like(img, dtype=torch.bool)
        grown = torch.zeros_like(img, dtype=torch.long)
        for k in range(2, l1):
            # NaN outside the image compares False, which stops the arm at the border
            alive = alive & ((img - _shifted(img, sign * k, dim)).abs() < tau1)
            grown += alive.long()
        stop = coord + sign * (2 + grown)
        arms.append(stop.clamp(-1, size) if sign < 0 else stop.clamp(max=size))
    return torch.cat([a.clamp(min=-1) for a in arms], dim=1)


def cbca(
    cost: torch.Tensor,
    cross_ref: torch.Tensor,
    cross_other: torch.Tensor,
    sign: int = -1,
    chunk: int = 16,
) -> torch.Tensor:
    """One iteration of cross-based cost aggregation.

    Args:
        cost: ``(B, D+1, H, W)`` finite costs of the reference view.
        cross_ref, cross_other: ``(B, 4, H, W)`` from :func:`cross` on the reference and the other image.
        sign: the match of reference pixel ``x`` at disparity ``d`` is ``x + sign * d`` in the other image
            (-1 for the left view, +1 for the right view).
        chunk: disparities processed at once (bounds the memory of the index tensors).

    Returns:
        ``(B, D+1, H, W)`` aggregated costs.
    """
    check_volume(cost, "cost")
    if sign not in (-1, 1):
        raise ValueError(f"sign must be -1 (left view) or +1 (right view), got {sign}")
    batch, ndisp, height, width = cost.shape
    for name, c in (("cross_ref", cross_ref), ("cross_other", cross_other)):
        if tuple(c.shape) != (batch, 4, height, width):
            raise ValueError(f"{name}: expected ({batch}, 4, {height}, {width}), got {tuple(c.shape)}")
    out = torch.empty_like(cost)
    x = torch.arange(width, device=cost.device).view(1, 1, 1, width)
    for d0 in range(0, ndisp, chunk):
        dc = min(chunk, ndisp - d0)
        d = torch.arange(d0, d0 + dc, device=cost.device).view(1, dc, 1, 1)
        xo = x + sign * d
        inside = (xo >= 0) & (xo < width)
        index = xo.clamp(0, width - 1).expand(batch, dc, height, width)
        warped = [cross_other[:, k : k + 1].expand(batch, dc, height, width).gather(3, index) for k in range(4)]
        xs = torch.maximum(cross_ref[:, 0:1], warped[0] - sign * d)
        xt = torch.minimum(cross_ref[:, 1:2], warped[1] - sign * d)
        ys = torch.maximum(cross_ref[:, 2:3], warped[2])
        yt = torch.minimum(cross_ref[:, 3:4], warped[3])
        vol = cost[:, d0 : d0 + dc].double()  # float64 prefix sums: no drift over long rows
        zeros_w = vol.new_zeros(batch, dc, height, 1)
        prefix = torch.cat([zeros_w, vol.cumsum(3)], dim=3)  # (B, dc, H, W+1)
        # xs, xt are clamped so that rows outside the valid range still index safely (they are not summed)
        xs1 = (xs + 1).clamp(0, width)
        xt_c = xt.clamp(0, width).clamp(min=xs1)
        row_sum = prefix.gather(3, xt_c) - prefix.gather(3, xs1)
        row_cnt = (xt_c - xs1).double()
        zeros_h = vol.new_zeros(batch, dc, 1, width)
        prefix_s = torch.cat([zeros_h, row_sum.cumsum(2)], dim=2)  # (B, dc, H+1, W)
        prefix_c = torch.cat([zeros_h, row_cnt.cumsum(2)], dim=2)
        ys1 = (ys + 1).clamp(0, height)
        yt_c = yt.clamp(0, height).clamp(min=ys1)
        total = prefix_s.gather(2, yt_c) - prefix_s.gather(2, ys1)
        count = prefix_c.gather(2, yt_c) - prefix_c.gather(2, ys1)
        mean = (total / count.clamp(min=1)).to(cost.dtype)
        out[:, d0 : d0 + dc] = torch.where(inside & (count > 0), mean, cost[:, d0 : d0 + dc])
    return out


def _support_weights(padded: torch.Tensor, radius: int, dy: int, dx: int, gamma_color: float) -> torch.Tensor:
    """``exp(-|I(p) - I(p + (dy, dx))| / gamma_color)`` of every pixel ``p``: ``(B, H, W)``, 0 where
    ``p + (dy, dx)`` leaves the image (``padded``: ``(B, H + 2r, W + 2r)``, NaN around the image)."""
    height, width = padded.shape[1] - 2 * radius, padded.shape[2] - 2 * radius
    centre = padded[:, radius : radius + height, radius : radius + width]
    neighbour = padded[:, radius + dy : radius + height + dy, radius + dx : radius + dx + width]
    return torch.exp(-(centre - neighbour).abs() / gamma_color).nan_to_num(0.0)


# scratch volumes of about this size per chunk of rows
_CHUNK_BYTES = 2 << 20


def shiftable_windows(similarity: torch.Tensor, radius: int) -> torch.Tensor:
    """Shiftable windows (Bobick & Intille 1999; Fusiello et al. 1997) over a similarity volume.

    Every cell ``(y, x, d)`` becomes the largest similarity of the cells ``(y + i, x + j, d)``,
    ``|i|, |j| <= radius``: the best-matching of the windows that are shifted by up to ``radius`` and so,
    for ``radius <= patch // 2``, still contain the pixel. Next to a depth edge one of them lies wholly on
    the pixel's own surface, so the patch no longer has to straddle the edge (the foreground fattens less).
    Where the match leaves the other image (``-inf``) the cell stays ``-inf``.

    Args:
        similarity: ``(B, D+1, H, W)``, higher = more alike, ``-inf`` where there is no match (either view).
        radius: the largest shift, an int >= 0 (0 returns a copy).

    Returns:
        ``(B, D+1, H, W)``, the input's dtype.

    Example:
        >>> s = torch.full((1, 1, 1, 5), -1.0); s[0, 0, 0, 2] = 1.0
        >>> shiftable_windows(s, 1)[0, 0, 0].tolist()
        [-1.0, 1.0, 1.0, 1.0, -1.0]
    """
    check_volume(similarity, "similarity")
    if isinstance(radius, bool) or not isinstance(radius, int) or radius < 0:
        raise ValueError(f"radius must be an int >= 0, got {radius!r}")
    if radius == 0:
        return similarity.clone()
    side = 2 * radius + 1
    # a square max is two 1-D maxima: 2 (2r + 1) comparisons a cell instead of (2r + 1)^2. On the volume as laid
    # out: a metric's volume is a permuted (B, H, W, D+1) band, i.e. channels-last, where max_pool2d runs over
    # the disparities as channels, 3.5x faster than on a contiguous copy (Motorcycle quarter, D 96, 2 threads)
    rows = torch.nn.functional.max_pool2d(similarity, (side, 1), stride=1, padding=(radius, 0))
    out = torch.nn.functional.max_pool2d(rows, (1, side), stride=1, padding=(0, radius))
    return out.masked_fill_(torch.isneginf(similarity), float("-inf"))


def adaptive_support(
    volume: torch.Tensor,
    ref_image: torch.Tensor,
    other_image: torch.Tensor,
    radius: int = 8,
    gamma_color: float = 0.2,
    gamma_distance: float = 17.5,
    sign: int = -1,
) -> torch.Tensor:
    """Adaptive-support-weight aggregation (Yoon & Kweon 2006) of a similarity or cost volume.

    Every cell ``(p, d)`` becomes the weighted mean of the cells ``(q, d)`` with ``q`` in the
    ``(2 radius + 1)^2`` window around ``p``. A neighbour's weight is
    ``exp(-|p - q| / gamma_distance) * w_ref(p, q) * w_other(p', q')`` with
    ``w(p, q) = exp(-|I(p) - I(q)| / gamma_color)`` in each image and ``p' = p + sign * d`` the match: a
    neighbour of another colour in either image, most likely on another surface, hardly counts. So the
    window does not straddle a depth edge the way a fixed one does (it fattens the foreground less).

    Args:
        volume: ``(B, D+1, H, W)``, ``-inf`` at cells whose match leaves the other image (those neither
            count nor change).
        ref_image, other_image: ``(B, 1, H, W)`` gray (MC-CNN-normalised: ``gamma_color`` is in those units;
            0.2 is about 10 gray levels for a typical image).
        radius: window half-side, >= 0 (0 returns the volume unchanged).
        gamma_color, gamma_distance: > 0.
        sign: -1 for the left view (match at ``x - d``), +1 for the right view (match at ``x + d``).

    Returns:
        ``(B, D+1, H, W)`` in the volume's dtype.
    """
    check_volume(volume, "volume")
    check_image(ref_image, volume, "ref_image")
    check_image(other_image, volume, "other_image")
    batch, ndisp, height, width = volume.shape
    if sign not in (-1, 1):
        raise ValueError(f"sign must be -1 (left view) or +1 (right view), got {sign}")
    if isinstance(radius, bool) or not isinstance(radius, int) or radius < 0:
        raise ValueError(f"radius must be an int >= 0, got {radius!r}")
    if not gamma_color > 0 or not gamma_distance > 0:
        raise ValueError(f"gamma_color and gamma_distance must be > 0, got {gamma_color}, {gamma_distance}")
    if radius == 0:
        return volume.clone()
    dtype = torch.float64 if volume.dtype == torch.float64 else torch.float32
    valid = torch.isfinite(volume)
    # contiguous: a metric's volume is a permuted band, and passes over mixed layouts are several times slower
    vol = torch.where(valid, volume, 0.0).to(dtype).contiguous()
    # the other image's weights at the match x + sign * d of every cell are a strided view of one
    # (B, H, W + D) image, no per-disparity copy; for the left view that view runs through the
    # disparities backwards, so the volume is flipped along d once and the result flipped back
    if sign < 0:
        vol = vol.flip(1)
    padded = torch.nn.functional.pad(vol, (radius,) * 4)  # a neighbour outside the image has weight 0 anyway
    del vol
    nan_pad = lambda image: torch.nn.functional.pad(image.to(dtype)[:, 0], (radius,) * 4, value=float("nan"))  # noqa: E731
    ref, other = nan_pad(ref_image), nan_pad(other_image)
    pad_d = (0, ndisp - 1) if sign > 0 else (ndisp - 1, 0)
    offsets = [
        (dy, dx, math.exp(-math.hypot(dy, dx) / gamma_distance))
        for dy in range(-radius, radius + 1)
        for dx in range(-radius, radius + 1)
    ]
    # a few rows at a time: the (2r + 1)^2 passes then run over scratch volumes that stay in the cache
    # (1.2-1.7x faster than whole-volume passes on Motorcycle quarter and KITTI, 2 CPU threads, and
    # three chunk-sized scratch volumes instead of three whole ones)
    rows = max(1, _CHUNK_BYTES // (batch * ndisp * width * padded.element_size()))
    out = padded.new_empty(batch, ndisp, height, width)
    for y0 in range(0, height, rows):
        y1 = min(height, y0 + rows)
        shape = (batch, ndisp, y1 - y0, width)
        num, den, weight = padded.new_zeros(shape), padded.new_zeros(shape), padded.new_empty(shape)
        ref_rows, other_rows = ref[:, y0 : y1 + 2 * radius], other[:, y0 : y1 + 2 * radius]
        for dy, dx, spatial in offsets:
            w_ref = _support_weights(ref_rows, radius, dy, dx, gamma_color).mul_(spatial)[:, None]
            w_other = torch.nn.functional.pad(_support_weights(other_rows, radius, dy, dx, gamma_color), pad_d)
            strides = (w_other.stride(0), w_other.stride(2), w_other.stride(1), w_other.stride(2))
            torch.mul(w_other.as_strided(shape, strides), w_ref, out=weight)
            neighbour = padded[:, :, radius + y0 + dy : radius + y1 + dy, radius + dx : radius + dx + width]
            num.addcmul_(weight, neighbour)
            den.add_(weight)
        out[:, :, y0:y1] = num.div_(den.clamp_(min=1e-30))
    del padded
    if sign < 0:
        out = out.flip(1)
    return torch.where(valid, out.to(volume.dtype), volume)
