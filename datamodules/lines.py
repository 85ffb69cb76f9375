"""Datasets over stereo pairs: random blocks of line triplets for training, whole pairs for evaluation."""

from __future__ import annotations

from collections import OrderedDict
from collections.abc import Sequence

import numpy as np
import torch
from torch.utils.data import Dataset

from .pairs import DataError, StereoPair, normalize_image

__all__ = [
    "LineTripletDataset",
    "PairDataset",
    "pair_to_sample",
    "check_blocks",
    "line_groups",
    "batch_lines",
    "pair_probabilities",
]


def _normalised(pair: StereoPair) -> tuple[np.ndarray, np.ndarray]:
    return normalize_image(pair.left), normalize_image(pair.right)


class _Decoded:
    """What a worker keeps of one pair: normalised images and the GT rows' sources."""

    __slots__ = ("left", "right", "disparity", "valid")

    def __init__(self, pair: StereoPair) -> None:
        self.left, self.right = _normalised(pair)
        self.disparity = None if pair.disparity is None else pair.disparity.astype(np.float32, copy=False)
        self.valid = pair.valid


def check_blocks(pairs: Sequence, strip_height: int, block_height: int) -> None:
    """Raise ``ValueError`` naming the value and the first pair too short for blocks of ``block_height`` lines.

    A block of ``k`` lines is one strip of ``k + h - 1`` rows; its negative block must lie more than
    ``h // 2`` rows away inside the image, which needs a height of at least ``2 h + k - 1``.
    """
    if isinstance(block_height, bool) or not isinstance(block_height, int) or block_height < 1:
        raise DataError(f"block_height must be an int >= 1 (lines per block), got {block_height!r}")
    need = 2 * strip_height + block_height - 1
    for pair in pairs:
        if pair.shape[1] < strip_height:
            raise DataError(
                f"{pair.name}: width {pair.shape[1]} is smaller than the metric's receptive field {strip_height}"
            )
        if pair.shape[0] < need:
            what = f"blocks of {block_height} lines" if block_height > 1 else "single lines"
            raise DataError(
                f"{pair.name}: height {pair.shape[0]} is too small for {what} with strips of {strip_height} rows "
                f"(need at least {need} rows: 2 x strip_height + block_height - 1); lower block_height"
            )


def line_groups(batch: dict | list) -> list[dict]:
    """The per-pair groups of a training batch: a :class:`LineTripletDataset` item is a list of them; a
    single group dict (one pair, as built by hand) is accepted as a list of one."""
    return list(batch) if isinstance(batch, (list, tuple)) else [batch]


def batch_lines(batch: dict | list) -> int:
    """Reference lines in a training batch (every group's ``rows``)."""
    return sum(int(group["rows"].numel()) for group in line_groups(batch))


