"""KITTI 2012 and 2015 stereo, read from the official folders, with the optional multi-view frames.

Layouts (as unzipped from the KITTI site; ``NNNNNN`` the scene, ``_10`` the frame that has GT):

- 2012: ``<root>/{training,testing}/{image_0,image_1,colored_0,colored_1}/NNNNNN_10.png`` and
  ``<root>/training/{disp_noc,disp_occ}/NNNNNN_10.png``. The gray ``image_0/1`` are used where both exist,
  else the luma of ``colored_0/1`` (per image).
- 2015: ``<root>/{training,testing}/{image_2,image_3}/NNNNNN_10.png`` (colour, converted to luma) and
  ``<root>/training/{disp_noc_0,disp_occ_0}/NNNNNN_10.png``.
- multi-view extension (``data_*_multiview.zip``, unzipped into the same folders): ``NNNNNN_XX.png``
  with ``XX`` in 00..20, 10 being the main frame; 20 extra unlabelled frames per scene.

Ground truth: uint16 PNG, ``d = v / 256``, 0 = none. ``valid`` from ``disp_occ*`` (all pixels; from
``disp_noc*`` where the occ folder is absent); ``nonocc`` from ``disp_noc*`` where present, else ``valid``.
A GT folder that is present must hold every training scene's file.
"""

from __future__ import annotations

import logging
import re
from dataclasses import dataclass
from functools import partial
from pathlib import Path
from typing import Literal

from .files import FileStereoDataModule, check_root, make_pair, raise_missing
from .formats import read_kitti_disparity
from .pairs import GroundTruth, LazyStereoPair

__all__ = [
    "KittiDataModule",
    "kitti_layout",
    "Kitti2012DataModule",
    "Kitti2015DataModule",
    "Kitti2012ExtDataModule",
    "Kitti2015ExtDataModule",
    "KittiLayout",
    "KITTI_LAYOUTS",
    "MAIN_FRAME",
    "MULTIVIEW_FRAMES",
]

log = logging.getLogger(__name__)

MAIN_FRAME = 10
# frames 00..20 except the main one: 20 per scene (the Lua code's index arithmetic got this wrong)
MULTIVIEW_FRAMES = tuple(k for k in range(21) if k != MAIN_FRAME)
_FRAME = re.compile(r"^(\d{6})_(\d{2})\.png$")


@dataclass(frozen=True)
class KittiLayout:
    """Folder names of one KITTI release; ``views`` in order of preference, each (left, right)."""

    name: str
    views: tuple[tuple[str, str], ...]
    disp_occ: str
    disp_noc: str
    default_max_disparity: int

    def describe(self) -> str:
        images = ", ".join(f"{a}/, {b}/" for a, b in self.views)
        return (
            f"  <root>/training/{{{images}}} NNNNNN_10.png (left and right views; multi-view frames "
            f"NNNNNN_XX.png, XX in 00..20)\n"
            f"  <root>/training/{self.disp_occ}/NNNNNN_10.png and/or {self.disp_noc}/NNNNNN_10.png "
            f"(uint16 PNG, d = v/256, 0 = no GT)\n"
            f"  <root>/testing/{{{images}}} NNNNNN_10.png (optional)"
        )


KITTI_LAYOUTS = {
    "kitti2012": KittiLayout(
        "kitti2012", (("image_0", "image_1"), ("colored_0", "colored_1")), "disp_occ", "disp_noc", 228
    ),
    "kitti2015": KittiLayout("kitti2015", (("image_2", "image_3"),), "disp_occ_0", "disp_noc_0", 230),
}


def load_kitti_gt(occ: str | None, noc: str | None) -> GroundTruth:
    """``(disparity, valid, nonocc)`` from KITTI's ``disp_occ`` (all) and ``disp_noc`` (non-occluded) PNGs."""
    disparity = valid = nonocc = None
    if occ is not None:
        disparity, valid = read_kitti_disparity(occ)
    if noc is not None:
        noc_disparity, nonocc = read_kitti_disparity(noc)
        if disparity is None:
            disparity, valid = noc_disparity, nonocc
    if nonocc is None:
        nonocc = valid
    return disparity, valid, nonocc & valid


def _frames(folder: Path) -> dict[tuple[str, int], Path]:
    """``{(scene, frame): path}`` of the ``NNNNNN_XX.png`` files in ``folder`` (empty if absent)."""
    if not folder.is_dir():
        return {}
    found = {}
    for path in folder.iterdir():
        match = _FRAME.match(path.name)
        if match:
            found[(match.group(1), int(match.group(2)))] = path
    return found


