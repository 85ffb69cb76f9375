"""Datasets over stereo pairs: random line triplets for training, whole pairs for evaluation."""

from __future__ import annotations

from collections import OrderedDict
from typing import Sequence

import numpy as np
import torch
from torch.utils.data import Dataset

from .pairs import StereoPair, normalize_image

__all__ = ["LineTripletDataset", "PairDataset", "pair_to_sample"]


def _normalised(pair: StereoPair) -> tuple[np.ndarray, np.ndarray]:
    return normalize_image(pair.left), normalize_image(pair.right)


class _Decoded:
    """What a worker keeps of one pair: normalised images and the GT rows' sources."""

    __slots__ = ("left", "right", "disparity", "valid")

    def __init__(self, pair: StereoPair) -> None:
        self.left, self.right = _normalised(pair)
        self.disparity = None if pair.disparity is None else pair.disparity.astype(np.float32, copy=False)
        self.valid = pair.valid


class LineTripletDataset(Dataset):
    """Each item is one batch of line triplets, all from one pair (images differ in size).

    Item ``k`` of epoch ``e`` is drawn with a generator seeded by ``(seed, e, k)``, so a batch is the same
    whatever the worker, the process or a resume.

    Keys of an item:
        ``reference`` ``(N, 1, h, W)``: strips of the left image centred on rows ``rows``;
        ``positive`` ``(N, 1, h, W)``: the same rows of the right image;
        ``negative`` ``(N, 1, h, W)``: other rows of the right image, more than ``h // 2`` rows away;
        ``rows`` ``(N,)``; ``max_disparity`` ``()`` int64; ``pair_index`` ``()`` int64;
        with GT also ``disparity`` ``(N, W)`` (0 invalid) and ``valid`` ``(N, W)`` bool of the centre rows.

    Args:
        pairs: the training pairs.
        strip_height: h, rows per strip (the metric's receptive field, odd).
        lines_per_batch: N.
        batches_per_epoch: items per epoch.
        seed: base seed.
        cache_size: decoded pairs kept per worker process (least recently used dropped); None keeps all.
            Pairs may be :class:`~datamodules.pairs.LazyStereoPair`, decoded on first use.
    """

    def __init__(
        self,
        pairs: Sequence[StereoPair],
        strip_height: int,
        lines_per_batch: int,
        batches_per_epoch: int,
        seed: int = 0,
        cache_size: int | None = 256,
    ) -> None:
        if not pairs:
            raise ValueError("LineTripletDataset needs at least one pair")
        if strip_height < 1 or strip_height % 2 != 1:
            raise ValueError(f"strip_height must be odd and >= 1, got {strip_height}")
        if lines_per_batch < 1 or batches_per_epoch < 1:
            raise ValueError(
                f"lines_per_batch and batches_per_epoch must be >= 1, got {lines_per_batch}, {batches_per_epoch}"
            )
        for pair in pairs:
            # a negative row needs room: more than h // 2 rows from the reference, inside the image
            if pair.shape[0] < 2 * strip_height:
                raise ValueError(
                    f"{pair.name}: height {pair.shape[0]} is too small for strips of {strip_height} rows "
                    f"(need at least {2 * strip_height})"
                )
        self.pairs = list(pairs)
        self.strip_height = strip_height
        self.lines_per_batch = lines_per_batch
        self.batches_per_epoch = batches_per_epoch
        self.seed = seed
        self.epoch = 0
        if cache_size is not None and cache_size < 1:
            raise ValueError(f"cache_size must be >= 1 or None, got {cache_size}")
        self.cache_size = cache_size
        self._cache: OrderedDict[int, _Decoded] = OrderedDict()

    def set_epoch(self, epoch: int) -> None:
        self.epoch = epoch

    def __len__(self) -> int:
        return self.batches_per_epoch

    def _decoded(self, index: int) -> _Decoded:
        # decoded, normalised images are cached per worker process (each worker holds its own copy)
        if index in self._cache:
            self._cache.move_to_end(index)
        else:
            self._cache[index] = _Decoded(self.pairs[index].load())
            if self.cache_size is not None and len(self._cache) > self.cache_size:
                self._cache.popitem(last=False)
        return self._cache[index]

    def _images(self, index: int) -> tuple[np.ndarray, np.ndarray]:
        decoded = self._decoded(index)
        return decoded.left, decoded.right

    def __getitem__(self, k: int) -> dict[str, torch.Tensor]:
        if not 0 <= k < self.batches_per_epoch:
            raise IndexError(k)
        rng = np.random.default_rng([self.seed, self.epoch, k])
        index = int(rng.integers(len(self.pairs)))
        pair = self.pairs[index]
        decoded = self._decoded(index)
        left, right = decoded.left, decoded.right
        height = left.shape[0]
        half = self.strip_height // 2
        rows = rng.integers(half, height - half, size=self.lines_per_batch)
        # negative row: a cyclic shift of the reference row among the `span` valid centre rows by an offset
        # in [half + 1, span - half - 1], so that it lies more than `half` rows away either way
        span = height - 2 * half
        offsets = rng.integers(half + 1, span - half, size=self.lines_per_batch)
        neg_rows = half + (rows - half + offsets) % span
        window = np.arange(-half, half + 1)
        item = {
            # fancy indexing already copies: (N, h, W) -> (N, 1, h, W) stays contiguous
            "reference": torch.from_numpy(left[rows[:, None] + window][:, None]),
            "positive": torch.from_numpy(right[rows[:, None] + window][:, None]),
            "negative": torch.from_numpy(right[neg_rows[:, None] + window][:, None]),
            "rows": torch.from_numpy(rows.astype(np.int64)),
            "max_disparity": torch.tensor(pair.max_disparity, dtype=torch.int64),
            "pair_index": torch.tensor(index, dtype=torch.int64),
        }
        if decoded.disparity is not None:
            item["disparity"] = torch.from_numpy(decoded.disparity[rows])
            item["valid"] = torch.from_numpy(decoded.valid[rows])
        return item


def pair_to_sample(pair: StereoPair) -> dict:
    """A whole pair as tensors: ``left``/``right`` ``(1, H, W)`` normalised; GT keys where present.

    ``pair`` may be lazy: it is decoded here (in the loader's worker).
    """
    pair = pair.load()
    left, right = _normalised(pair)
    sample = {
        "name": pair.name,
        "left": torch.from_numpy(left)[None],
        "right": torch.from_numpy(right)[None],
        "max_disparity": torch.tensor(pair.max_disparity, dtype=torch.int64),
    }
    if pair.has_gt:
        sample["disparity"] = torch.from_numpy(pair.disparity.astype(np.float32))
        sample["valid"] = torch.from_numpy(pair.valid)
        sample["nonocc"] = torch.from_numpy(pair.nonocc & pair.valid)
    return sample


class PairDataset(Dataset):
    """Whole pairs for validation, test and prediction (use ``batch_size=1``: sizes differ)."""

    def __init__(self, pairs: Sequence[StereoPair]) -> None:
        self.pairs = list(pairs)

    def __len__(self) -> int:
        return len(self.pairs)

    def __getitem__(self, k: int) -> dict:
        return pair_to_sample(self.pairs[k])
