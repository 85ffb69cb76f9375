"""Any folder of rectified pairs, found by glob patterns (ETH3D two-view, a user's own rig, ...)."""

from __future__ import annotations

import logging
import re
from functools import partial
from pathlib import Path
from typing import Any

import numpy as np

from .files import FileStereoDataModule, check_root, make_pair, raise_missing
from .formats import read_disparity_pfm, read_image
from .pairs import DataError, DatasetNotFoundError, GroundTruth, LazyStereoPair

__all__ = ["StereoFolderDataModule", "glob_key", "load_folder_gt", "pair_name"]

log = logging.getLogger(__name__)


def _glob_regex(pattern: str) -> re.Pattern:
    """A regex capturing what each wildcard of a glob pattern matched (``**``, ``*``, ``?``)."""
    out, k = [], 0
    while k < len(pattern):
        if pattern.startswith("**/", k):
            out.append("(?:(.*)/)?")
            k += 3
        elif pattern.startswith("**", k):
            out.append("(.*)")
            k += 2
        elif pattern[k] == "*":
            out.append("([^/]*)")
            k += 1
        elif pattern[k] == "?":
            out.append("([^/])")
            k += 1
        elif pattern[k] == "[":
            end = pattern.find("]", k + 1)
            if end < 0:
                out.append(re.escape("["))
                k += 1
            else:
                out.append("([" + pattern[k + 1 : end].replace("!", "^", 1) + "])")
                k = end + 1
        else:
            out.append(re.escape(pattern[k]))
            k += 1
    return re.compile("".join(out) + r"\Z")


def glob_key(pattern: str, relative: str) -> tuple[str, ...]:
    """What the wildcards of ``pattern`` matched in ``relative``: files of two patterns correspond by it.

    >>> glob_key("**/im0.png", "scene_a/im0.png"), glob_key("left/*.png", "left/0001.png")
    (('scene_a',), ('0001',))
    """
    match = _glob_regex(pattern).match(relative)
    return tuple(g or "" for g in match.groups()) if match else (relative,)


_WILDCARD = re.compile(r"\*|\?|\[[^\]]*\]")


def pair_name(pattern: str, relative: str) -> str:
    """A pair's name from its left file's path under the root and the pattern that found it.

    The folders the pattern's wildcards matched, then the file's own name less the pattern's literal ending
    (what follows its last wildcard), so a literal start is kept and the name never cuts into a word:

    >>> pair_name("*_left.png", "corridor_left.png"), pair_name("c*_left.png", "corridor_left.png")
    ('corridor', 'corridor')
    >>> pair_name("two_view_training/*/im0.png", "two_view_training/electro_1l/im0.png")
    'electro_1l'
    >>> pair_name("scene_*_cam*_left.png", "scene_3_cam0_left.png"), pair_name("left.png", "left.png")
    ('scene_3_cam0', 'left')
    """
    folder_pattern, _, file_pattern = pattern.rpartition("/")
    file = relative.rpartition("/")[2]
    parts = []
    match = _glob_regex(pattern).match(relative)
    if match and folder_pattern:
        folder_groups = _glob_regex(folder_pattern + "/").groups
        parts += [g for g in match.groups()[:folder_groups] if g]
    wildcards = list(_WILDCARD.finditer(file_pattern))
    if wildcards:
        tail = file_pattern[wildcards[-1].end() :]
        stem = file[: len(file) - len(tail)] if tail and file.endswith(tail) else file.rsplit(".", 1)[0]
        parts.append(stem)
    return "/".join(parts) or relative.rsplit(".", 1)[0]


def load_folder_gt(disparity: str, scale: float | None, nonocc: str | None) -> GroundTruth:
    """GT of a folder: PFM (``inf`` invalid, 0 a disparity) or PNG divided by ``scale`` (0 invalid); mask
    non-zero = nonocc."""
    if disparity.lower().endswith(".pfm"):
        values, valid = read_disparity_pfm(disparity)
    else:
        raw = read_image(disparity)
        raw = raw[..., 0] if raw.ndim == 3 else raw
        values = raw.astype(np.float32) / np.float32(scale)
        valid = raw > 0
    if nonocc is None:
        mask = valid
    else:
        image = read_image(nonocc)
        mask = ((image != 0).all(axis=-1) if image.ndim == 3 else image != 0) & valid
    return values, valid, mask