KittiRelease = Literal["kitti2012", "kitti2015"]  # the keys of KITTI_LAYOUTS, for a config's type check


def kitti_layout(release: str) -> KittiLayout:
    """The :class:`KittiLayout` of ``release``; ``ValueError`` listing the valid names otherwise."""
    if release not in KITTI_LAYOUTS:
        raise ValueError(f"unknown KITTI release {release!r}; valid: {sorted(KITTI_LAYOUTS)}")
    return KITTI_LAYOUTS[release]


class KittiDataModule(FileStereoDataModule):
    """KITTI 2012 or 2015 stereo, one class over the release's :class:`KittiLayout`. See :mod:`datamodules.kitti`
    for the layouts and the GT semantics.

    Args:
        root: the folder holding ``training/`` and ``testing/``.
        release: ``"kitti2012"`` (gray ``image_0/1``, else ``colored_0/1``; ``disp_noc``/``disp_occ`` GT) or
            ``"kitti2015"`` (colour ``image_2/3`` converted to luma; ``disp_noc_0``/``disp_occ_0`` GT).
        use_test_images: also train on ``testing/`` (the paper trained on 194 + 195 images for 2012,
            200 + 200 for 2015).
        use_multiview: also train on the multi-view frames ``NNNNNN_XX.png`` (XX != 10) with both views.
        val_names: validation scenes (e.g. ``["000000", "000042"]``); default all training pairs with GT.
        num_val: a random subset of that many validation scenes (seeded by ``seed``; MC-CNN used 40).
        train_on_val: keep the validation scenes in training (transductive, as the paper).
        max_disparity: disparity range; None: the release's (228 for 2012, 230 for 2015, the paper's).

    See :class:`~datamodules.base.StereoDataModule` for the rest.

    ``Kitti2012DataModule`` and the other three registered names are this class with the release (and, for
    ``_ext``, ``use_multiview``) set, so their configs show their own defaults.
    """

    def __init__(
        self, root: str, release: KittiRelease = "kitti2012", max_disparity: int | None = None, **kwargs
    ) -> None:
        # **kwargs: FileStereoDataModule's other arguments (jsonargparse follows them into its signature)
        self.kitti = kitti_layout(release)
        super().__init__(
            root, max_disparity=self.kitti.default_max_disparity if max_disparity is None else max_disparity, **kwargs
        )
        self.release = release

    @property
    def dataset(self) -> str:  # type: ignore[override]
        return self.kitti.name

    @property
    def layout(self) -> str:  # type: ignore[override]
        return self.kitti.describe()

    def _views(self, split_dir: Path) -> list[tuple[dict, dict]]:
        return [(_frames(split_dir / a), _frames(split_dir / b)) for a, b in self.kitti.views]

    def _choose(self, views: list[tuple[dict, dict]], key: tuple[str, int]) -> tuple[Path, Path] | None:
        # the first view pair with BOTH files: gray before colour for 2012, per image
        for lefts, rights in views:
            if key in lefts and key in rights:
                return lefts[key], rights[key]
        return None

    def discover(self, part: str) -> list[LazyStereoPair]:
        root = check_root(self.root, self.dataset, self.layout)
        split = "testing" if part == "testing" else "training"
        split_dir = root / split
        if not split_dir.is_dir():
            if part == "testing":
                return []
            raise_missing([split_dir], self.dataset, root, self.layout)
        views = self._views(split_dir)
        if part == "multiview":
            return self._multiview(root)
        scenes = sorted({scene for v in views for side in v for scene, frame in side if frame == MAIN_FRAME})
        missing, pairs = [], []
        gt_dirs = {kind: split_dir / getattr(self.kitti, kind) for kind in ("disp_occ", "disp_noc")}
        gt_dirs = {k: d for k, d in gt_dirs.items() if split == "training" and d.is_dir()}
        for scene in scenes:
            chosen = self._choose(views, (scene, MAIN_FRAME))
            if chosen is None:
                # name the absent partner of a view that is present
                for a, b in self.kitti.views:
                    left, right = split_dir / a / f"{scene}_10.png", split_dir / b / f"{scene}_10.png"
                    if left.exists() != right.exists():
                        missing.append(right if left.exists() else left)
                        break
                continue
            gt = {k: d / f"{scene}_10.png" for k, d in gt_dirs.items()}
            absent = [p for p in gt.values() if not p.exists()]
            if absent:
                missing.extend(absent)
                continue
            load_gt = None
            if gt:
                load_gt = partial(
                    load_kitti_gt,
                    str(gt["disp_occ"]) if "disp_occ" in gt else None,
                    str(gt["disp_noc"]) if "disp_noc" in gt else None,
                )
            pairs.append(
                make_pair(
                    f"{self.dataset}/{split}/{scene}_10",
                    *chosen,
                    self.max_disparity,
                    tuple(gt.values()),
                    load_gt,
                    dataset=self.dataset,
                    root=root,
                    layout=self.layout,
                    gt_bit_depth=16,  # KITTI's GT is uint16 (d = v / 256); an 8-bit PNG is another format
                )
            )
        raise_missing(missing, self.dataset, root, self.layout)
        if split == "training" and not gt_dirs:
            log.warning(
                "%s: no %s/ or %s/ under %s: training pairs have no ground truth",
                self.dataset,
                self.kitti.disp_occ,
                self.kitti.disp_noc,
                split_dir,
            )
        return pairs

    def _multiview(self, root: Path) -> list[LazyStereoPair]:
        parts = ["training"] + (["testing"] if self.use_test_images else [])
        pairs, one_view = [], []
        for split in parts:
            views = self._views(root / split)
            keys = sorted({k for v in views for side in v for k in side if k[1] in MULTIVIEW_FRAMES})
            for scene, frame in keys:
                chosen = self._choose(views, (scene, frame))
                if chosen is None:  # a frame is used only when both of its views exist
                    one_view.append(next(side[(scene, frame)] for v in views for side in v if (scene, frame) in side))
                    continue
                pairs.append(
                    make_pair(
                        f"{self.dataset}/{split}/{scene}_{frame:02d}",
                        *chosen,
                        self.max_disparity,
                        dataset=self.dataset,
                        root=root,
                        layout=self.layout,
                    )
                )
        if one_view:
            log.warning(
                "%s: skipped %d multi-view frame(s) with only one view, e.g. %s",
                self.dataset,
                len(one_view),
                one_view[0],
            )
        if not pairs:
            raise_missing(
                [root / "training" / self.kitti.views[0][0] / "000000_00.png"],
                f"{self.dataset} multi-view",
                root,
                self.layout + "\n  (use_multiview=True needs the multi-view extension, NNNNNN_XX.png, XX != 10)",
            )
        log.info("%s: %d multi-view pair(s) from %s", self.dataset, len(pairs), ", ".join(parts))
        return pairs


