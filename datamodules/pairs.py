"""The in-memory stereo pair every dataset produces, and MC-CNN's per-image normalisation."""

from __future__ import annotations

import numbers
from collections import OrderedDict
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

__all__ = [
    "check_max_disparity",
    "StereoPair",
    "LazyStereoPair",
    "GroundTruth",
    "photometric_error",
    "check_gt_scale",
    "to_gray",
    "normalize_image",
    "DatasetNotFoundError",
    "DataError",
]

# (disparity, valid, nonocc), each (H, W): what a ground-truth loader returns
GroundTruth = tuple[np.ndarray, np.ndarray, np.ndarray]


class DataError(ValueError):
    """A dataset's file or setting that cannot be used (a size mismatch, a bad range, a file that does not
    decode); the message names the file or the value and what was expected. The ``ssdm`` command prints it
    as one line."""


class DatasetNotFoundError(FileNotFoundError):
    """A dataset root or one of its files is missing; the message names the root, the file and the layout."""


def check_max_disparity(max_disparity: object, width: int | None = None, where: str | None = None) -> int:
    """``max_disparity`` as an int, after the one range check every dataset and pair shares.

    An integer >= 1 and, where the image ``width`` is known, below it: disparities 0..max_disparity are
    searched, and a left pixel at x matches x - d in the right image. Called on a setting before any file is
    read (no width), and on each pair once its size is known.

    Raises:
        DataError: ``"<where>: max_disparity 228 must be in [1, image width 80)"``; without a width,
            ``"max_disparity must be an int >= 1, got 0"``.
    """
    prefix = f"{where}: " if where else ""
    if isinstance(max_disparity, bool) or not isinstance(max_disparity, numbers.Integral):
        raise DataError(f"{prefix}max_disparity must be an int >= 1, got {max_disparity!r}")
    value = int(max_disparity)
    if width is None and value < 1:
        raise DataError(f"{prefix}max_disparity must be an int >= 1, got {value!r}")
    if width is not None and not 1 <= value < width:
        raise DataError(f"{prefix}max_disparity {value} must be in [1, image width {width})")
    return value


@dataclass
class StereoPair:
    """One rectified pair, gray, with optional ground truth aligned to the left image (x_right = x_left - d).

    Attributes:
        name: identifies the pair in logs and tables (e.g. ``"kitti2015/training/000000_10"``).
        left, right: ``(H, W)`` float32 gray images, raw intensities in [0, 255].
        max_disparity: largest disparity searched, in ``[1, W)``.
        disparity: ``(H, W)`` float32 ground truth, 0 where invalid; None without GT.
        valid: ``(H, W)`` bool, where GT exists.
        nonocc: ``(H, W)`` bool, valid and non-occluded (equals ``valid`` where the dataset has no mask).
    """

    name: str
    left: np.ndarray
    right: np.ndarray
    max_disparity: int
    disparity: np.ndarray | None = None
    valid: np.ndarray | None = None
    nonocc: np.ndarray | None = None

    def __post_init__(self) -> None:
        if self.left.shape != self.right.shape:
            raise DataError(
                f"{self.name}: left and right images differ in size: {self.left.shape} vs {self.right.shape}"
            )
        if self.left.ndim != 2:
            raise DataError(f"{self.name}: expected gray (H, W) images, got shape {self.left.shape}")
        self.max_disparity = check_max_disparity(self.max_disparity, self.left.shape[1], self.name)
        for field in ("disparity", "valid", "nonocc"):
            value = getattr(self, field)
            if value is not None and value.shape != self.left.shape:
                raise DataError(f"{self.name}: {field} has size {value.shape}, the images {self.left.shape}")
        if self.disparity is not None and self.valid is None:
            self.valid = self.disparity > 0
        if self.valid is not None and self.nonocc is None:
            self.nonocc = self.valid.copy()

    @property
    def has_gt(self) -> bool:
        return self.disparity is not None

    @property
    def shape(self) -> tuple[int, int]:
        """``(H, W)`` of the images."""
        return self.left.shape

    def load(self) -> StereoPair:
        """The decoded pair: itself (a :class:`LazyStereoPair` decodes its files here)."""
        return self


