"""File formats of the stereo datasets: PFM, KITTI uint16 PNG disparity, images, and cheap header checks.

Disparity readers return ``(disparity, valid)``: ``disparity`` float32 with 0 where invalid and ``valid`` a
bool mask, so that no caller has to know a format's own invalid marker (KITTI 0, PFM ``inf``).

Header functions (:func:`image_size`) read a few bytes, not the pixels: the datamodules check thousands of files
in ``setup`` with them (existence, size, truncation) before any training starts.
"""

from __future__ import annotations

import os
import re
from pathlib import Path

import numpy as np

__all__ = [
    "UnreadableFileError",
    "read_pfm",
    "write_pfm",
    "read_kitti_disparity",
    "write_kitti_disparity",
    "read_image",
    "read_gray",
    "image_size",
]

PathLike = str | os.PathLike

_PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
_PFM_HEADER = re.compile(rb"^(PF|Pf)\s+(\d+)\s+(\d+)\s+([-+0-9.eE]+)\s")


class UnreadableFileError(ValueError):
    """A dataset file exists but cannot be decoded (truncated, corrupt, or of an unexpected kind)."""


# -- PFM ----------------------------------------------------------------------------------------------


def _pfm_header(path: PathLike, head: bytes) -> tuple[int, int, int, bool, int]:
    """``(height, width, channels, little_endian, data_offset)`` from the first bytes of a PFM file."""
    match = _PFM_HEADER.match(head)
    if match is None:
        raise UnreadableFileError(f"{path}: not a PFM file (expected a 'PF' or 'Pf' header, got {head[:16]!r})")
    kind, width, height, scale = match.groups()
    try:
        scale_value = float(scale)
    except ValueError:
        raise UnreadableFileError(f"{path}: bad PFM scale {scale!r}") from None
    if scale_value == 0:
        raise UnreadableFileError(f"{path}: PFM scale must be non-zero (its sign gives the byte order)")
    # a negative scale means little-endian; exactly one whitespace byte separates the header from the data
    return int(height), int(width), 3 if kind == b"PF" else 1, scale_value < 0, match.end()


def _pfm_size(path: PathLike) -> tuple[int, int]:
    with open(path, "rb") as f:
        head = f.read(256)
    height, width, channels, _, offset = _pfm_header(path, head)
    expected = offset + height * width * channels * 4
    actual = os.path.getsize(path)
    if actual < expected:
        raise UnreadableFileError(f"{path}: truncated PFM: {actual} bytes, its header needs {expected}")
    return height, width


def read_pfm(path: PathLike) -> tuple[np.ndarray, np.ndarray]:
    """Read a PFM file (either byte order, rows stored bottom-up).

    Returns:
        ``(data, valid)``: ``data`` float32 ``(H, W)`` for ``Pf`` or ``(H, W, 3)`` for ``PF``, top row first,
        with non-finite values (``inf``, Middlebury's "unknown") replaced by 0; ``valid`` bool, same shape,
        where the stored value was finite.
    """
    with open(path, "rb") as f:
        raw = f.read()
    height, width, channels, little, offset = _pfm_header(path, raw[:256])
    count = height * width * channels
    if len(raw) - offset < count * 4:
        raise UnreadableFileError(
            f"{path}: truncated PFM: {len(raw) - offset} data bytes, its header {width}x{height}x{channels} "
            f"needs {count * 4}"
        )
    data = np.frombuffer(raw, dtype="<f4" if little else ">f4", count=count, offset=offset)
    shape = (height, width, 3) if channels == 3 else (height, width)
    data = np.flipud(data.reshape(shape)).astype(np.float32)
    valid = np.isfinite(data)
    data[~valid] = 0.0
    return data, valid


def write_pfm(
    path: PathLike, data: np.ndarray, valid: np.ndarray | None = None, little_endian: bool = True
) -> None:
    """Write ``data`` ``(H, W)`` (``Pf``) or ``(H, W, 3)`` (``PF``) as PFM; ``inf`` where ``valid`` is False.

    The inverse of :func:`read_pfm` for finite values.
    """
    data = np.asarray(data, dtype=np.float32)
    if data.ndim == 2:
        kind = b"Pf"
    elif data.ndim == 3 and data.shape[2] == 3:
        kind = b"PF"
    else:
        raise ValueError(f"write_pfm expects an (H, W) or (H, W, 3) array, got shape {data.shape}")
    if valid is not None:
        valid = np.asarray(valid, dtype=bool)
        if valid.shape != data.shape:
            raise ValueError(f"valid has shape {valid.shape}, data {data.shape}")
        data = np.where(valid, data, np.float32(np.inf))
    height, width = data.shape[:2]
    header = kind + b"\n%d %d\n%s\n" % (width, height, b"-1.0" if little_endian else b"1.0")
    body = np.flipud(data).astype("<f4" if little_endian else ">f4").tobytes()
    with open(path, "wb") as f:
        f.write(header + body)