# The registered names: the release fixed, and the defaults a config shows (``--print_config``) set here.
# ``**kwargs`` are KittiDataModule's other arguments; jsonargparse follows them into its signature.
class Kitti2012DataModule(KittiDataModule):
    """``kitti2012``: :class:`KittiDataModule` over KITTI 2012 (``max_disparity`` 228)."""

    def __init__(
        self, root: str, max_disparity: int | None = KITTI_LAYOUTS["kitti2012"].default_max_disparity, **kwargs
    ) -> None:
        super().__init__(root, release="kitti2012", max_disparity=max_disparity, **kwargs)


class Kitti2015DataModule(KittiDataModule):
    """``kitti2015``: :class:`KittiDataModule` over KITTI 2015 (``max_disparity`` 230)."""

    def __init__(
        self, root: str, max_disparity: int | None = KITTI_LAYOUTS["kitti2015"].default_max_disparity, **kwargs
    ) -> None:
        super().__init__(root, release="kitti2015", max_disparity=max_disparity, **kwargs)


class Kitti2012ExtDataModule(Kitti2012DataModule):
    """``kitti2012_ext``: :class:`Kitti2012DataModule` with the multi-view frames on by default."""

    def __init__(self, root: str, use_multiview: bool = True, **kwargs) -> None:
        super().__init__(root, use_multiview=use_multiview, **kwargs)


class Kitti2015ExtDataModule(Kitti2015DataModule):
    """``kitti2015_ext``: :class:`Kitti2015DataModule` with the multi-view frames on by default."""

    def __init__(self, root: str, use_multiview: bool = True, **kwargs) -> None:
        super().__init__(root, use_multiview=use_multiview, **kwargs)