# decoded pairs behind LazyStereoPair's array attributes: a few, so that reading .left then .right decodes once
_RECENT: OrderedDict[tuple, StereoPair] = OrderedDict()
_RECENT_SIZE = 4


class LazyStereoPair:
    """A pair known by its files, decoded on :meth:`load`: what the file datamodules return.

    ``setup`` validates every file (existence, header size, truncation) when it builds these, so that a
    dataset of thousands of pairs is checked in seconds and decoded only when a worker needs a pair.
    It behaves as a :class:`StereoPair` (``left``, ``right``, ``disparity``... decode on access).

    Args:
        name: as :attr:`StereoPair.name`.
        shape: ``(H, W)`` read from the headers.
        max_disparity: largest disparity searched, in ``[1, W)``.
        load_left, load_right: picklable callables returning ``(H, W)`` float32 gray images.
        load_gt: picklable callable returning ``(disparity, valid, nonocc)``, or None without GT.
        files: the paths behind the pair, for messages.
    """

    def __init__(
        self,
        name: str,
        shape: tuple[int, int],
        max_disparity: int,
        load_left: Callable[[], np.ndarray],
        load_right: Callable[[], np.ndarray],
        load_gt: Callable[[], GroundTruth] | None = None,
        files: tuple[str, ...] = (),
    ) -> None:
        self.name = name
        self.shape = tuple(shape)
        self.max_disparity = check_max_disparity(max_disparity, self.shape[1], name)
        self.load_left = load_left
        self.load_right = load_right
        self.load_gt = load_gt
        self.files = tuple(files)

    @property
    def has_gt(self) -> bool:
        return self.load_gt is not None

    def load(self) -> StereoPair:
        """Decode the files into a :class:`StereoPair` (its checks re-run on the decoded arrays)."""
        disparity = valid = nonocc = None
        if self.load_gt is not None:
            disparity, valid, nonocc = self.load_gt()
        pair = StereoPair(self.name, self.load_left(), self.load_right(), self.max_disparity, disparity, valid, nonocc)
        if pair.shape != self.shape:
            raise DataError(f"{self.name}: decoded size {pair.shape} differs from the header's {self.shape}")
        if pair.has_gt:
            check_gt_scale(pair, self.files[2] if len(self.files) > 2 else None)
        return pair

    def _decoded(self) -> StereoPair:
        key = (self.name, self.files, self.max_disparity)
        if key not in _RECENT:
            _RECENT[key] = self.load()
            while len(_RECENT) > _RECENT_SIZE:
                _RECENT.popitem(last=False)
        return _RECENT[key]

    left = property(lambda self: self._decoded().left)
    right = property(lambda self: self._decoded().right)
    disparity = property(lambda self: self._decoded().disparity)
    valid = property(lambda self: self._decoded().valid)
    nonocc = property(lambda self: self._decoded().nonocc)

    def __repr__(self) -> str:
        return f"LazyStereoPair({self.name!r}, shape={self.shape}, max_disparity={self.max_disparity})"


def to_gray(image: np.ndarray, name: str = "image") -> np.ndarray:
    """``(H, W)`` or ``(H, W, 3)`` RGB -> ``(H, W)`` float32 luma (ITU-R 601, as OpenCV's RGB2GRAY).

    Raises:
        DataError: another shape, or a float image with NaN or infinite pixels (its per-image normalisation
            would turn every pixel into NaN and every disparity into 0); ``name`` (a path) leads the message.
    """
    image = np.asarray(image)
    if image.ndim == 2:
        gray = image.astype(np.float32)
    elif image.ndim == 3 and image.shape[2] in (3, 4):
        rgb = image[..., :3].astype(np.float32)
        gray = (0.299 * rgb[..., 0] + 0.587 * rgb[..., 1] + 0.114 * rgb[..., 2]).astype(np.float32)
    else:
        raise DataError(f"{name}: expected an (H, W) or (H, W, 3) image, got shape {image.shape}")
    if image.dtype.kind == "f" and not np.isfinite(gray).all():
        bad = np.argwhere(~np.isfinite(gray))
        raise DataError(
            f"{name}: {len(bad)} of {gray.size} pixels are NaN or infinite (the first at row {bad[0][0]}, "
            f"column {bad[0][1]}); fill them (e.g. with the image's mean) before matching"
        )
    return gray


