"""What the datamodules over downloaded folders share: checked pair building, splits, validation subsets.

The datamodules read a dataset exactly as downloaded and never write into its folder. ``setup`` checks
every file it will use (existence, header sizes, truncation) before any training, and raises one clear
error naming the root, the first offending path and the expected layout.
"""

from __future__ import annotations

import logging
from collections.abc import Callable, Sequence
from functools import partial
from pathlib import Path
from typing import Any

import numpy as np

from .base import StereoDataModule
from .formats import ImageHeader, image_header, read_gray
from .pairs import DataError, DatasetNotFoundError, GroundTruth, LazyStereoPair, check_max_disparity

__all__ = ["FileStereoDataModule", "check_root", "raise_missing", "make_pair", "select_pairs", "pair_key"]

log = logging.getLogger(__name__)


def check_root(root: str | Path, dataset: str, layout: str) -> Path:
    """``root`` as a Path; :class:`DatasetNotFoundError` naming it and the layout when it is not a folder."""
    path = Path(root).expanduser()
    if not path.is_dir():
        raise DatasetNotFoundError(
            f"{dataset}: dataset root {str(path)!r} not found (or not a folder). Expected the dataset as "
            f"downloaded:\n{layout}"
        )
    return path


def raise_missing(missing: Sequence[Path | str], dataset: str, root: Path, layout: str) -> None:
    """Raise :class:`DatasetNotFoundError` for ``missing`` files (their count and the first one), if any."""
    if missing:
        raise DatasetNotFoundError(
            f"{dataset}: {len(missing)} expected file(s) missing under {str(root)!r}, the first: "
            f"{str(missing[0])!r}. Expected layout:\n{layout}"
        )


def _header(path: Path, dataset: str, root: Path, layout: str) -> ImageHeader:
    try:
        return image_header(path)
    except FileNotFoundError:
        raise_missing([path], dataset, root, layout)
        raise  # pragma: no cover - raise_missing raised


def make_pair(
    name: str,
    left: Path,
    right: Path,
    max_disparity: int | None,
    gt_files: Sequence[Path] = (),
    load_gt: Callable[[], GroundTruth] | None = None,
    *,
    dataset: str,
    root: Path,
    layout: str,
    load_left: Callable[[], np.ndarray] | None = None,
    load_right: Callable[[], np.ndarray] | None = None,
    gt_bit_depth: int | None = None,
) -> LazyStereoPair:
    """A :class:`LazyStereoPair` after checking its files' headers: both views and every GT file exist,
    are complete and have one size, and ``1 <= max_disparity < width``.

    Args:
        gt_files: the files ``load_gt`` reads (checked for size; may be empty without GT).
        load_left, load_right: default to gray decoding of ``left``/``right``.
        gt_bit_depth: where set, every GT file must be a one-channel image of this bit depth (KITTI: 16).
    """
    left_header = _header(left, dataset, root, layout)
    shape = left_header[:2]
    right_shape = _header(right, dataset, root, layout)[:2]
    if right_shape != shape:
        raise DataError(
            f"{dataset}: {name}: left and right images differ in size: {left} is {shape[1]}x{shape[0]}, "
            f"{right} is {right_shape[1]}x{right_shape[0]} (width x height)"
        )
    for path in gt_files:
        gt_header = _header(path, dataset, root, layout)
        gt_shape = gt_header[:2]
        if gt_bit_depth is not None and (gt_header.bit_depth, gt_header.channels) != (gt_bit_depth, 1):
            raise DataError(
                f"{dataset}: {name}: ground truth {path} is a {gt_header.bit_depth}-bit {gt_header.channels}-channel "
                f"image; expected a one-channel {gt_bit_depth}-bit PNG"
            )
        if gt_shape != shape:
            raise DataError(
                f"{dataset}: {name}: ground truth {path} is {gt_shape[1]}x{gt_shape[0]}, its images "
                f"{shape[1]}x{shape[0]} (width x height)"
            )
    if max_disparity is None:
        raise DataError(f"{dataset}: {name}: no disparity range known (no calib.txt ndisp, no GT): set max_disparity")
    return LazyStereoPair(
        name,
        shape,
        check_max_disparity(max_disparity, shape[1], f"{dataset}: {name}"),
        load_left or partial(read_gray, str(left)),
        load_right or partial(read_gray, str(right)),
        load_gt,
        files=tuple(str(p) for p in (left, right, *gt_files)),
    )


def pair_key(name: str) -> str:
    """The short name users give in ``val_names``: the last component, KITTI's ``_10`` dropped."""
    leaf = name.rsplit("/", 1)[-1]
    return leaf[:-3] if leaf.endswith("_10") else leaf


def select_pairs(pairs: list, names: Sequence[str], what: str) -> list:
    """The pairs of ``pairs`` named in ``names`` (full names, last components, or KITTI ids like ``000042``)."""
    chosen = []
    for wanted in names:
        found = [p for p in pairs if wanted in (p.name, p.name.rsplit("/", 1)[-1], pair_key(p.name))]
        if not found:
            available = sorted({pair_key(p.name) for p in pairs})
            raise DataError(f"{what}: unknown name {wanted!r}; available: {available}")
        chosen.extend(p for p in found if p not in chosen)
    return chosen