class LineTripletDataset(Dataset):
    """Each item is one batch of line triplets: a list of groups, each group blocks of lines of one pair.

    A block is ``k = block_height`` consecutive rows, cut as one strip of ``k + h - 1`` rows, so that a
    metric embeds it once and gets ``k`` lines (each row's convolutions computed once instead of ``h``
    times). A batch has ``lines_per_batch / k`` blocks, spread over ``pairs_per_batch`` draws; each draw
    takes a pair (uniformly, or by ``pair_weights``) and its blocks' places at random, and the draws of one
    pair are merged into one group (so a batch has at most ``pairs_per_batch`` groups, one per pair). The negative block
    of a block is as tall and lies more than ``h // 2`` rows away in the same right image. With ``k = 1``
    and one pair per batch an item is exactly the batch of one pair's single-line strips.

    Item ``k`` of epoch ``e`` is drawn with a generator seeded by ``(seed, e, k)``, so a batch is the same
    whatever the worker, the process or a resume.

    Keys of a group (``G`` blocks, ``n = G k`` lines, block-major: line ``g k + i`` is row ``i`` of block ``g``):
        ``reference`` ``(G, 1, k + h - 1, W)``: left-image strips, block ``g`` covering rows
        ``rows[g k] - h // 2 ... rows[g k + k - 1] + h // 2``;
        ``positive`` ``(G, 1, k + h - 1, W)``: the same rows of the right image;
        ``negative`` ``(G, 1, k + h - 1, W)``: a right-image block whose rows are each more than ``h // 2``
        rows from the reference's;
        ``rows`` ``(n,)``: the lines' rows; ``max_disparity`` ``()`` int64; ``pair_index`` ``()`` int64;
        with GT also ``disparity`` ``(n, W)`` (0 invalid) and ``valid`` ``(n, W)`` bool of the lines' rows.

    Args:
        pairs: the training pairs.
        strip_height: h, rows of context per line (the metric's receptive field, odd).
        lines_per_batch: N, a multiple of ``block_height``.
        batches_per_epoch: items per epoch.
        seed: base seed.
        cache_size: decoded pairs kept per worker process (least recently used dropped); None keeps all.
            Pairs may be :class:`~datamodules.pairs.LazyStereoPair`, decoded on first use.
        block_height: k, lines per block (>= 1).
        pairs_per_batch: pair draws per batch (each group of blocks draws its pair and places), at most the
            number of blocks; None draws one per block, up to 8. Draws of the same pair are merged into one group.
        pair_weights: sampling weight of each pair (None: uniform); non-negative, not all zero.
    """

    def __init__(
        self,
        pairs: Sequence[StereoPair],
        strip_height: int,
        lines_per_batch: int,
        batches_per_epoch: int,
        seed: int = 0,
        cache_size: int | None = 256,
        block_height: int = 1,
        pairs_per_batch: int | None = 1,
        pair_weights: Sequence[float] | None = None,
    ) -> None:
        if not pairs:
            raise DataError("LineTripletDataset needs at least one pair")
        if strip_height < 1 or strip_height % 2 != 1:
            raise DataError(f"strip_height must be odd and >= 1, got {strip_height}")
        if lines_per_batch < 1 or batches_per_epoch < 1:
            raise DataError(
                f"lines_per_batch and batches_per_epoch must be >= 1, got {lines_per_batch}, {batches_per_epoch}"
            )
        check_blocks(pairs, strip_height, block_height)
        if lines_per_batch % block_height:
            raise DataError(f"lines_per_batch {lines_per_batch} is not a multiple of block_height {block_height}")
        blocks = lines_per_batch // block_height
        if pairs_per_batch is None:
            pairs_per_batch = min(8, blocks)
        if (
            isinstance(pairs_per_batch, bool)
            or not isinstance(pairs_per_batch, int)
            or not 1 <= pairs_per_batch <= blocks
        ):
            raise DataError(
                f"pairs_per_batch must be an int in [1, {blocks}] (the blocks per batch: lines_per_batch "
                f"{lines_per_batch} / block_height {block_height}), got {pairs_per_batch!r}"
            )
        self.pairs = list(pairs)
        self.pair_probabilities = None if pair_weights is None else pair_probabilities(pair_weights, len(self.pairs))
        self.strip_height = strip_height
        self.lines_per_batch = lines_per_batch
        self.batches_per_epoch = batches_per_epoch
        self.block_height = block_height
        self.pairs_per_batch = pairs_per_batch
        self.seed = seed
        self.epoch = 0
        if cache_size is not None and cache_size < 1:
            raise DataError(f"cache_size must be >= 1 or None, got {cache_size}")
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

    def _group(self, rng: np.random.Generator, blocks: int) -> dict[str, torch.Tensor]:
        """``blocks`` blocks of one randomly drawn pair (the draws of the single-line batches when k = 1)."""
        if self.pair_probabilities is None:
            index = int(rng.integers(len(self.pairs)))
        else:
            index = int(rng.choice(len(self.pairs), p=self.pair_probabilities))
        pair = self.pairs[index]
        decoded = self._decoded(index)
        left, right = decoded.left, decoded.right
        height = left.shape[0]
        half, k = self.strip_height // 2, self.block_height
        # a block's first line lies in [half, height - half - k]: `span` places
        span = height - 2 * half - k + 1
        starts = rng.integers(half, half + span, size=blocks)
        # negative block: a cyclic shift of the start among the `span` places by an offset in
        # [half + 1, span - half - 1], so that it lies more than `half` rows away either way
        offsets = rng.integers(half + 1, span - half, size=blocks)
        neg_starts = half + (starts - half + offsets) % span
        window = np.arange(-half, k + half)
        rows = (starts[:, None] + np.arange(k)).reshape(-1)
        group = {
            # fancy indexing already copies: (G, k + h - 1, W) -> (G, 1, k + h - 1, W) stays contiguous
            "reference": torch.from_numpy(left[starts[:, None] + window][:, None]),
            "positive": torch.from_numpy(right[starts[:, None] + window][:, None]),
            "negative": torch.from_numpy(right[neg_starts[:, None] + window][:, None]),
            "rows": torch.from_numpy(rows.astype(np.int64)),
            "max_disparity": torch.tensor(pair.max_disparity, dtype=torch.int64),
            "pair_index": torch.tensor(index, dtype=torch.int64),
        }
        if decoded.disparity is not None:
            group["disparity"] = torch.from_numpy(decoded.disparity[rows])
            group["valid"] = torch.from_numpy(decoded.valid[rows])
        return group

    def __getitem__(self, key: int | tuple[int, int]) -> list[dict[str, torch.Tensor]]:
        """Batch ``key``: an index ``k`` of the current epoch, or an ``(epoch, k)`` pair (the sampler's keys,
        which carry the epoch into worker processes)."""
        epoch, k = key if isinstance(key, tuple) else (self.epoch, key)
        if not 0 <= k < self.batches_per_epoch:
            raise IndexError(k)
        rng = np.random.default_rng([self.seed, epoch, k])
        blocks, groups = self.lines_per_batch // self.block_height, self.pairs_per_batch
        sizes = [blocks // groups + (g < blocks % groups) for g in range(groups)]
        return merge_same_pair([self._group(rng, size) for size in sizes])


def merge_same_pair(groups: list[dict]) -> list[dict]:
    """Groups that drew the same pair become one (their blocks side by side, in draw order), so that a
    metric embeds a pair's blocks in one call; the first group's position is kept."""
    merged: dict[int, list[dict]] = {}
    for group in groups:
        merged.setdefault(int(group["pair_index"]), []).append(group)
    out = []
    for same in merged.values():
        if len(same) == 1:
            out.append(same[0])
            continue
        first = same[0]
        out.append({key: torch.cat([g[key] for g in same]) if first[key].dim() else first[key] for key in first})
    return out


def pair_probabilities(weights: Sequence[float], count: int) -> np.ndarray:
    """Sampling probabilities ``(count,)`` from non-negative weights; ``ValueError`` naming the fault."""
    w = np.asarray(list(weights), dtype=np.float64)
    if w.shape != (count,):
        raise DataError(f"pair_weights: expected {count} weights (one per pair), got {w.size}")
    if not np.all(np.isfinite(w)) or np.any(w < 0):
        raise DataError(f"pair_weights must be finite and >= 0, got {w.tolist()}")
    if w.sum() <= 0:
        raise DataError("pair_weights are all zero: no pair could be drawn")
    return w / w.sum()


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
