"""Disparity refinement after aggregation (MC-CNN's ``adcensus.cu``, vectorised): left-right check with
occlusion / mismatch filling, sub-pixel parabola, median, and the thresholded bilateral (``mean2d``)."""

from __future__ import annotations

import math

import numpy as np
import torch
import torch.nn.functional as F

from ssdm_lightning.system.accelerator import use_numba

from .kernels import ready_kernels
from .volume import check_volume

__all__ = [
    "CORRECT",
    "OCCLUSION",
    "MISMATCH",
    "lr_check",
    "fill_occlusions",
    "fill_mismatches",
    "subpixel",
    "median_filter",
    "bilateral_filter",
    "MISMATCH_DIRECTIONS",
]

CORRECT, OCCLUSION, MISMATCH = 0, 1, 2

# MC-CNN's 16 ray directions (dx, dy) for mismatch interpolation
MISMATCH_DIRECTIONS = (
    (0, 1), (-0.5, 1), (-1, 1), (-1, 0.5), (-1, 0), (-1, -0.5), (-1, -1), (-0.5, -1),
    (0, -1), (0.5, -1), (1, -1), (1, -0.5), (1, 0), (1, 0.5), (1, 1), (0.5, 1),
)  # fmt: skip


def _check_disparity(disp: torch.Tensor, name: str) -> None:
    if not isinstance(disp, torch.Tensor) or disp.dim() != 3:
        shape = tuple(disp.shape) if isinstance(disp, torch.Tensor) else type(disp).__name__
        raise ValueError(f"{name}: expected a (B, H, W) disparity, got {shape}")


def lr_check(
    disp_left: torch.Tensor, disp_right: torch.Tensor, num_disparities: int, threshold: float = 1.1
) -> torch.Tensor:
    """Label each left pixel correct, occluded or mismatched (MC-CNN's ``outlier_detection``).

    Correct: ``|d0(x) - d1(x - d0(x))| < threshold``. Otherwise a mismatch when some disparity ``d`` in
    ``[0, num_disparities)`` has ``|d - d1(x - d)| < threshold`` (another right pixel maps back here), else an
    occlusion (also where ``x - d0 < 0``).

    Args:
        disp_left, disp_right: ``(B, H, W)`` integer-valued WTA disparities of the left and right views.
        num_disparities: ``D + 1``.
        threshold: 1.1 in MC-CNN; with integer disparities ``|delta| < 1.1`` means ``delta in {-1, 0, 1}``.

    Returns:
        ``(B, H, W)`` uint8 labels: :data:`CORRECT`, :data:`OCCLUSION`, :data:`MISMATCH`.
    """
    _check_disparity(disp_left, "disp_left")
    _check_disparity(disp_right, "disp_right")
    if disp_left.shape != disp_right.shape:
        raise ValueError(f"left and right disparities differ: {tuple(disp_left.shape)} vs {tuple(disp_right.shape)}")
    batch, height, width = disp_left.shape
    d0 = disp_left.round().long()
    d1 = disp_right.round().long()
    x = torch.arange(width, device=d0.device).view(1, 1, width)
    src = x - d0
    inside = src >= 0
    d1_at = d1.gather(2, src.clamp(0, width - 1))
    correct = inside & ((d0 - d1_at).abs().float() < threshold)
    # Which left pixels does some right pixel u map back to (x = u + d with |d - d1(u)| < threshold)?
    # Scatter each right pixel onto the left pixels its disparity (+-the integer slack) points at.
    slack = int(math.ceil(threshold)) - 1  # integers e with |e| < threshold
    hit = torch.zeros(batch, height, width + 1, dtype=torch.bool, device=d0.device)
    for e in range(-slack, slack + 1):
        d = d1 + e
        target = x + d
        ok = (d >= 0) & (d < num_disparities) & (target < width)
        hit.scatter_(2, torch.where(ok, target, torch.full_like(target, width)), ok)
    mismatch = hit[..., :width]
    labels = torch.full_like(d0, OCCLUSION, dtype=torch.uint8)
    labels[inside & ~correct & mismatch] = MISMATCH
    labels[correct] = CORRECT
    return labels