def normalize_image(image: np.ndarray, eps: float = 1e-6) -> np.ndarray:
    """Per-image zero mean, unit standard deviation (MC-CNN). A flat image maps to zeros, not NaN."""
    image = image.astype(np.float32)
    std = float(image.std())
    return ((image - image.mean()) / max(std, eps)).astype(np.float32)


# GT whose photometric error is above this share of d = 0's fits the images no better than no GT: on
# Motorcycle the true GT gives 0.20x, the same GT at a wrong scale (/256: an 8-bit PNG read as KITTI's) 0.995x
_GT_NO_BETTER = 0.9


def check_gt_scale(pair: StereoPair, file: str | None = None) -> None:
    """Refuse GT at a scale that cannot be right, which would be scored silently: a valid disparity at or
    beyond the image width (no right pixel matches it), or GT whose photometric error
    (:func:`photometric_error`) is no better than that of ``d = 0`` (GT 256x too small is all below 1 px).

    Raises:
        DataError: naming the pair and ``file``, the values, and the setting to look at.
    """
    what = f"{pair.name}: ground truth" + (f" {file}" if file else "")
    values = pair.disparity[pair.valid]
    if values.size == 0:
        return
    width = pair.shape[1]
    if float(values.max()) >= width:
        raise DataError(
            f"{what} holds disparities up to {float(values.max()):g} on a {width} px wide image (every one must be "
            "in [0, width)): a wrong scale (disparity_scale, or a PFM of another unit)?"
        )
    at_zero = photometric_error(pair, 0.0)
    if not at_zero >= 1.0:  # flat or tiny images: the test tells nothing
        return
    at_gt = photometric_error(pair)
    if at_gt > _GT_NO_BETTER * at_zero:
        raise DataError(
            f"{what} fits the images no better than disparity 0 (mean |L(x) - R(x - d)| {at_gt:.1f} against "
            f"{at_zero:.1f}; its values {float(values.min()):g}..{float(values.max()):g} px): a wrong scale "
            "(disparity_scale: 256 for KITTI-style 16-bit PNG, 1 for 8-bit) or the views swapped?"
        )


def photometric_error(pair: StereoPair, disparity: np.ndarray | float | None = None) -> float:
    """Mean ``|L(x) - R(x - d)|`` over the pair's valid pixels whose match lies inside the right image.

    A check that a dataset's GT follows the x_right = x_left - d convention: it should be far smaller at
    ``d = GT`` (``disparity=None``) than at ``d = 0``. ``R`` is linearly interpolated for fractional ``d``.

    Args:
        pair: a pair with GT (lazy pairs are decoded).
        disparity: ``(H, W)`` or a scalar disparity to test; None uses the GT.
    """
    pair = pair.load()
    if not pair.has_gt:
        raise DataError(f"{pair.name}: photometric_error needs ground truth (for the valid mask)")
    height, width = pair.shape
    d = pair.disparity if disparity is None else np.broadcast_to(np.float32(disparity), pair.shape)
    x = np.arange(width, dtype=np.float32)[None, :] - d
    inside = pair.valid & (x >= 0) & (x <= width - 1)
    rows = np.broadcast_to(np.arange(height)[:, None], pair.shape)[inside]
    xs = x[inside]
    x0 = np.floor(xs).astype(np.int64)
    x1 = np.minimum(x0 + 1, width - 1)
    t = xs - x0
    right = (1 - t) * pair.right[rows, x0] + t * pair.right[rows, x1]
    if right.size == 0:
        return float("nan")
    return float(np.abs(pair.left[inside] - right).mean())
