"""The LightningDataModule every dataset shares: line triplets for training, whole pairs for evaluation."""

from __future__ import annotations

import logging
import queue
import threading
from collections.abc import Collection, Iterable, Iterator

import lightning as L
from torch.utils.data import DataLoader

from .lightning_compat import epoch_batches_done
from .lines import LineTripletDataset, PairDataset, check_blocks
from .pairs import DataError, StereoPair, check_max_disparity
from .sampling import LineBatchSampler

__all__ = ["StereoDataModule", "summarize_pairs", "prefetched", "PrefetchingLoader"]

log = logging.getLogger(__name__)


def summarize_pairs(pairs: list, shown: int = 8) -> str:
    """``"3 pair(s): kitti2015/training x2 (000000_10, 000001_10); kitti2015/testing x1 (000000_10)"``."""
    groups: dict[str, list[str]] = {}
    for pair in pairs:
        group, _, leaf = pair.name.rpartition("/")
        groups.setdefault(group, []).append(leaf)
    parts = []
    for group, leaves in groups.items():
        listed = ", ".join(leaves[:shown]) + (f", ... ({len(leaves) - shown} more)" if len(leaves) > shown else "")
        parts.append(f"{group or '.'} x{len(leaves)} ({listed})")
    return f"{len(pairs)} pair(s): " + "; ".join(parts)


def prefetched(items: Iterable, depth: int = 1) -> Iterator:
    """``items`` in order, the next ``depth`` of them loaded in a thread while the current one is used.

    Decoding images and normalising them release the GIL, as do torch's kernels, so the next pair of a folder
    loads while the current one computes. An error raised while loading an item is raised here, at that
    item's turn; stopping early (``break``, an exception in the loop) lets the thread go.
    """
    ready: queue.Queue = queue.Queue()
    slots = threading.Semaphore(depth)
    stop = threading.Event()
    end = object()

    def load() -> None:
        source = iter(items)
        while True:
            while not slots.acquire(timeout=0.1):  # at most `depth` items loaded and not yet used
                if stop.is_set():
                    return
            if stop.is_set():
                return
            try:
                ready.put((next(source), None))
            except StopIteration:
                ready.put((end, None))
                return
            except BaseException as err:  # noqa: BLE001 - handed to the consumer, raised at its turn
                ready.put((end, err))
                return

    thread = threading.Thread(target=load, name="ssdm-prefetch", daemon=True)
    thread.start()
    try:
        while True:
            item, err = ready.get()
            if err is not None:
                raise err
            if item is end:
                return
            slots.release()
            yield item
    finally:
        stop.set()


class PrefetchingLoader(DataLoader):
    """A DataLoader that, without worker processes, loads the next batch in a thread (:func:`prefetched`)."""

    def __iter__(self) -> Iterator:
        batches = super().__iter__()
        return batches if self.num_workers > 0 else prefetched(batches)


def _positive_int(name: str, value: object) -> None:
    if isinstance(value, bool) or not isinstance(value, int) or value < 1:
        raise DataError(f"{name} must be an int >= 1, got {value!r}")


def check_settings(lines_per_batch: int, batches_per_epoch: int, max_disparity: int | None, block_height: int) -> None:
    """Raise :class:`DataError` naming the first setting out of range (before any file is read)."""
    _positive_int("lines_per_batch", lines_per_batch)
    _positive_int("batches_per_epoch", batches_per_epoch)
    _positive_int("block_height", block_height)
    if max_disparity is not None:
        check_max_disparity(max_disparity)
    if lines_per_batch % block_height:
        raise DataError(f"lines_per_batch {lines_per_batch} is not a multiple of block_height {block_height}")


def _first(batch: list) -> dict:
    """Collate for whole pairs: batch size 1, tensors get a batch dimension, names stay a list."""
    (sample,) = batch
    return {k: ([v] if isinstance(v, str) else v[None]) for k, v in sample.items()}


