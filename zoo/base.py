"""The interface every metric of the zoo implements.

A metric embeds image strips (training) or whole images (inference) into per-pixel descriptors and turns a
pair of descriptor lines into a banded similarity ``(B, W, D+1)`` (see :mod:`zoo.similarity`). Higher is
more similar for every metric, hand-crafted costs included (they return minus the cost).

Padding convention, so that training and inference see the same metric: every convolution pads the width
by its half size with zeros, in training and at test time; at test time it also pads the height, so the
output keeps the size of the input. A strip of ``receptive_field`` rows centred on row ``r`` therefore
embeds to exactly row ``r`` of the full-image embedding, for every row at least ``receptive_field // 2``
away from the top and bottom borders.
"""

from __future__ import annotations

import torch
from torch import nn

from .similarity import band_similarity, check_max_disparity

__all__ = ["StereoMetric"]

SIDES = ("left", "right")


class StereoMetric(nn.Module):
    """Base class: subclasses set ``in_channels``, ``receptive_field`` and implement ``_embed``.

    Attributes:
        in_channels: channels of the input images (1 for gray).
        receptive_field: the side of the square patch one descriptor sees (odd).
        band_metric: how descriptors compare: ``"dot"``, ``"l1"`` or ``"l2"`` (see ``band_similarity``).
        trainable: False for the parameter-free baselines.
    """

    in_channels: int = 1
    receptive_field: int = 1
    band_metric: str = "dot"
    trainable: bool = True

    def _embed(self, image: torch.Tensor, side: str, pad_height: bool) -> torch.Tensor:
        raise NotImplementedError

    # -- input checks -------------------------------------------------------------------------------
    def _check_image(self, image: torch.Tensor, name: str, min_height: int) -> None:
        if not isinstance(image, torch.Tensor) or image.dim() != 4:
            shape = tuple(image.shape) if isinstance(image, torch.Tensor) else type(image).__name__
            raise ValueError(f"{name}: expected a (B, {self.in_channels}, H, W) tensor, got {shape}")
        if image.shape[1] != self.in_channels:
            raise ValueError(
                f"{name}: expected {self.in_channels} channel(s), got {image.shape[1]} (shape {tuple(image.shape)})"
            )
        if image.shape[2] < min_height:
            raise ValueError(
                f"{name}: height {image.shape[2]} is shorter than the receptive field {self.receptive_field} "
                f"of {type(self).__name__}"
            )

    # -- public API ---------------------------------------------------------------------------------
    def embed(self, image: torch.Tensor, side: str = "left", pad_height: bool = True) -> torch.Tensor:
        """Per-pixel descriptors.

        Args:
            image: ``(B, C, H, W)``.
            side: ``"left"`` or ``"right"``: which tower (only ``siamese_unshared`` tells them apart).
            pad_height: True for whole images (output ``(B, F, H, W)``); False for training strips (output
                ``(B, F, H - receptive_field + 1, W)``).
        """
        if side not in SIDES:
            raise ValueError(f"side must be one of {SIDES}, got {side!r}")
        self._check_image(image, "image", 1 if pad_height else self.receptive_field)
        return self._embed(image, side, pad_height)

    def similarity(self, ref: torch.Tensor, pos: torch.Tensor, max_disparity: int) -> torch.Tensor:
        """Banded similarity of descriptor lines ``(B, F, W)`` x ``(B, F, W)`` -> ``(B, W, D+1)``."""
        return band_similarity(ref, pos, max_disparity, metric=self.band_metric)

    def line_similarity(
        self,
        ref_strip: torch.Tensor,
        pos_strip: torch.Tensor,
        max_disparity: int,
        ref_side: str = "left",
        pos_side: str = "right",
    ) -> torch.Tensor:
        """Banded similarity of the centre rows of two strips of ``receptive_field`` rows.

        Args:
            ref_strip, pos_strip: ``(B, C, receptive_field, W)``.

        Returns:
            ``(B, W, D+1)``.
        """
        if ref_strip.shape != pos_strip.shape:
            raise ValueError(
                f"reference and positive strips differ: {tuple(ref_strip.shape)} vs {tuple(pos_strip.shape)}"
            )
        check_max_disparity(max_disparity, ref_strip.shape[-1])
        ref = self.embed_lines(ref_strip, ref_side)
        pos = self.embed_lines(pos_strip, pos_side)
        return self.similarity(ref, pos, max_disparity)

    def embed_lines(self, strip: torch.Tensor, side: str = "left") -> torch.Tensor:
        """Descriptors of the centre row of strips: ``(B, C, h, W)`` -> ``(B, F, W)``.

        ``h`` must be at least the receptive field; the centre row of the output is returned.
        """
        feats = self.embed(strip, side, pad_height=False)
        return feats[:, :, feats.shape[2] // 2]

    def cost_volume(self, left: torch.Tensor, right: torch.Tensor, max_disparity: int) -> torch.Tensor:
        """Similarity volume of whole images, each image embedded once.

        Args:
            left, right: ``(B, C, H, W)``.
            max_disparity: D, ``0 <= D < W``.

        Returns:
            ``(B, D+1, H, W)`` with ``[b, d, y, x] = S(left(y, x), right(y, x - d))``, ``-inf`` where ``x < d``.
        """
        self._check_image(left, "left", 1)
        self._check_image(right, "right", 1)
        if left.shape != right.shape:
            raise ValueError(f"left and right images differ: {tuple(left.shape)} vs {tuple(right.shape)}")
        batch, _, height, width = left.shape
        check_max_disparity(max_disparity, width)
        fl = self.embed(left, "left")
        fr = self.embed(right, "right")
        feats = fl.shape[1]
        lines_l = fl.permute(0, 2, 1, 3).reshape(batch * height, feats, width)
        lines_r = fr.permute(0, 2, 1, 3).reshape(batch * height, feats, width)
        band = self.similarity(lines_l, lines_r, max_disparity)  # (B*H, W, D+1)
        return band.reshape(batch, height, width, max_disparity + 1).permute(0, 3, 1, 2)
