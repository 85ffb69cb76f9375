"""Middlebury stereo: MiddEval3, the 2014 full-size scenes, 2005/2006 and the 2001 ("v2") layout.

``root`` may hold any mix of these, at any depth; each scene folder is recognised by its files:

- MiddEval3: ``<...>/training{Q,H,F}/<Scene>/{im0.png, im1.png, disp0GT.pfm, mask0nocc.png, calib.txt}`` and
  ``<...>/test{Q,H,F}/<Scene>/{im0.png, im1.png, calib.txt}``. Only the ``resolution`` asked for is read.
  ``disp0GT.pfm``: ``inf`` = unknown; ``mask0nocc.png``: 255 non-occluded, 128 occluded, 0 invalid.
- 2014 full size: ``<Scene>-perfect/{im0.png, im1.png, im1E.png, im1L.png, disp0.pfm, calib.txt}`` (``im1.png``
  is the right view; ``-imperfect`` folders are read too). No occlusion mask: see below.
- 2005/2006: ``<Scene>/{view1.png, view5.png, disp1.png}``; ``disp1.png`` uint8, 0 = unknown, stored as the
  full-size disparity, so ``d = v / k`` at 1/k size: k = 1 (FullSize), 2 (HalfSize), 3 (ThirdSize), taken
  from an enclosing folder named ``FullSize``/``HalfSize``/``ThirdSize``, else from the width (about 1330 /
  width, rounded), else from ``legacy_disparity_scale``. No occlusion mask: see below.
- 2001/2003 v2 layout: ``<scene>/{imL.png, imR.png, groundtruth.png, info.txt, nonocc.png}`` (or ``im2.png``/
  ``im6.png``); ``info.txt`` holds the GT scale then the maximum disparity; ``d = v / scale``, 0 = unknown;
  ``nonocc.png`` 255 = non-occluded and evaluated.

Where a scene ships no occlusion mask (2014, 2005/2006, or a missing ``mask0nocc.png`` / ``nonocc.png``),
``nonocc`` drops the pixels :func:`~datamodules.occlusion.occluded_from_disparity` finds occluded in its
dense GT, so that the WTA error counts non-occluded pixels on every layout, as the paper's.

Disparity range per scene: ``max_disparity = ndisp - 1`` from ``calib.txt`` (MiddEval3: search d in
0..ndisp-1), the maximum of ``info.txt`` (v2), else ``ceil(max GT)``, unless ``max_disparity`` is set.
Splits: every scene except MiddEval3 ``test*`` is a training scene; see
:class:`~datamodules.files.FileStereoDataModule`.
"""

from __future__ import annotations

import logging
import math
import os
import re
from functools import partial
from pathlib import Path
from typing import Any

import numpy as np

from .files import FileStereoDataModule, check_root, make_pair
from .formats import UnreadableFileError, image_size, read_disparity_pfm, read_image
from .occlusion import nonoccluded_from_disparity
from .pairs import DataError, DatasetNotFoundError, GroundTruth, LazyStereoPair

__all__ = ["MiddleburyDataModule", "read_calib", "MIDDLEBURY_FAMILIES"]

log = logging.getLogger(__name__)

LAYOUT = """  MiddEval3: <root>/.../training{Q,H,F}/<Scene>/{im0.png, im1.png, disp0GT.pfm, mask0nocc.png, calib.txt}
             <root>/.../test{Q,H,F}/<Scene>/{im0.png, im1.png, calib.txt}
  2014:      <root>/.../<Scene>-perfect/{im0.png, im1.png, disp0.pfm, calib.txt}
  2005/2006: <root>/.../<Scene>/{view1.png, view5.png, disp1.png}
  2001 (v2): <root>/.../<scene>/{imL.png, imR.png, groundtruth.png, info.txt, nonocc.png}"""

MIDDLEBURY_FAMILIES = ("middeval3", "2014", "2005", "2001")
_EVAL3_SPLIT = re.compile(r"^(training|test)([QHF])$")
_LEGACY_SIZES = {"fullsize": 1, "halfsize": 2, "thirdsize": 3}


def read_calib(path: str | Path) -> dict[str, str]:
    """``key=value`` lines of a Middlebury ``calib.txt`` (``ndisp``, ``width``, ``cam0``...)."""
    values = {}
    for line in Path(path).read_text().splitlines():
        key, sep, value = line.partition("=")
        if sep:
            values[key.strip()] = value.strip()
    return values


