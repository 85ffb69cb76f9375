"""MC-CNN networks (Zbontar & LeCun 2016): the fast (cosine) architecture."""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from .base import StereoMetric

__all__ = ["ConvTower", "MCCNNFst", "PRESETS"]

# Layers per preset, from the MC-CNN paper (fst: KITTI 4 conv layers -> 9x9, Middlebury 5 -> 11x11).
PRESETS = {"kitti": 4, "middlebury": 5}


def check_preset(preset: str) -> int:
    if preset not in PRESETS:
        raise ValueError(f"unknown preset {preset!r}; valid: {sorted(PRESETS)}")
    return PRESETS[preset]


class ConvTower(nn.Module):
    """3x3 convolutions with ReLU between them and none after the last.

    Width is always zero-padded per layer; height only for whole images (see :mod:`zoo.base`).
    """

    def __init__(self, in_channels: int, num_layers: int, features: int, kernel_size: int = 3) -> None:
        super().__init__()
        if num_layers < 1:
            raise ValueError(f"num_layers must be >= 1, got {num_layers}")
        if kernel_size % 2 != 1:
            raise ValueError(f"kernel_size must be odd, got {kernel_size}")
        self.kernel_size = kernel_size
        self.convs = nn.ModuleList(
            nn.Conv2d(in_channels if k == 0 else features, features, kernel_size) for k in range(num_layers)
        )

    @property
    def receptive_field(self) -> int:
        return len(self.convs) * (self.kernel_size - 1) + 1

    def forward(self, image: torch.Tensor, pad_height: bool = True) -> torch.Tensor:
        """``(B, C, H, W)`` -> ``(B, F, H, W)`` (or ``H - receptive_field + 1`` rows without height padding)."""
        half = self.kernel_size // 2
        pad = (half, half, half, half) if pad_height else (half, half, 0, 0)
        x = image
        for k, conv in enumerate(self.convs):
            x = conv(F.pad(x, pad))
            if k + 1 < len(self.convs):
                x = F.relu(x)
        return x


class MCCNNFst(StereoMetric):
    """MC-CNN fst: a conv tower, L2-normalised descriptors, similarity ``(cos + 1) / 2`` in [0, 1].

    The (cos + 1) / 2 scale is the paper's code's, so that its margin 0.2 keeps its meaning.

    Args:
        preset: ``"kitti"`` (4 layers, 9x9) or ``"middlebury"`` (5 layers, 11x11).
        features: feature maps per layer (64).
        num_layers: overrides the preset's layer count.
        in_channels: 1 for gray input.
    """

    band_metric = "dot"

    def __init__(
        self, preset: str = "kitti", features: int = 64, num_layers: int | None = None, in_channels: int = 1
    ) -> None:
        super().__init__()
        layers = check_preset(preset) if num_layers is None else num_layers
        self.in_channels = in_channels
        self.tower = ConvTower(in_channels, layers, features)
        self.receptive_field = self.tower.receptive_field

    def _embed(self, image: torch.Tensor, side: str, pad_height: bool) -> torch.Tensor:
        return F.normalize(self.tower(image, pad_height), dim=1, eps=1e-8)

    def similarity(self, ref: torch.Tensor, pos: torch.Tensor, max_disparity: int) -> torch.Tensor:
        return (super().similarity(ref, pos, max_disparity) + 1.0) / 2.0
