"""Synthetic random-texture stereo pairs with exact ground truth: a data-free smoke test of a set-up."""

from __future__ import annotations

from typing import Any

import numpy as np

from .base import StereoDataModule
from .pairs import DataError, StereoPair, check_max_disparity

__all__ = ["make_synthetic_pair", "SyntheticDataModule"]


def _check_scene_disparity(max_disparity: int, width: int) -> None:
    """The generator's own bound, tighter than :func:`~datamodules.pairs.check_max_disparity`'s: a scene needs
    two disparity layers (>= 2) and room for the nearer rectangle's shift (< width // 2)."""
    if check_max_disparity(max_disparity) < 2 or max_disparity >= width // 2:
        raise DataError(f"max_disparity must be in [2, width // 2 = {width // 2}), got {max_disparity}")


def make_synthetic_pair(height: int, width: int, max_disparity: int, seed: int, name: str = "synthetic") -> StereoPair:
    """A textured left image and the right image it implies under a layered disparity map.

    The scene is a background plane and a nearer rectangle; the right image is drawn from the left by
    ``R(y, x - d(y, x)) = L(y, x)``, nearer layers last, so occlusions are real. Pixels of the left image that
    are hidden in the right one are marked occluded (``nonocc`` False). Texture is smoothed noise in [0, 255].
    """
    _check_scene_disparity(max_disparity, width)
    rng = np.random.default_rng(seed)
    # texture wider than the image so that the right view has content at its left border too
    tex = rng.uniform(0, 255, size=(height, width + max_disparity)).astype(np.float32)
    tex = (tex + np.roll(tex, 1, 1) + np.roll(tex, 1, 0)) / 3.0
    background = int(rng.integers(1, max_disparity // 2 + 1))
    foreground = int(rng.integers(max_disparity // 2 + 1, max_disparity + 1))
    disparity = np.full((height, width), background, dtype=np.float32)
    y0, y1 = sorted(rng.integers(0, height, size=2))
    x0, x1 = sorted(rng.integers(max_disparity, width, size=2))
    y1, x1 = max(y1, y0 + height // 4), max(x1, x0 + width // 4)
    disparity[y0:y1, x0:x1] = foreground
    left = tex[:, max_disparity:].copy()
    right = np.zeros_like(left)
    owner = np.full((height, width), -1.0, dtype=np.float32)  # disparity of the layer drawn at each right pixel
    ys, xs = np.mgrid[0:height, 0:width]
    for layer in (background, foreground):
        sel = disparity == layer
        xr = xs[sel] - layer
        keep = xr >= 0
        right[ys[sel][keep], xr[keep]] = left[sel][keep]
        owner[ys[sel][keep], xr[keep]] = layer
    # the right border that no left pixel maps to: texture continues there
    hole = owner < 0
    right[hole] = tex[:, max_disparity:][hole]
    xr = np.clip(xs - disparity.astype(np.int64), 0, width - 1)
    visible = (xs - disparity >= 0) & (owner[ys, xr] == disparity)
    valid = np.ones((height, width), dtype=bool)
    return StereoPair(name, left, right, max_disparity, disparity, valid, visible & valid)


class SyntheticDataModule(StereoDataModule):
    """``num_pairs`` synthetic pairs for training and the same pairs for validation and test.

    Args:
        height, width: image size.
        num_pairs: pairs generated from ``seed``.
        max_disparity: disparity range (the scene uses all of it).

    See :class:`StereoDataModule` for the rest.
    """

    def __init__(
        self,
        height: int = 48,
        width: int = 96,
        num_pairs: int = 2,
        lines_per_batch: int = 8,
        batches_per_epoch: int = 4,
        max_disparity: int | None = 16,
        block_height: int = 1,
        pairs_per_batch: int | None = 1,
        **kwargs: Any,
    ) -> None:
        # the scene's range is kept as its own: the base's max_disparity stays None (each pair carries its own);
        # batches of 8 single lines, as small as a test wants (the base's blocks need 32 lines a batch)
        super().__init__(
            lines_per_batch=lines_per_batch,
            batches_per_epoch=batches_per_epoch,
            block_height=block_height,
            pairs_per_batch=pairs_per_batch,
            **kwargs,
        )
        self.height = height
        self.width = width
        self.num_pairs = num_pairs
        self.scene_max_disparity = 16 if max_disparity is None else max_disparity
        _check_scene_disparity(self.scene_max_disparity, width)

    def load_pairs(self, split: str) -> list[StereoPair]:
        return [
            make_synthetic_pair(
                self.height, self.width, self.scene_max_disparity, self.seed * 1000 + k, f"synthetic/{k:03d}"
            )
            for k in range(self.num_pairs)
        ]