def _ndisp(calib: Path) -> int | None:
    if not calib.is_file():
        return None
    value = read_calib(calib).get("ndisp")
    try:
        return int(float(value)) if value is not None else None
    except ValueError:
        raise UnreadableFileError(f"{calib}: bad ndisp {value!r}") from None


def _channel0(path: str) -> np.ndarray:
    image = read_image(path)
    return image[..., 0] if image.ndim == 3 else image


def load_pfm_gt(disp: str, mask: str | None) -> GroundTruth:
    """MiddEval3 / 2014: PFM with ``inf`` unknown; ``mask0nocc.png`` 255 = non-occluded where given, else
    the occlusions derived from the GT."""
    disparity, valid = read_disparity_pfm(disp)
    nonocc = nonoccluded_from_disparity(disparity, valid) if mask is None else (_channel0(mask) == 255) & valid
    return disparity, valid, nonocc


def load_png_gt(disp: str, scale: float, nonocc_mask: str | None) -> GroundTruth:
    """8-bit PNG GT: ``d = v / scale``, 0 unknown; ``nonocc_mask`` 255 = non-occluded where given, else the
    occlusions derived from the GT."""
    value = _channel0(disp)
    valid = value > 0
    disparity = value.astype(np.float32) / np.float32(scale)
    nonocc = (
        nonoccluded_from_disparity(disparity, valid) if nonocc_mask is None else (_channel0(nonocc_mask) == 255) & valid
    )
    return disparity, valid, nonocc


def _read_info(path: Path) -> tuple[float, int]:
    tokens = path.read_text().split()
    try:
        return float(tokens[0]), int(float(tokens[1]))
    except (IndexError, ValueError):
        raise UnreadableFileError(f"{path}: expected the GT scale then the maximum disparity") from None


