"""A mixture of datamodules: train on the lines of several datasets, each with its weight; evaluate on others.

    data:
      class_path: datamodules.MixtureDataModule
      init_args:
        root: /data                      # relative member roots are read under it
        train:
          - class_path: datamodules.StereoFolderDataModule
            init_args: {root: kitti_object, left: "image_2/*.jpg", right: "image_3/*.jpg", max_disparity: 228}
          - class_path: datamodules.StereoFolderDataModule
            init_args: {root: libelas_urban, left: "*_left.pgm", right: "*_right.pgm", max_disparity: 228}
        weights: [3, 1]
        evaluate:
          - class_path: datamodules.Kitti2012DataModule
            init_args: {root: kitti2012}

Training pairs are every ``train`` member's training pairs; a member's weight is its share of the pairs the
batches draw (within a member, pairs are equally likely), so a small set is not drowned by a large one.
Validation, test and prediction pairs are the ``evaluate`` members' (without ``evaluate``, the train
members' own). ``setup`` reports every test image that is also a training image (same file, or the same
picture re-encoded), so that a table never mixes seen and unseen images silently.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from .base import StereoDataModule
from .pairs import DataError, StereoPair

__all__ = ["MixtureDataModule", "shared_images", "shared_indices", "thumbnail"]

log = logging.getLogger(__name__)


def _describe(member: StereoDataModule) -> str:
    root = getattr(member, "root", None)
    return f"{type(member).__name__}" + (f" (root {str(root)!r})" if root is not None else "")


def thumbnail(image: np.ndarray, size: tuple[int, int] = (24, 8)) -> np.ndarray:
    """A tiny zero-mean, unit-norm picture of a gray image: equal pictures re-encoded (JPEG vs PNG, colour vs
    gray) give nearly the same thumbnail, different scenes do not."""
    import cv2

    small = cv2.resize(np.asarray(image, dtype=np.float32), size, interpolation=cv2.INTER_AREA).ravel()
    small = small - small.mean()
    return small / max(float(np.linalg.norm(small)), 1e-6)


def shared_indices(
    train: Sequence, test: Sequence, similarity: float = 0.995, every: bool = False
) -> list[tuple[int, int]]:
    """``(test index, training index)`` of every test pair whose left image is also a training pair's: the
    same file, or a thumbnail correlation above ``similarity`` (the same picture stored differently, or
    the same scene under another exposure). One training pair per test pair (the same file, else the
    closest), or with ``every`` all of them. Indices, because pair names repeat across members.

    Images are decoded (lazy pairs included); meant for evaluation sets of a few hundred pairs.
    """
    files: dict[str, list[int]] = {}
    for k, pair in enumerate(train):
        for path in getattr(pair, "files", ())[:2]:
            files.setdefault(str(Path(path).resolve()), []).append(k)
    found = []
    thumbs = None
    for t, pair in enumerate(test):
        same = [k for p in getattr(pair, "files", ())[:2] for k in files.get(str(Path(p).resolve()), [])]
        matches = list(dict.fromkeys(same))
        if every or not matches:
            if thumbs is None:
                thumbs = np.stack([thumbnail(p.load().left) for p in train]) if len(train) else np.zeros((0, 192))
            if len(thumbs):
                scores = thumbs @ thumbnail(pair.load().left)
                matches += [int(k) for k in np.argsort(-scores) if scores[k] > similarity and int(k) not in matches]
        found += [(t, k) for k in (matches if every else matches[:1])]
    return found


def shared_images(
    train: Sequence, test: Sequence, similarity: float = 0.995, every: bool = False
) -> list[tuple[str, str]]:
    """``(test pair, training pair)`` names of :func:`shared_indices`."""
    return [(test[t].name, train[k].name) for t, k in shared_indices(train, test, similarity, every)]


class MixtureDataModule(StereoDataModule):
    """Training lines from several datamodules, drawn with their weights; evaluation on other datamodules.

    Args:
        train: the datamodules whose training pairs train (each must have at least one).
        weights: one non-negative weight per ``train`` member, not all zero (None: equal weights).
        evaluate: the datamodules whose validation / test / predict pairs evaluate (None: the train members').
        root: a folder that members' relative ``root`` paths are read under (None: as given).
        strip_height, lines_per_batch, batches_per_epoch, num_workers, seed, block_height, pairs_per_batch: as
            :class:`~datamodules.base.StereoDataModule`, for the mixture's batches (the members' own are unused).
        max_disparity: overrides every pair's range where set (else each member's own).
        drop_shared: leave out of training every pair showing an evaluation image (reported in ``dropped``);
            otherwise such pairs train and are reported in ``shared``.
    """

    def __init__(
        self,
        train: list[StereoDataModule],
        weights: list[float] | None = None,
        evaluate: list[StereoDataModule] | None = None,
        root: str | None = None,
        drop_shared: bool = False,
        **kwargs: Any,
    ) -> None:
        super().__init__(**kwargs)
        if not train:
            raise DataError("MixtureDataModule: train needs at least one datamodule")
        for k, member in enumerate([*train, *(evaluate or [])]):
            if not isinstance(member, StereoDataModule):
                raise TypeError(f"MixtureDataModule: member {k} is a {type(member).__name__}, not a StereoDataModule")
        if weights is not None:
            if len(weights) != len(train):
                raise DataError(f"MixtureDataModule: {len(weights)} weight(s) for {len(train)} train member(s)")
            for k, w in enumerate(weights):
                if isinstance(w, bool) or not isinstance(w, (int, float)) or not math.isfinite(w) or w < 0:
                    raise DataError(
                        f"MixtureDataModule: weight {w!r} of member {k} ({_describe(train[k])}) "
                        "must be a finite number >= 0"
                    )
            if not any(w > 0 for w in weights):
                raise DataError(f"MixtureDataModule: every weight is zero ({list(weights)}): no pair could be drawn")
        self.train = list(train)
        self.weights = None if weights is None else [float(w) for w in weights]
        self.evaluate = None if evaluate is None else list(evaluate)
        self.root = root
        if root is not None:
            for member in [*self.train, *(self.evaluate or [])]:
                member_root = getattr(member, "root", None)
                if member_root is not None and not Path(member_root).expanduser().is_absolute():
                    member.root = str(Path(root).expanduser() / member_root)
        self.drop_shared = drop_shared
        self._members: list[int] = []  # train member of each training pair
        self.shared: list[tuple[str, str]] = []  # (test pair, training pair) showing the same image
        self.dropped: list[tuple[str, str]] = []  # (training pair, test pair) left out by drop_shared

    def load_pairs(self, split: str) -> list[StereoPair]:
        if split == "train":
            pairs, members = [], []
            for k, member in enumerate(self.train):
                found = member.pairs("train")
                if not found:
                    raise DataError(f"MixtureDataModule: train member {k} ({_describe(member)}) has no training pair")
                pairs += found
                members += [k] * len(found)
            if self.drop_shared and self.evaluate is not None:
                evaluation = {p.name: p for split in ("val", "test") for m in self.evaluate for p in m.pairs(split)}
                tests = list(evaluation.values())
                shared = {k: t for t, k in shared_indices(pairs, tests, every=True)}
                self.dropped = [(pairs[k].name, tests[t].name) for k, t in sorted(shared.items())]
                for train_name, test_name in self.dropped:
                    log.warning(
                        "MixtureDataModule: training pair %s left out: it shows evaluation pair %s",
                        train_name,
                        test_name,
                    )
                kept = [k for k in range(len(pairs)) if k not in shared]
                pairs, members = [pairs[k] for k in kept], [members[k] for k in kept]
                for k in range(len(self.train)):
                    if k not in members:
                        raise DataError(
                            f"MixtureDataModule: train member {k} ({_describe(self.train[k])}) has no "
                            "training pair left once the pairs showing evaluation images are dropped"
                        )
            self._members = members
            return pairs
        members = self.evaluate if self.evaluate is not None else self.train
        return [pair for member in members for pair in member.pairs(split)]

    def pair_weights(self) -> list[float] | None:
        self.pairs("train")
        counts = np.bincount(self._members, minlength=len(self.train))
        weights = self.weights or [1.0] * len(self.train)
        return [weights[k] / counts[k] for k in self._members]

    def setup(self, stage: str | None = None) -> None:
        super().setup(stage)
        # drop_shared already left out every pair showing a val or test image: nothing to look for again
        if (stage or "fit") in ("fit", "test", "validate") and self.evaluate is not None and not self.drop_shared:
            split = "test" if stage == "test" else "val"
            self.shared = shared_images(self.pairs("train"), self.pairs(split))
            for test_name, train_name in self.shared:
                log.warning("MixtureDataModule: %s pair %s is also training pair %s", split, test_name, train_name)
