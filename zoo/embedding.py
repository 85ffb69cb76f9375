"""Conv-tower metrics beside MC-CNN fst: an L2-distance embedding and a Siamese net with unshared towers."""

from __future__ import annotations

import torch

from .base import SIDES, StereoMetric
from .mccnn import ConvTower, HalfCosine, TowerMetric, keep_tower_arguments, l2_normalize

__all__ = ["L2Embedding", "SiameseUnshared"]


class L2Embedding(TowerMetric):
    """A conv tower like fst's without normalisation; similarity = minus the L2 distance of descriptors.

    Arguments as :class:`~zoo.mccnn.TowerMetric`.
    """

    band_metric = "l2"

    def _embed(self, image: torch.Tensor, side: str, pad_height: bool) -> torch.Tensor:
        return self.tower(image, pad_height)


class SiameseUnshared(HalfCosine, StereoMetric):
    """Two fst-like towers with separate weights: ``side="left"`` uses the left one, ``"right"`` the right.

    Descriptors are L2-normalised and compared by ``(cos + 1) / 2`` like fst. The side is the image a line
    comes from, not its role: MIL's ``S(-, +)`` compares two right-image lines, so both go through the right
    tower (``line_similarity(neg, pos, D, ref_side="right", pos_side="right")``).

    Args:
        preset: ``"kitti"`` (4 layers, 9x9) or ``"middlebury"`` (5 layers, 11x11).
        features: feature maps per layer (64).
        num_layers: overrides the preset's layer count.
        in_channels: 1 for gray input.
    """

    band_metric = "dot"
    similarity_kind = "cosine01"
    shared_towers = False

    def __init__(
        self, preset: str = "kitti", features: int = 64, num_layers: int | None = None, in_channels: int = 1
    ) -> None:
        super().__init__()
        layers = keep_tower_arguments(self, preset, features, num_layers, in_channels)
        self.tower_left = ConvTower(in_channels, layers, features)
        self.tower_right = ConvTower(in_channels, layers, features)
        self.receptive_field = self.tower_left.receptive_field

    def _embed(self, image: torch.Tensor, side: str, pad_height: bool) -> torch.Tensor:
        if side not in SIDES:
            raise ValueError(f"side must be one of {SIDES}, got {side!r}")
        tower = self.tower_left if side == "left" else self.tower_right
        return l2_normalize(tower(image, pad_height))