def fill_occlusions(disp: torch.Tensor, labels: torch.Tensor) -> torch.Tensor:
    """Occluded pixels take the disparity of the nearest correct pixel to their left (MC-CNN), else to their
    right; a row with no correct pixel keeps its values. ``(B, H, W)`` -> ``(B, H, W)``."""
    _check_disparity(disp, "disp")
    width = disp.shape[-1]
    x = torch.arange(width, device=disp.device).expand_as(labels)
    good = labels == CORRECT
    left = torch.where(good, x, torch.full_like(x, -1)).cummax(dim=2).values
    right = torch.where(good, x, torch.full_like(x, width)).flip(2).cummin(dim=2).values.flip(2)
    src = torch.where(left >= 0, left, torch.where(right < width, right, x))
    filled = disp.gather(2, src)
    return torch.where(labels == OCCLUSION, filled, disp)


def _round_half_away(v: torch.Tensor) -> torch.Tensor:
    # CUDA's round(), which MC-CNN used: 2.5 -> 3 and -0.5 -> -1 (torch.round would give 2 and -0)
    return (torch.sign(v) * torch.floor(v.abs() + 0.5)).long()


def fill_mismatches(disp: torch.Tensor, labels: torch.Tensor, block: int = 16, backend: str = "auto") -> torch.Tensor:
    """Mismatched pixels take the median of the first non-mismatched pixels along 16 rays (MC-CNN).

    Each ray walks from the pixel while it is on mismatched pixels; the pixel where it stops (inside the
    image) gives a value. The median is the upper one, ``sorted[n // 2]``, as MC-CNN's. Run it after
    :func:`fill_occlusions` so that rays stopping on occluded pixels read filled values, as MC-CNN does.

    Args:
        disp: ``(B, H, W)``.
        labels: ``(B, H, W)`` from :func:`lr_check`.
        block: ray steps examined per vectorised round (rays still walking go on to the next round).
        backend: ``"torch"``, ``"numba"`` (a compiled walk per pixel, the same values) or ``"auto"`` (numba
            for CPU tensors when it is importable).
    """
    _check_disparity(disp, "disp")
    batch, height, width = disp.shape
    pts = torch.nonzero(labels == MISMATCH)  # (M, 3): b, y, x
    if pts.shape[0] == 0:
        return disp
    if use_numba(disp.device, backend):
        return _fill_mismatches_numba(disp, labels, pts)
    dirs = torch.tensor(MISMATCH_DIRECTIONS, dtype=torch.float64, device=disp.device)  # (16, 2)
    n_dirs = dirs.shape[0]
    rb = pts[:, 0].repeat_interleave(n_dirs)
    ry = pts[:, 1].double().repeat_interleave(n_dirs)
    rx = pts[:, 2].double().repeat_interleave(n_dirs)
    rdx = dirs[:, 0].repeat(pts.shape[0])
    rdy = dirs[:, 1].repeat(pts.shape[0])
    values = torch.full((rb.shape[0],), float("inf"), dtype=disp.dtype, device=disp.device)
    active = torch.arange(rb.shape[0], device=disp.device)
    start = 1
    while active.numel() > 0:
        steps = torch.arange(start, start + block, device=disp.device, dtype=torch.float64)
        xx = _round_half_away(rx[active, None] + steps * rdx[active, None])  # (A, block)
        yy = _round_half_away(ry[active, None] + steps * rdy[active, None])
        inside = (xx >= 0) & (xx < width) & (yy >= 0) & (yy < height)
        bb = rb[active, None].expand_as(xx)
        lab = labels[bb, yy.clamp(0, height - 1), xx.clamp(0, width - 1)]
        stop = ~inside | (lab != MISMATCH)
        done = stop.any(1)
        first = stop.int().argmax(1)
        hit = done & inside.gather(1, first[:, None])[:, 0]
        ys = yy.gather(1, first[:, None])[:, 0].clamp(0, height - 1)
        xs = xx.gather(1, first[:, None])[:, 0].clamp(0, width - 1)
        read = disp[rb[active], ys, xs]
        sel = active[hit]
        values[sel] = read[hit]
        active = active[~done]
        start += block
    values = values.view(-1, n_dirs).sort(dim=1).values
    found = torch.isfinite(values).sum(1)
    median = values.gather(1, (found // 2).clamp(max=n_dirs - 1)[:, None])[:, 0]
    out = disp.clone()
    b, y, x = pts.unbind(1)
    out[b, y, x] = torch.where(found > 0, median, disp[b, y, x])
    return out


def _fill_mismatches_numba(disp: torch.Tensor, labels: torch.Tensor, pts: torch.Tensor) -> torch.Tensor:
    kernel = ready_kernels().fill_mismatches
    source = disp.detach().cpu().contiguous()
    out = source.clone()
    lab = labels.detach().cpu().to(torch.uint8).contiguous()
    dirs = np.asarray(MISMATCH_DIRECTIONS, dtype=np.float64)
    for b in range(disp.shape[0]):
        mine = pts[pts[:, 0] == b].cpu()
        if mine.shape[0]:
            kernel(source[b].numpy(), lab[b].numpy(), mine[:, 1].numpy(), mine[:, 2].numpy(), dirs, MISMATCH,
                   out[b].numpy())  # fmt: skip
    return out.to(disp.device)


def subpixel(disp: torch.Tensor, cost: torch.Tensor) -> torch.Tensor:
    """Parabola through the costs at ``d-1, d, d+1``: ``d - (c+ - c-) / (2 (c+ + c- - 2 c0))``, the offset
    clipped to [-1, 1]; only where ``1 <= d < D`` and the curvature exceeds 1e-5 (MC-CNN).

    Args:
        disp: ``(B, H, W)`` integer-valued disparities (rounded here).
        cost: ``(B, D+1, H, W)`` the final costs, lower = better.
    """
    _check_disparity(disp, "disp")
    check_volume(cost, "cost")
    ndisp = cost.shape[1]
    d = disp.round().long().clamp(0, ndisp - 1)
    inner = (d >= 1) & (d < ndisp - 1)
    dm = (d - 1).clamp(0, ndisp - 1)
    dp = (d + 1).clamp(0, ndisp - 1)
    cn = cost.gather(1, dm[:, None])[:, 0].double()
    cz = cost.gather(1, d[:, None])[:, 0].double()
    cp = cost.gather(1, dp[:, None])[:, 0].double()
    denom = 2 * (cp + cn - 2 * cz)
    use = inner & (denom > 1e-5)
    offset = ((cp - cn) / torch.where(use, denom, torch.ones_like(denom))).clamp(-1, 1)
    return torch.where(use, d.double() - offset, d.double()).to(
        disp.dtype if disp.is_floating_point() else torch.float32
    )


def _median_plane(src: np.ndarray, radius: int, out: np.ndarray, kernels) -> None:
    """:func:`median_filter` of one ``(H, W)`` float32 map into ``out``, compiled.

    For windows of 3x3 and 5x5, OpenCV's ``medianBlur`` (a sorting network) takes every pixel whose window lies
    inside the image and holds only finite values: there it is the upper median of ``(2r+1)^2`` values, the
    value the kernel picks. The other pixels (the border's ``r`` rows and columns, the neighbours of a non-finite
    value) are computed by the kernel, from the in-image finite values alone. A KITTI-size map: 4 ms against
    110 ms for the kernel on every pixel (2 cores, AMD EPYC with AVX2, 2026-12-25).
    """
    height, width = src.shape
    if radius > 2 or height <= 2 * radius or width <= 2 * radius:  # medianBlur takes float32 up to 5x5
        kernels.median_filter(src, radius, out)
        return
    import cv2  # a dependency of ssdm; imported here so that the pipeline's import stays light

    out[...] = cv2.medianBlur(src, 2 * radius + 1)
    redo = np.zeros((height, width), dtype=np.uint8)
    redo[:radius] = redo[height - radius :] = 1
    redo[:, :radius] = redo[:, width - radius :] = 1
    bad = ~np.isfinite(src)
    if bad.any():
        side = 2 * radius + 1
        redo |= cv2.dilate(bad.astype(np.uint8), np.ones((side, side), np.uint8))
    ys, xs = np.nonzero(redo)
    kernels.median_at(src, radius, ys.astype(np.int64), xs.astype(np.int64), out)


def median_filter(disp: torch.Tensor, size: int = 5, backend: str = "auto") -> torch.Tensor:
    """Median over a ``size x size`` window of in-image pixels (upper median ``sorted[n // 2]``, as MC-CNN's).

    Note MC-CNN's code called its median with radius 5 (an 11x11 window); the paper and our presets use 5x5.

    Args:
        disp: ``(B, H, W)``.
        size: odd window side.
        backend: ``"torch"``, ``"numba"`` (compiled, the same values) or ``"auto"`` (numba for CPU tensors
            when it is importable).
    """
    _check_disparity(disp, "disp")
    if size < 1 or size % 2 == 0:
        raise ValueError(f"size must be an odd positive integer, got {size}")
    if size == 1:
        return disp.clone()
    if use_numba(disp.device, backend):
        kernels = ready_kernels()
        source = disp.detach().float().cpu().contiguous()
        out = torch.empty_like(source)
        for b in range(source.shape[0]):
            _median_plane(source[b].numpy(), size // 2, out[b].numpy(), kernels)
        return out.to(device=disp.device, dtype=disp.dtype)
    batch, height, width = disp.shape
    r = size // 2
    padded = F.pad(disp[:, None].float(), (r, r, r, r), value=float("inf"))
    # every non-finite value sorts after the finite ones (a -inf sorted first would shift the median)
    padded = torch.where(torch.isfinite(padded), padded, torch.full_like(padded, float("inf")))
    windows = F.unfold(padded, size)  # (B, size*size, H*W)
    ordered = windows.sort(dim=1).values
    n = torch.isfinite(ordered).sum(1, keepdim=True)
    med = ordered.gather(1, n // 2)
    return med.view(batch, height, width).to(disp.dtype)


def bilateral_filter(
    disp: torch.Tensor, sigma: float, threshold: float, radius: int | None = None, backend: str = "auto"
) -> torch.Tensor:
    """MC-CNN's ``mean2d``: Gaussian-weighted mean over in-image neighbours with ``|d(q) - d(p)| < threshold``.

    Args:
        disp: ``(B, H, W)``.
        sigma: Gaussian spatial sigma (``blur_sigma``).
        threshold: disparity difference limit (``blur_t``).
        radius: window radius; MC-CNN's ``ceil(3 sigma)`` by default.
        backend: ``"torch"``, ``"numba"`` (compiled; its float32 sums run in another order, so values differ
            in the last bits, about 1e-5 px) or ``"auto"`` (numba for CPU tensors when it is importable).
    """
    _check_disparity(disp, "disp")
    if sigma <= 0:
        raise ValueError(f"sigma must be > 0, got {sigma}")
    r = int(math.ceil(3 * sigma)) if radius is None else int(radius)
    src = disp.float()
    batch, height, width = src.shape
    offsets = torch.arange(-r, r + 1, device=disp.device, dtype=torch.float32)
    weight_x = torch.exp(-(offsets**2) / (2 * sigma * sigma))  # (2r+1,)
    row_weights = [weight_x * float(math.exp(-((k - r) ** 2) / (2 * sigma * sigma))) for k in range(2 * r + 1)]
    if use_numba(disp.device, backend):
        kernel = ready_kernels().bilateral_filter
        weights = torch.stack(row_weights).cpu().numpy()  # (2r+1, 2r+1): the torch path's float32 weights
        source = src.detach().cpu().contiguous()
        out = torch.empty_like(source)
        for b in range(batch):
            kernel(source[b].numpy(), weights, np.float32(threshold), out[b].numpy())
        return out.to(device=disp.device, dtype=disp.dtype)
    padded = F.pad(src[:, None], (r, r, r, r), value=float("nan"))[:, 0]  # (B, H+2r, W+2r)
    values = torch.nan_to_num(padded)  # NaN outside the image -> 0 (once, not per kernel row)
    total = torch.zeros_like(src)
    norm = torch.zeros_like(src)
    # bands of image rows: the (B, band, W, 2r+1) temporaries stay in cache; results are unchanged
    band = max(1, (1 << 19) // max(1, batch * width * (2 * r + 1)))
    for y0 in range(0, height, band):
        y1 = min(height, y0 + band)
        centre = src[:, y0:y1, :, None]
        keep = torch.empty(batch, y1 - y0, width, 2 * r + 1, dtype=src.dtype, device=src.device)
        for k in range(2 * r + 1):
            # one kernel row at a time: the (B, band, W, 2r+1) window views of the padded image
            rows = padded[:, y0 + k : y1 + k].unfold(2, 2 * r + 1, 1)
            # 1.0 / 0.0 where |d(q) - d(p)| < threshold (NaN outside -> 0), times the weight: the same
            # floats as a where(), which is not vectorised on CPU
            torch.lt((rows - centre).abs(), threshold, out=keep)
            wk = keep.mul_(row_weights[k])
            total[:, y0:y1] += (wk * values[:, y0 + k : y1 + k].unfold(2, 2 * r + 1, 1)).sum(-1)
            norm[:, y0:y1] += wk.sum(-1)
    return (total / norm).to(disp.dtype)
