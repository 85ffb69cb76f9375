"""The in-memory stereo pair every dataset produces, and MC-CNN's per-image normalisation."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["StereoPair", "to_gray", "normalize_image", "DatasetNotFoundError"]


class DatasetNotFoundError(FileNotFoundError):
    """A dataset root or one of its files is missing; the message names the root, the file and the layout."""


@dataclass
class StereoPair:
    """One rectified pair, gray, with optional ground truth aligned to the left image (x_right = x_left - d).

    Attributes:
        name: identifies the pair in logs and tables (e.g. ``"kitti2015/training/000000_10"``).
        left, right: ``(H, W)`` float32 gray images, raw intensities in [0, 255].
        max_disparity: largest disparity searched, ``< W``.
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
            raise ValueError(
                f"{self.name}: left and right images differ in size: {self.left.shape} vs {self.right.shape}"
            )
        if self.left.ndim != 2:
            raise ValueError(f"{self.name}: expected gray (H, W) images, got shape {self.left.shape}")
        width = self.left.shape[1]
        if not 0 <= self.max_disparity < width:
            raise ValueError(f"{self.name}: max_disparity {self.max_disparity} must be in [0, width={width})")
        for field in ("disparity", "valid", "nonocc"):
            value = getattr(self, field)
            if value is not None and value.shape != self.left.shape:
                raise ValueError(
                    f"{self.name}: {field} has size {value.shape}, the images {self.left.shape}"
                )
        if self.disparity is not None and self.valid is None:
            self.valid = self.disparity > 0
        if self.valid is not None and self.nonocc is None:
            self.nonocc = self.valid.copy()

    @property
    def has_gt(self) -> bool:
        return self.disparity is not None


def to_gray(image: np.ndarray) -> np.ndarray:
    """``(H, W)`` or ``(H, W, 3)`` RGB -> ``(H, W)`` float32 luma (ITU-R 601, as OpenCV's RGB2GRAY)."""
    image = np.asarray(image)
    if image.ndim == 2:
        return image.astype(np.float32)
    if image.ndim == 3 and image.shape[2] in (3, 4):
        rgb = image[..., :3].astype(np.float32)
        return (0.299 * rgb[..., 0] + 0.587 * rgb[..., 1] + 0.114 * rgb[..., 2]).astype(np.float32)
    raise ValueError(f"expected an (H, W) or (H, W, 3) image, got shape {image.shape}")


def normalize_image(image: np.ndarray, eps: float = 1e-6) -> np.ndarray:
    """Per-image zero mean, unit standard deviation (MC-CNN). A flat image maps to zeros, not NaN."""
    image = image.astype(np.float32)
    std = float(image.std())
    return ((image - image.mean()) / max(std, eps)).astype(np.float32)