class StereoFolderDataModule(FileStereoDataModule):
    """Rectified pairs under ``root`` matched by glob patterns, paired in sorted order.

    Every pattern must match as many files as ``left`` does; otherwise ``setup`` names the first file
    without a partner (never a silently shortened list). All pairs are training pairs; the validation
    pairs are those with GT (see :class:`~datamodules.files.FileStereoDataModule`). A pair is named by
    :func:`pair_name` (``"*/im0.png"``: the scene folder; ``"c*_left.png"``: ``corridor``), the name its
    predicted files take.

    Args:
        root: the folder.
        left, right: glob patterns relative to ``root`` (``**`` recursive), e.g. ``"*/im0.png"``.
        disparity: optional pattern of left-aligned GT: PFM (``inf`` invalid) or PNG divided by
            ``disparity_scale`` (0 invalid).
        nonocc_mask: optional pattern of masks, non-zero = non-occluded.
        disparity_scale: PNG value per pixel of disparity (256 for KITTI-style uint16); required for PNG GT.
        max_disparity: disparity range searched (required: a folder has no calibration).
        max_unlabelled_val: without GT, validate on this many pairs spread evenly over the sorted ones
            (None: all); see :class:`~datamodules.files.FileStereoDataModule`.

    See :class:`~datamodules.kitti.Kitti2012DataModule` for the rest.
    """

    dataset = "stereo_folder"

    def __init__(
        self,
        root: str,
        left: str = "*/im0.png",
        right: str = "*/im1.png",
        disparity: str | None = None,
        nonocc_mask: str | None = None,
        disparity_scale: float | None = None,
        **kwargs: Any,
    ) -> None:
        # a folder has no test part and no multi-view frames; the rest is FileStereoDataModule's
        super().__init__(root, use_test_images=False, use_multiview=False, **kwargs)
        self.left = left
        self.right = right
        self.disparity = disparity
        self.nonocc_mask = nonocc_mask
        self.disparity_scale = disparity_scale

    @property
    def layout(self) -> str:  # type: ignore[override]
        lines = [f"  <root>/{self.left} (left views)", f"  <root>/{self.right} (right views)"]
        if self.disparity:
            lines.append(f"  <root>/{self.disparity} (GT, one per left view)")
        if self.nonocc_mask:
            lines.append(f"  <root>/{self.nonocc_mask} (non-occlusion masks, one per left view)")
        return "\n".join(lines)

    def _glob(self, root: Path, pattern: str) -> list[str]:
        if Path(pattern).is_absolute():  # pathlib's glob takes relative patterns only
            parts = Path(pattern).parts
            literal = next((k for k, part in enumerate(parts) if _WILDCARD.search(part)), len(parts) - 1)
            raise DataError(
                f"{self.dataset}: the pattern {pattern!r} is absolute; patterns are relative to root {str(root)!r} "
                f"(e.g. --data.root {Path(*parts[:literal])} --data.left '{Path(*parts[literal:]).as_posix()}')"
            )
        return sorted(p.relative_to(root).as_posix() for p in root.glob(pattern) if p.is_file())

    def discover(self, part: str) -> list[LazyStereoPair]:
        if part != "training":
            return []
        root = check_root(self.root, self.dataset, self.layout)
        if self.max_disparity is None:
            raise DataError(f"{self.dataset}: max_disparity is required (a folder of pairs has no calibration)")
        lefts = self._glob(root, self.left)
        if not lefts:
            raise_missing([root / self.left], self.dataset, root, self.layout)
        columns = {"right": self.right, "disparity": self.disparity, "nonocc_mask": self.nonocc_mask}
        matched = {}
        for what, pattern in columns.items():
            if pattern is None:
                continue
            files = self._glob(root, pattern)
            if len(files) != len(lefts):
                self._unmatched(root, what, pattern, lefts, files)
            keys = [glob_key(self.left, a) != glob_key(pattern, b) for a, b in zip(lefts, files)]
            if any(keys):
                k = keys.index(True)
                log.warning(
                    "%s: sorted order pairs %s with %s %s although their names differ",
                    self.dataset,
                    lefts[k],
                    what,
                    files[k],
                )
            matched[what] = files
        if self.disparity and not self.disparity.lower().endswith(".pfm") and self.disparity_scale is None:
            if any(not f.lower().endswith(".pfm") for f in matched["disparity"]):
                raise DataError(
                    f"{self.dataset}: disparity_scale is required for PNG ground truth ({self.disparity!r}): "
                    "e.g. 256 for KITTI-style uint16 PNG"
                )
        pairs = []
        for k, left in enumerate(lefts):
            gt_files, load_gt = [], None
            if "disparity" in matched:
                disp = root / matched["disparity"][k]
                mask = root / matched["nonocc_mask"][k] if "nonocc_mask" in matched else None
                gt_files = [disp] + ([mask] if mask else [])
                load_gt = partial(load_folder_gt, str(disp), self.disparity_scale, str(mask) if mask else None)
            name = f"{self.dataset}/{pair_name(self.left, left)}"
            pairs.append(
                make_pair(
                    name,
                    root / left,
                    root / matched["right"][k],
                    self.max_disparity,
                    gt_files,
                    load_gt,
                    dataset=self.dataset,
                    root=root,
                    layout=self.layout,
                )
            )
        return pairs

    def _unmatched(self, root: Path, what: str, pattern: str, lefts: list[str], files: list[str]) -> None:
        left_keys = {glob_key(self.left, f): f for f in lefts}
        other_keys = {glob_key(pattern, f): f for f in files}
        lonely = [f for key, f in left_keys.items() if key not in other_keys]
        lonely += [f for key, f in other_keys.items() if key not in left_keys]
        first = sorted(lonely)[0] if lonely else (lefts[len(files)] if len(lefts) > len(files) else files[len(lefts)])
        raise DatasetNotFoundError(
            f"{self.dataset}: {len(lefts)} left view(s) ({self.left!r}) but {len(files)} {what} file(s) "
            f"({pattern!r}) under {str(root)!r}; first file without a partner: {str(root / first)!r}. "
            f"Expected layout:\n{self.layout}"
        )