class FileStereoDataModule(StereoDataModule):
    """Splits shared by the datasets read from folders.

    - ``train``: the training pairs, plus the test-set pairs when ``use_test_images`` (no GT is used by the
      semi-supervised strategies) and the multi-view frames when ``use_multiview``;
    - ``val`` and ``test``: the training pairs that have GT (transductive, as the paper evaluated on MC-CNN's
      validation images that it also trained on), optionally only ``val_names`` or a seeded random
      ``num_val`` of them; with ``train_on_val=False`` they leave ``train``. Without any GT they are
      training pairs (no error can be computed on them; ssdm logs the left-right consistent share of the WTA):
      for ``val``, ``max_unlabelled_val`` of them spread evenly over the sorted pairs (8 by default, so a
      folder of thousands of video frames does not embed them all at every validation; None: all), unless
      ``val_names`` or ``num_val`` choose; ``test`` takes them all;
    - ``predict``: the test-set pairs where the dataset has them; else the validation pairs where
      ``val_names`` or ``num_val`` choose them; else every training pair, with GT or without
      (``max_unlabelled_val`` bounds validation, never what is predicted: a folder of 1000 pairs gives 1000
      maps).

    Subclasses implement :meth:`discover` for the parts ``"training"``, ``"testing"``, ``"multiview"``.
    """

    dataset = "dataset"
    layout = ""

    def __init__(
        self,
        root: str,
        use_test_images: bool = False,
        use_multiview: bool = False,
        val_names: list[str] | None = None,
        num_val: int | None = None,
        train_on_val: bool = True,
        max_unlabelled_val: int | None = 8,
        **kwargs: Any,
    ) -> None:
        super().__init__(**kwargs)  # the sampling arguments, declared once by StereoDataModule
        if max_unlabelled_val is not None and max_unlabelled_val < 1:
            raise DataError(f"max_unlabelled_val must be at least 1 (or None for all pairs), got {max_unlabelled_val}")
        self.max_unlabelled_val = max_unlabelled_val
        self.root = root
        self.use_test_images = use_test_images
        self.use_multiview = use_multiview
        self.val_names = list(val_names) if val_names is not None else None
        self.num_val = num_val
        self.train_on_val = train_on_val
        self._parts: dict[str, list[LazyStereoPair]] = {}

    # -- to implement -------------------------------------------------------------------------------
    def discover(self, part: str) -> list[LazyStereoPair]:
        """The checked pairs of ``part`` (``"training"``, ``"testing"``, ``"multiview"``); [] if absent."""
        raise NotImplementedError

    # -- shared -------------------------------------------------------------------------------------
    def part(self, part: str) -> list[LazyStereoPair]:
        if part not in self._parts:
            self._parts[part] = self.discover(part)
        return self._parts[part]

    def _validation(self, capped: bool = True) -> list[LazyStereoPair]:
        training = self.part("training")
        labelled = [p for p in training if p.has_gt]
        if not labelled:
            log.warning(
                "%s: no training pair has ground truth: %s can give no error (ssdm logs the "
                "left-right consistent share of the WTA instead)",
                self.dataset,
                "validation" if capped else "the test",
            )
            labelled = training
            cap = self.max_unlabelled_val if capped else None
            if self.val_names is None and self.num_val is None and cap is not None and len(labelled) > cap:
                # evenly spaced rather than the first ones: consecutive frames of a video look alike
                labelled = [labelled[k] for k in np.linspace(0, len(labelled) - 1, cap).round().astype(int)]
                log.warning(
                    "%s: validating on %d of the %d pairs (evenly spaced; max_unlabelled_val sets how "
                    "many, None for all)",
                    self.dataset,
                    cap,
                    len(training),
                )
        if self.val_names is not None:
            labelled = select_pairs(labelled, self.val_names, f"{self.dataset} val_names")
        if self.num_val is not None:
            if not 1 <= self.num_val <= len(labelled):
                raise DataError(f"num_val must be in [1, {len(labelled)}], got {self.num_val}")
            chosen = np.random.default_rng(self.seed).choice(len(labelled), self.num_val, replace=False)
            labelled = [labelled[k] for k in sorted(chosen)]
        return labelled

    def load_pairs(self, split: str) -> list[LazyStereoPair]:
        if split == "train":
            pairs = list(self.part("training"))
            if not self.train_on_val:
                held_out = set(id(p) for p in self._validation())
                pairs = [p for p in pairs if id(p) not in held_out]
            if self.use_test_images:
                testing = self.part("testing")
                if not testing:
                    raise DatasetNotFoundError(
                        f"{self.dataset}: use_test_images=True but no test-set pairs under {self.root!r}. "
                        f"Expected layout:\n{self.layout}"
                    )
                pairs += testing
            if self.use_multiview:
                pairs += self.part("multiview")
            if not pairs:
                raise DatasetNotFoundError(
                    f"{self.dataset}: no training pairs under {self.root!r}. Expected layout:\n{self.layout}"
                )
            return pairs
        if split in ("val", "test"):
            return self._validation(capped=split == "val")
        if split == "predict":
            if self.part("testing"):
                return self.part("testing")
            return (
                self._validation() if self.val_names is not None or self.num_val is not None else self.part("training")
            )
        raise DataError(f"unknown split {split!r}; valid: ['predict', 'test', 'train', 'val']")