class MiddleburyDataModule(FileStereoDataModule):
    """Middlebury scenes found under ``root`` (see :mod:`datamodules.middlebury` for layouts and GT).

    Args:
        root: a folder holding any of the layouts, at any depth.
        resolution: MiddEval3 size read, ``"Q"``, ``"H"`` (the paper used half size) or ``"F"``.
        families: restricts the layouts read, from ``("middeval3", "2014", "2005", "2001")``; default all.
        legacy_disparity_scale: ``k`` in ``d = v / k`` for 2005/2006 ``disp1.png``; default detected.
        use_test_images: also train on MiddEval3 ``test*`` scenes.
        max_disparity: overrides the per-scene range (required for scenes with neither calib nor GT).
        max_unlabelled_val: without GT (MiddEval3 test scenes, ``trainingQ`` without ``disp0GT.pfm``),
            validate on this many scenes spread evenly (None: all).
        strip_height: 11 for mccnn_fst's Middlebury preset.

    See :class:`~datamodules.kitti.Kitti2012DataModule` for the rest.
    """

    dataset = "middlebury"
    layout = LAYOUT

    def __init__(
        self,
        root: str,
        resolution: str = "H",
        families: list[str] | None = None,
        legacy_disparity_scale: float | None = None,
        strip_height: int = 11,
        **kwargs: Any,
    ) -> None:
        # Middlebury has no multi-view frames; the 11x11 strips of the middlebury preset; the rest is
        # FileStereoDataModule's (use_test_images, val_names, num_val, train_on_val, max_unlabelled_val)
        super().__init__(root, use_multiview=False, strip_height=strip_height, **kwargs)
        if resolution not in ("Q", "H", "F"):
            raise DataError(f"resolution must be 'Q', 'H' or 'F', got {resolution!r}")
        unknown = sorted(set(families or ()) - set(MIDDLEBURY_FAMILIES))
        if unknown:
            raise DataError(f"unknown Middlebury families {unknown}; valid: {list(MIDDLEBURY_FAMILIES)}")
        self.resolution = resolution
        self.families = tuple(families) if families else MIDDLEBURY_FAMILIES
        self.legacy_disparity_scale = legacy_disparity_scale
        self._scenes: dict[str, list[LazyStereoPair]] | None = None

    def discover(self, part: str) -> list[LazyStereoPair]:
        if self._scenes is None:
            self._scenes = self._walk()
        return self._scenes.get(part, [])

    # -- per layout ---------------------------------------------------------------------------------
    def _pair(self, root: Path, name: str, left: Path, right: Path, ndisp_max: int | None, gt_files, load_gt):
        max_disparity = self.max_disparity if self.max_disparity is not None else ndisp_max
        if max_disparity is None and load_gt is not None:
            disparity, valid, _ = load_gt()
            max_disparity = int(math.ceil(float(disparity[valid].max()))) if valid.any() else None
        return make_pair(
            name,
            left,
            right,
            max_disparity,
            tuple(gt_files),
            load_gt,
            dataset=self.dataset,
            root=root,
            layout=self.layout,
        )

    def _legacy_scale(self, folder: Path, left: Path) -> float:
        if self.legacy_disparity_scale is not None:
            return self.legacy_disparity_scale
        for parent in (folder, *folder.parents):
            if parent.name.lower() in _LEGACY_SIZES:
                return float(_LEGACY_SIZES[parent.name.lower()])
        width = image_size(left)[1]
        return float(min(3, max(1, round(1330 / width))))

    def _scene(self, root: Path, folder: Path, files: set[str]) -> tuple[str, LazyStereoPair] | None:
        rel = folder.relative_to(root).as_posix()
        name = f"{self.dataset}/{rel}" if rel != "." else f"{self.dataset}/{folder.name}"
        if "im0.png" in files and "im1.png" in files:
            split = _EVAL3_SPLIT.match(folder.parent.name)
            if split:
                if "middeval3" not in self.families or split.group(2) != self.resolution:
                    return None
                part = "training" if split.group(1) == "training" else "testing"
            elif folder.name.endswith(("-perfect", "-imperfect")):
                if "2014" not in self.families:
                    return None
                part = "training"
            else:
                return None
            gt = "disp0GT.pfm" if split else "disp0.pfm"
            gt_files, load_gt = [], None
            if gt in files:
                mask = folder / "mask0nocc.png" if "mask0nocc.png" in files else None
                gt_files = [folder / gt] + ([mask] if mask else [])
                load_gt = partial(load_pfm_gt, str(folder / gt), str(mask) if mask else None)
            pair = self._pair(
                root, name, folder / "im0.png", folder / "im1.png", self._ndisp_max(folder), gt_files, load_gt
            )
            return part, pair
        if "view1.png" in files and "view5.png" in files:
            if "2005" not in self.families:
                return None
            left = folder / "view1.png"
            gt_files, load_gt = [], None
            if "disp1.png" in files:
                scale = self._legacy_scale(folder, left)
                gt_files = [folder / "disp1.png"]
                load_gt = partial(load_png_gt, str(folder / "disp1.png"), scale, None)
            return "training", self._pair(root, name, left, folder / "view5.png", None, gt_files, load_gt)
        for left_name, right_name in (("imL.png", "imR.png"), ("im2.png", "im6.png")):
            if left_name in files and right_name in files and "info.txt" in files:
                if "2001" not in self.families:
                    return None
                scale, max_disparity = _read_info(folder / "info.txt")
                gt_files, load_gt = [], None
                if "groundtruth.png" in files:
                    mask = folder / "nonocc.png" if "nonocc.png" in files else None
                    gt_files = [folder / "groundtruth.png"] + ([mask] if mask else [])
                    load_gt = partial(load_png_gt, str(folder / "groundtruth.png"), scale, str(mask) if mask else None)
                pair = self._pair(root, name, folder / left_name, folder / right_name, max_disparity, gt_files, load_gt)
                return "training", pair
        return None

    def _ndisp_max(self, folder: Path) -> int | None:
        ndisp = _ndisp(folder / "calib.txt")
        return None if ndisp is None else ndisp - 1

    def _walk(self) -> dict[str, list[LazyStereoPair]]:
        root = check_root(self.root, self.dataset, self.layout)
        found: dict[str, list[LazyStereoPair]] = {"training": [], "testing": []}
        eval3_sizes = set()
        for dirpath, dirnames, filenames in os.walk(root, followlinks=True):
            dirnames.sort()
            folder = Path(dirpath)
            split = _EVAL3_SPLIT.match(folder.parent.name)
            if split:
                eval3_sizes.add(split.group(0))
            scene = self._scene(root, folder, set(filenames))
            if scene is not None:
                found[scene[0]].append(scene[1])
        if not found["training"] and not found["testing"]:
            hint = (
                f" (MiddEval3 folders found: {sorted(eval3_sizes)}; resolution={self.resolution!r})"
                if eval3_sizes
                else ""
            )
            raise DatasetNotFoundError(
                f"{self.dataset}: no scene folder found under {str(root)!r}{hint}. Expected any of:\n{self.layout}"
            )
        return found