class StereoDataModule(L.LightningDataModule):
    """Base class. Subclasses implement :meth:`load_pairs` (reading files in ``setup``, never in ``__init__``).

    Args:
        strip_height: rows per training strip; must equal the metric's receptive field (9 for mccnn_fst
            KITTI, 11 for Middlebury).
        lines_per_batch: line triplets per training batch (a multiple of ``block_height``).
        batches_per_epoch: training batches per epoch.
        max_disparity: overrides the dataset's disparity range where set.
        num_workers: data-loading worker processes.
        seed: seeds the line sampler (batches are a function of seed, epoch and index).
        block_height: consecutive lines per block, each block embedded once as one strip of
            ``block_height + strip_height - 1`` rows (1: every line its own strip).
        pairs_per_batch: pair draws per batch (each draws a pair and places for its blocks; draws of one pair
            are merged); None: one per block, up to 8.

    The defaults, blocks of 4 lines from 8 places (32 lines; ``pairs_per_batch`` None is one place per block,
    up to 8, so fewer lines a batch take fewer places), are what every experiment trains on: as much learned per
    line as single lines at several times the lines per second, so at equal time better on every set
    (``benchmarks/learning_curves.py``, docs/speed.md). ``block_height=1, pairs_per_batch=1`` gives the paper's
    single lines.
    """

    def __init__(
        self,
        strip_height: int = 9,
        lines_per_batch: int = 32,
        batches_per_epoch: int = 100,
        max_disparity: int | None = None,
        num_workers: int = 0,
        seed: int = 0,
        block_height: int = 4,
        pairs_per_batch: int | None = None,
    ) -> None:
        super().__init__()
        check_settings(lines_per_batch, batches_per_epoch, max_disparity, block_height)
        self.strip_height = strip_height
        self.lines_per_batch = lines_per_batch
        self.batches_per_epoch = batches_per_epoch
        self.max_disparity = max_disparity
        self.num_workers = num_workers
        self.seed = seed
        self.block_height = block_height
        self.pairs_per_batch = pairs_per_batch
        self._pairs: dict[str, list[StereoPair]] = {}

    # -- to implement -------------------------------------------------------------------------------
    def load_pairs(self, split: str) -> list[StereoPair]:
        """The pairs of ``split`` in ``{"train", "val", "test", "predict"}``; raise when files are missing."""
        raise NotImplementedError

    # -- shared -------------------------------------------------------------------------------------
    def pairs(self, split: str) -> list[StereoPair]:
        if split not in self._pairs:
            pairs = self.load_pairs(split)
            if self.max_disparity is not None:
                for pair in pairs:
                    pair.max_disparity = check_max_disparity(self.max_disparity, pair.shape[1], pair.name)
            self._pairs[split] = pairs
            log.info("%s %s: %s", type(self).__name__, split, summarize_pairs(pairs))
            log.debug("%s %s pairs: %s", type(self).__name__, split, ", ".join(p.name for p in pairs))
        return self._pairs[split]

    def leave_out(self, split: str, names: Collection[str]) -> list[StereoPair]:
        """Drop the pairs named in ``names`` from ``split`` for the rest of this run (a resumed prediction
        leaves out the pairs it has written); returns the pairs left."""
        names = set(names)
        self._pairs[split] = [pair for pair in self.pairs(split) if pair.name not in names]
        return self._pairs[split]

    def setup(self, stage: str | None = None) -> None:
        splits = {"fit": ("train", "val"), "validate": ("val",), "test": ("test",), "predict": ("predict",)}
        for split in splits.get(stage or "fit", ("train", "val")):
            self.pairs(split)
        if (stage or "fit") == "fit":
            # blocks that do not fit a pair fail here, naming it, before any training step
            check_blocks(self.pairs("train"), self.strip_height, self.block_height)
            self.train_dataset()

    def train_dataset(self) -> LineTripletDataset:
        return LineTripletDataset(
            self.pairs("train"),
            self.strip_height,
            self.lines_per_batch,
            self.batches_per_epoch,
            self.seed,
            block_height=self.block_height,
            pairs_per_batch=self.pairs_per_batch,
            pair_weights=self.pair_weights(),
        )

    def pair_weights(self) -> list[float] | None:
        """Sampling weight of each training pair (None: uniform); a mixture of datasets overrides it."""
        return None

    def train_sampler(self) -> LineBatchSampler:
        """Batch keys for this process; resumes mid-epoch where a restored Lightning loop left off."""
        trainer = self.trainer
        rank, world = (trainer.global_rank, trainer.world_size) if trainer is not None else (0, 1)
        sampler = LineBatchSampler(self.batches_per_epoch, rank, world)
        if trainer is not None:
            sampler.set_epoch(trainer.current_epoch)
            restarting, done = epoch_batches_done(trainer)
            if restarting and done < sampler.num_samples:
                # batches of this epoch already trained before the checkpoint ("ready" counts the one whose
                # on_train_batch_end saved it; "completed" is incremented only after that hook)
                sampler.resume_at(done)
            elif restarting:
                # a checkpoint of an epoch's last batch: Lightning goes on with the next epoch, from its first
                # batch, without setting the sampler's epoch (it would replay this epoch's keys)
                sampler.set_epoch(trainer.current_epoch + 1)
        return sampler

    def train_dataloader(self) -> DataLoader:
        # batch_size=None: each item already is a batch (groups of line blocks); the sampler serves
        # (epoch, k) keys, so batches do not depend on workers, processes or restarts
        return DataLoader(
            self.train_dataset(), batch_size=None, sampler=self.train_sampler(), num_workers=self.num_workers
        )

    def _pair_loader(self, split: str) -> DataLoader:
        return DataLoader(PairDataset(self.pairs(split)), batch_size=1, collate_fn=_first, num_workers=self.num_workers)

    def val_dataloader(self) -> DataLoader:
        return self._pair_loader("val")

    def test_dataloader(self) -> DataLoader:
        return self._pair_loader("test")

    def predict_dataloader(self) -> DataLoader:
        # the next pair loads while the current one computes (ssdm predict over a folder)
        return PrefetchingLoader(
            PairDataset(self.pairs("predict")), batch_size=1, collate_fn=_first, num_workers=self.num_workers
        )