# -- KITTI disparity PNG ------------------------------------------------------------------------------


def read_kitti_disparity(path: PathLike) -> tuple[np.ndarray, np.ndarray]:
    """KITTI ground truth: uint16 PNG, ``d = value / 256``, 0 = no ground truth.

    Returns:
        ``(disparity, valid)``: ``(H, W)`` float32 and bool.
    """
    value = read_image(path)
    if value.dtype != np.uint16 or value.ndim != 2:
        raise UnreadableFileError(
            f"{path}: a KITTI disparity must be a one-channel uint16 PNG, got {value.dtype} of shape {value.shape}"
        )
    valid = value > 0
    return (value.astype(np.float32) / 256.0), valid


def write_kitti_disparity(path: PathLike, disparity: np.ndarray, valid: np.ndarray | None = None) -> None:
    """Write ``(H, W)`` disparities in [0, 256) as a KITTI uint16 PNG (0 where ``valid`` is False).

    Valid disparities below 1/256 are stored as 1 so that they stay valid.
    """
    import cv2  # heavy import only when files are written

    disparity = np.asarray(disparity, dtype=np.float64)
    if disparity.ndim != 2:
        raise ValueError(f"write_kitti_disparity expects an (H, W) array, got shape {disparity.shape}")
    valid = disparity > 0 if valid is None else np.asarray(valid, dtype=bool)
    if valid.shape != disparity.shape:
        raise ValueError(f"valid has shape {valid.shape}, disparity {disparity.shape}")
    values = disparity[valid]
    if values.size and (values.min() < 0 or values.max() >= 256):
        raise ValueError(f"KITTI PNG stores disparities in [0, 256), got [{values.min()}, {values.max()}]")
    encoded = np.where(valid, np.clip(np.round(disparity * 256.0), 1, 65535), 0).astype(np.uint16)
    if not cv2.imwrite(str(path), encoded):
        raise OSError(f"could not write {path}")


# -- images -------------------------------------------------------------------------------------------


def _png_size(path: PathLike) -> tuple[int, int]:
    with open(path, "rb") as f:
        head = f.read(24)
        size = os.fstat(f.fileno()).st_size
        f.seek(max(0, size - 64))
        tail = f.read()
    if len(head) < 24 or head[:8] != _PNG_SIGNATURE or head[12:16] != b"IHDR":
        raise UnreadableFileError(f"{path}: not a PNG file (bad signature or header)")
    # the IEND chunk closes every complete PNG: its absence means a truncated download
    if b"IEND" not in tail:
        raise UnreadableFileError(f"{path}: truncated PNG (no IEND chunk at its end)")
    width = int.from_bytes(head[16:20], "big")
    height = int.from_bytes(head[20:24], "big")
    return height, width


def image_size(path: PathLike) -> tuple[int, int]:
    """``(H, W)`` of an image or PFM from its header (PNG, PFM), else by decoding it.

    Raises:
        FileNotFoundError: the file is missing.
        UnreadableFileError: the header is malformed or the file is truncated.
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"missing file: {path}")
    with open(path, "rb") as f:
        magic = f.read(8)
    if magic == _PNG_SIGNATURE:
        return _png_size(path)
    if magic[:2] in (b"PF", b"Pf"):
        return _pfm_size(path)
    return read_image(path).shape[:2]


def read_image(path: PathLike) -> np.ndarray:
    """Decode an image file as stored: ``(H, W)`` or ``(H, W, 3)`` RGB, uint8 or uint16; PFM as float32.

    Raises:
        FileNotFoundError: the file is missing.
        UnreadableFileError: it exists but does not decode (the message names the path).
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"missing file: {path}")
    if path.suffix.lower() == ".pfm":
        return read_pfm(path)[0]
    import cv2  # heavy import only when pixels are decoded

    try:
        image = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    except cv2.error as error:  # pragma: no cover - depends on the codec
        raise UnreadableFileError(f"{path}: cannot decode: {error}") from error
    if image is None:
        raise UnreadableFileError(f"{path}: cannot decode (corrupt, truncated or not an image)")
    if image.ndim == 3:
        if image.shape[2] == 4:
            image = image[..., :3]
        image = np.ascontiguousarray(image[..., ::-1])  # OpenCV decodes BGR
    return image


def read_gray(path: PathLike) -> np.ndarray:
    """An image as ``(H, W)`` float32 gray in [0, 255]: colour becomes ITU-R 601 luma, 16-bit is rescaled."""
    from .pairs import to_gray

    image = read_image(path)
    if image.dtype == np.uint16:
        return to_gray(image.astype(np.float32) / 257.0)
    return to_gray(image)
