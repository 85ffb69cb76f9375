"""Parameter-free matching costs: absolute differences (AD) and census, as minus-cost similarities.

Both embed each pixel into the values (AD) or comparison bits (census) of its window, zero outside the
image, so they follow the zoo's padding convention and compare through the shared band interface: AD is
exactly band metric ``"l1"`` on the window values, census the Hamming distance of the bit vectors.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F

from .base import StereoMetric, check_volume_out
from .similarity import band_dot_into, band_similarity

__all__ = ["AbsoluteDifference", "Census", "WINDOWS", "window_values"]

# Window side per preset, the MC-CNN patch sizes (KITTI 9x9, Middlebury 11x11).
WINDOWS = {"kitti": 9, "middlebury": 11}


def _check_window(preset: str, window: int | None) -> int:
    if preset not in WINDOWS:
        raise ValueError(f"unknown preset {preset!r}; valid: {sorted(WINDOWS)}")
    size = WINDOWS[preset] if window is None else window
    if size < 1 or size % 2 != 1:
        raise ValueError(f"window must be odd and >= 1, got {size}")
    return size


def window_values(image: torch.Tensor, window: int, pad_height: bool) -> torch.Tensor:
    """Values of each pixel's ``window x window`` neighbourhood, zeros outside the image.

    Args:
        image: ``(B, C, H, W)``.
        window: odd side ``k``.
        pad_height: pad the height too (whole images) or not (strips: ``H - k + 1`` rows).

    Returns:
        ``(B, C * k * k, H', W)``, channels-last in memory; channel ``c * k * k + u * k + v`` holds
        ``image[c, y + u - k // 2, x + v - k // 2]``.

    Example:
        >>> window_values(torch.ones(1, 1, 4, 5), 3, True).shape
        torch.Size([1, 9, 4, 5])
    """
    half = window // 2
    padded = F.pad(image, (half, half, half, half) if pad_height else (half, half, 0, 0))
    patches = padded.unfold(2, window, 1).unfold(3, window, 1)  # (B, C, H', W, k, k)
    batch, channels, rows, width = patches.shape[:4]
    flat = patches.permute(0, 2, 3, 1, 4, 5).reshape(batch, rows, width, channels * window * window)
    return flat.permute(0, 3, 1, 2)


class WindowCost(StereoMetric):
    """The hand-crafted costs' common part: a square window (the preset's, or ``window``), no parameters."""

    band_metric = "l1"
    trainable = False

    def __init__(self, preset: str = "kitti", window: int | None = None, in_channels: int = 1) -> None:
        super().__init__()
        self.preset, self.window = preset, _check_window(preset, window)
        self.receptive_field = self.window
        self.in_channels = in_channels


class AbsoluteDifference(WindowCost):
    """AD: ``S(p, q) = -sum |I_L(p + o) - I_R(q + o)|`` over a window's offsets ``o`` (zeros outside).

    Args:
        preset: ``"kitti"`` (9x9 window) or ``"middlebury"`` (11x11).
        window: overrides the preset's window side (odd).
        in_channels: 1 for gray input.
    """

    def _embed(self, image: torch.Tensor, side: str, pad_height: bool) -> torch.Tensor:
        return window_values(image, self.window, pad_height)

    def cost_volume(
        self, left: torch.Tensor, right: torch.Tensor, max_disparity: int, out: torch.Tensor | None = None
    ) -> torch.Tensor:
        """As :meth:`StereoMetric.cost_volume` (``out`` too), by box-filtering per-disparity absolute differences.

        ``sum_o |L(p + o) - R(p + o - d)|`` is the window sum of ``|L(y, x) - R(y, x - d)|`` over the
        zero-padded images, so each disparity costs one difference image and one box filter instead of
        ``k * k`` channels per pixel; equal to the band ``"l1"`` of :meth:`embed` up to float rounding.
        """
        batch, height, width = self._check_pair(left, right, max_disparity)
        check_volume_out(out, left, max_disparity)
        half = self.window // 2
        lp = F.pad(left, (half, half, half, half))  # L(y, x) for x in [-h, W + h)
        rp = F.pad(right, (half + max_disparity, half, half, half))  # R(y, x - d) at column D - d + x + h
        padded_width = width + 2 * half
        # (B, H, W, D+1) in memory like the base class's volume, so a WTA argmax over d reads contiguously
        out = (left.new_empty(batch, height, width, max_disparity + 1) if out is None else out).permute(0, 3, 1, 2)
        step = 16  # disparities per box filter call: bounds the (B, step, H + 2h, W + 2h) difference stack
        for d0 in range(0, max_disparity + 1, step):
            ds = range(d0, min(max_disparity + 1, d0 + step))
            shifted = torch.stack([rp[..., max_disparity - d : max_disparity - d + padded_width] for d in ds], 1)
            diff = (lp.unsqueeze(1) - shifted).abs().sum(dim=2)  # (B, n, H + 2h, W + 2h)
            box = F.avg_pool2d(diff, self.window, stride=1) * float(self.window * self.window)
            out[:, d0 : d0 + len(ds)] = -box
        x = torch.arange(width, device=left.device)
        d = torch.arange(max_disparity + 1, device=left.device)
        invalid = (x[None, :] < d[:, None])[None, :, None, :]  # (1, D+1, 1, W)
        return out.masked_fill_(invalid, float("-inf"))


class Census(WindowCost):
    """Census: ``S(p, q) = -Hamming(c(p), c(q))`` with ``c(p)`` the bits ``[I(p + o) < I(p)]``, ``o != 0``.

    Neighbours outside the image count as 0 (the zoo's zero padding). Bits are 0/1 floats, so the
    Hamming distance equals ``|a| + |b| - 2 a . b`` exactly (integers): the band is one blocked dot product
    of augmented vectors. ``similarity`` therefore expects census bit vectors, not arbitrary descriptors.

    Args:
        preset: ``"kitti"`` (9x9 window) or ``"middlebury"`` (11x11).
        window: overrides the preset's window side (odd, >= 3).
        in_channels: 1 for gray input.
    """

    def __init__(self, preset: str = "kitti", window: int | None = None, in_channels: int = 1) -> None:
        super().__init__(preset, window, in_channels)
        if self.window < 3:
            raise ValueError(f"census needs a window of at least 3, got {self.window}")

    def _embed(self, image: torch.Tensor, side: str, pad_height: bool) -> torch.Tensor:
        values = window_values(image, self.window, pad_height).permute(0, 2, 3, 1)  # (B, H', W, C*k*k) view
        batch, rows, width, _ = values.shape
        k2 = self.window * self.window
        per_channel = values.reshape(batch, rows, width, self.in_channels, k2)
        centre = per_channel[..., k2 // 2 : k2 // 2 + 1]
        bits = torch.cat([per_channel[..., : k2 // 2], per_channel[..., k2 // 2 + 1 :]], -1) < centre
        flat = bits.to(image.dtype).reshape(batch, rows, width, self.in_channels * (k2 - 1))
        return flat.permute(0, 3, 1, 2)  # (B, C*(k*k-1), H', W), channels-last in memory

    def similarity(self, ref: torch.Tensor, pos: torch.Tensor, max_disparity: int) -> torch.Tensor:
        """Minus the Hamming distance of census bit vectors ``(B, F, W)`` x2 -> ``(B, W, D+1)``."""
        ref_aug, pos_aug = self._augment(ref, pos)
        return band_similarity(ref_aug, pos_aug, max_disparity, metric="dot")

    def _similarity_into(self, ref: torch.Tensor, pos: torch.Tensor, max_disparity: int, out: torch.Tensor) -> None:
        ref_aug, pos_aug = self._augment(ref, pos)
        band_dot_into(ref_aug, pos_aug, max_disparity, out)

    @staticmethod
    def _augment(ref: torch.Tensor, pos: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """``[2a, -|a|, -1] . [b, 1, |b|] = -(|a| + |b| - 2 a . b) = -Hamming(a, b)`` for bit vectors.

        Every term is a small integer, so the float product is exact and the band is one matrix product.
        Returned as ``(B, F + 2, W)`` views of channels-last ``(B, W, F + 2)`` tensors, the product's layout.
        """
        if ref.shape != pos.shape:  # band_similarity would say it too, but after the concatenation
            raise ValueError(f"reference and positive shapes differ: {tuple(ref.shape)} vs {tuple(pos.shape)}")
        a, b = ref.transpose(1, 2), pos.transpose(1, 2)  # (B, W, F)
        ones_a, ones_b = a.sum(-1, keepdim=True), b.sum(-1, keepdim=True)
        ref_aug = torch.cat([2.0 * a, -ones_a, -torch.ones_like(ones_a)], dim=-1)
        pos_aug = torch.cat([b, torch.ones_like(ones_b), ones_b], dim=-1)
        return ref_aug.transpose(1, 2), pos_aug.transpose(1, 2)
