"""Labelled validation pools: the named sets of pairs with GT on which ssdm chooses what it ships.

A shipped weight, a default or a kept option is chosen on a whole pool, by the rule in ``docs/selection.md``
(``benchmarks/pool_select.py`` applies it), never on the three or four pairs a single run happens to test.
Each pool is read from a data root laid out as the original downloads (``../shared/data`` in this project):

- ``indoor`` (11 pairs): Middlebury 2001 tsukuba and venus (``middlebury/v2``), Middlebury 2014 Motorcycle at
  quarter size (scikit-image's copy), the seven Middlebury 2006 scenes at third size
  (``middlebury/2006/thirdsize``: Baby1-3, Bowling1-2, Flowerpots, Monopoly) and Middlebury 2005 Dolls at half
  size (``middlebury/2005/halfsize``).
- ``driving`` (4 pairs): KITTI 2012 and KITTI 2015 training frames with GT (``kitti2012``, ``kitti2015``).

Every pair is scored on its non-occluded GT pixels (the dataset's mask, else the occlusions derived from the
dense GT) and on every GT pixel. A pair whose GT does not fit its images (:func:`gt_fits`: the mean
``|L(x) - R(x - d)|`` at the GT is not below that at ``d = 0``, ``0.8 d`` and ``1.25 d``) is left out with one
warning line naming it and the four errors, never scored silently.

    data:
      class_path: datamodules.PoolDataModule
      init_args: {pool: indoor, root: ../shared/data}

A pool only evaluates: as ``--data`` of ``ssdm test`` / ``validate``, or as an ``evaluate`` member of a
:class:`~datamodules.mixture.MixtureDataModule`, whose ``drop_shared`` then keeps every pool image out of training.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field
from pathlib import Path

from .base import StereoDataModule
from .pairs import DataError, StereoPair, photometric_error

__all__ = ["POOLS", "PoolMember", "PoolDataModule", "list_pools", "gt_fits"]

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class PoolMember:
    """One datamodule of a pool: its registered name (``datamodules.DATAMODULES``), its folder under the
    pool's root (None: the datamodule needs none) and its other arguments."""

    datamodule: str
    folder: str | None
    arguments: dict = field(default_factory=dict)


POOLS: dict[str, tuple[PoolMember, ...]] = {
    "indoor": (
        PoolMember("middlebury", "middlebury/v2", {"families": ["2001"]}),
        PoolMember("motorcycle", None),
        PoolMember("middlebury", "middlebury/2006/thirdsize", {"families": ["2005"]}),
        PoolMember("middlebury", "middlebury/2005/halfsize", {"families": ["2005"]}),
    ),
    "driving": (
        PoolMember("kitti2012", "kitti2012"),
        PoolMember("kitti2015", "kitti2015"),
    ),
}


def list_pools() -> list[str]:
    """The pool names, sorted."""
    return sorted(POOLS)


def gt_fits(pair: StereoPair) -> tuple[bool, dict[str, float]]:
    """Whether a pair's GT fits its images: the photometric error (:func:`~datamodules.pairs.photometric_error`)
    at the GT is below that at ``d = 0``, ``0.8 GT`` and ``1.25 GT``; and the four errors by name."""
    pair = pair.load()
    errors = {
        "gt": photometric_error(pair),
        "zero": photometric_error(pair, 0.0),
        "0.8 gt": photometric_error(pair, 0.8 * pair.disparity),
        "1.25 gt": photometric_error(pair, 1.25 * pair.disparity),
    }
    others = [value for key, value in errors.items() if key != "gt"]
    fits = errors["gt"] == errors["gt"] and all(errors["gt"] < value for value in others)  # NaN never fits
    return fits, errors


class PoolDataModule(StereoDataModule):
    """The pairs of a named validation pool (:data:`POOLS`) for validation, test and prediction.

    Args:
        pool: ``"indoor"`` or ``"driving"``.
        root: the data root the pool's folders are read under.
        check_gt: leave out, with one warning line, a pair whose GT does not fit its images (:func:`gt_fits`).
        max_disparity: overrides every pair's range where set (else each dataset's own).
        strip_height: the metric's receptive field (11 for the Middlebury preset, 9 for KITTI's).
    """

    def __init__(
        self,
        pool: str = "indoor",
        root: str = "data",
        check_gt: bool = True,
        max_disparity: int | None = None,
        strip_height: int = 11,
        num_workers: int = 0,
    ) -> None:
        super().__init__(strip_height=strip_height, max_disparity=max_disparity, num_workers=num_workers)
        if pool not in POOLS:
            raise DataError(f"unknown validation pool {pool!r}; valid: {', '.join(list_pools())}")
        self.pool = pool
        self.root = root
        self.check_gt = check_gt
        self.left_out: list[tuple[str, dict[str, float]]] = []  # (pair, photometric errors) whose GT does not fit
        self._checked: list[StereoPair] | None = None

    def members(self) -> list[StereoDataModule]:
        """The pool's datamodules over ``root`` (built when asked: the root may be set after construction)."""
        from . import get_datamodule  # the registry lives in the package root

        built = []
        for member in POOLS[self.pool]:
            arguments = dict(member.arguments)
            if member.folder is not None:
                arguments["root"] = str(Path(self.root).expanduser() / member.folder)
            if self.max_disparity is not None:
                arguments["max_disparity"] = self.max_disparity
            built.append(get_datamodule(member.datamodule, **arguments))
        return built

    def load_pairs(self, split: str) -> list[StereoPair]:
        if split == "train":
            raise DataError(
                f"validation pool {self.pool!r} only evaluates: train on other pairs and give the pool as an "
                "`evaluate` member of datamodules.MixtureDataModule (drop_shared keeps its images out of training)"
            )
        if split not in ("val", "test", "predict"):
            raise DataError(f"unknown split {split!r}; valid: ['predict', 'test', 'train', 'val']")
        if self._checked is None:  # every split holds the same pairs: read and checked once, said once
            self._checked = self._checked_pairs()
        return list(self._checked)

    def _checked_pairs(self) -> list[StereoPair]:
        pairs = []
        for member in self.members():
            for pair in member.pairs("test"):
                if not pair.has_gt:
                    continue  # a pool scores: pairs without GT (a KITTI testing frame) are not its pairs
                pairs.append(pair)
        if self.check_gt:
            kept = []
            for pair in pairs:
                try:
                    fits, errors = gt_fits(pair)
                    why = (
                        "its GT does not fit its images (mean |L - R| at the GT {:.2f}, at d = 0 {:.2f}, "
                        "0.8 GT {:.2f}, 1.25 GT {:.2f})".format(*errors.values())
                    )
                except DataError as err:  # the loader's own check refused the GT (a scale that cannot be right)
                    fits, errors, why = False, {}, str(err)
                if fits:
                    kept.append(pair)
                    continue
                self.left_out.append((pair.name, errors))
                log.warning("validation pool %s: %s left out: %s", self.pool, pair.name, why)
            pairs = kept
        if not pairs:
            raise DataError(f"validation pool {self.pool!r} under {str(self.root)!r}: no pair with GT that fits")
        return pairs
