"""File formats of the stereo datasets: PFM, KITTI uint16 PNG disparity, images, and cheap header checks.

Disparity readers return ``(disparity, valid)``: ``disparity`` float32 with 0 where invalid and ``valid`` a
bool mask, so that no caller has to know a format's own invalid marker (KITTI 0, PFM ``inf``).

Header functions (:func:`image_size`, :func:`image_header`) read a few bytes, not the pixels: the datamodules
check thousands of files in ``setup`` with them (existence, size, channels, bit depth, truncation) before any
training starts. PNG, JPEG, PGM/PPM and PFM headers are read; other formats are decoded.
"""

from __future__ import annotations

import contextlib
import logging
import os
import re
import tempfile
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import BinaryIO, NamedTuple

import numpy as np

from .pairs import DataError

__all__ = [
    "UnreadableFileError",
    "ImageHeader",
    "image_header",
    "read_pfm",
    "read_disparity_pfm",
    "write_pfm",
    "write_image",
    "atomic_write",
    "read_kitti_disparity",
    "write_kitti_disparity",
    "read_image",
    "read_gray",
    "image_size",
]

PathLike = str | os.PathLike
log = logging.getLogger(__name__)

_PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
_PFM_HEADER = re.compile(rb"^(PF|Pf)\s+(\d+)\s+(\d+)\s+([-+0-9.eE]+)\s")
# PGM (P5) / PPM (P6) header: magic, width, height, maxval, whitespace-separated, with optional "#" comments
_PNM_TOKEN = re.compile(rb"\s*(?:#[^\n]*\n\s*)*(\S+)")
# channels of each PNG colour type (gray, RGB, palette, gray + alpha, RGBA)
_PNG_CHANNELS = {0: 1, 2: 3, 3: 1, 4: 2, 6: 4}
# JPEG start-of-frame markers (baseline, progressive, ...): C0-CF except DHT C4, JPG C8, DAC CC
_JPEG_SOF = set(range(0xC0, 0xD0)) - {0xC4, 0xC8, 0xCC}


class ImageHeader(NamedTuple):
    """What an image file's header tells: ``(height, width, channels, bit_depth)`` (PFM: 32-bit float)."""

    height: int
    width: int
    channels: int
    bit_depth: int


class UnreadableFileError(DataError):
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


def read_disparity_pfm(path: PathLike) -> tuple[np.ndarray, np.ndarray]:
    """A left-aligned disparity PFM (Middlebury 2014, ETH3D, a user's own GT): ``(disparity, valid)``, ``(H, W)``.

    Valid where the stored value is finite and ``>= 0``: ``inf`` marks "unknown", and 0 is a disparity like any
    other (a point at infinity), unlike in PNG GT where 0 means "no GT". Negative values cannot be a disparity
    under ``x_right = x_left - d``; they are left out with a warning naming the file and their count.
    """
    data, valid = read_pfm(path)
    if data.ndim != 2:
        raise UnreadableFileError(f"{path}: a disparity PFM must be one-channel ('Pf'), this one has 3 ('PF')")
    negative = valid & (data < 0)
    if negative.any():
        log.warning(
            "%s: %d negative disparities left out of the GT (ssdm's convention: x_right = x_left - d, d >= 0)",
            path,
            int(negative.sum()),
        )
        valid &= ~negative
    return data, valid


# -- writing outputs whole or not at all ---------------------------------------------------------------

# temp files of unfinished writes: ".<name>.<random>.tmp" beside the target
TEMP_SUFFIX = ".tmp"


def atomic_write(path: PathLike, write: Callable[[BinaryIO], object], fsync: bool = True) -> Path:
    """``write(f)`` into a temp file in ``path``'s folder, flushed (and fsynced), then renamed over ``path``.

    A kill at any point leaves ``path`` either as it was or complete; the temp file is removed on any error
    (a SIGKILL can leave one ``.<name>.*.tmp``, never a partial ``path``). ``fsync`` also survives a power
    cut (checkpoints); outputs that can be made again skip it. The file gets the mode a plain ``open()``
    gives under the umask, not ``mkstemp``'s 0600.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, temp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=TEMP_SUFFIX, dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as f:
            write(f)
            f.flush()
            if fsync:
                os.fsync(f.fileno())
            if hasattr(os, "fchmod"):  # mkstemp's 0600: give the file the mode a plain open() would
                os.fchmod(f.fileno(), 0o666 & ~_umask())
        os.replace(temp, path)
    except BaseException as error:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(temp)
        if isinstance(error, OSError) and error.filename is None:  # a failed write names no file: this one
            error.filename = str(path)
        raise
    if not fsync:
        return path
    with contextlib.suppress(OSError):  # the rename itself reaches the disk with the folder's entry
        folder = os.open(path.parent, os.O_RDONLY)
        try:
            os.fsync(folder)
        finally:
            os.close(folder)
    return path


def _umask() -> int:
    """The process's umask, read without changing it where Linux tells it (``os.umask`` sets one)."""
    with contextlib.suppress(OSError, ValueError):
        with open("/proc/self/status") as status:
            for line in status:
                if line.startswith("Umask:"):
                    return int(line.split()[1], 8)
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


def write_image(path: PathLike, image: np.ndarray) -> Path:
    """``cv2.imwrite`` through :func:`atomic_write` (no fsync): the format from ``path``'s suffix.

    Raises:
        OSError: OpenCV cannot encode ``image`` as that format (names ``path``).
    """
    import cv2  # heavy import only when files are written

    path = Path(path)
    try:
        ok, encoded = cv2.imencode(path.suffix or ".png", image)
    except cv2.error:
        ok = False
    if not ok:
        raise OSError(
            f"could not write {path}: OpenCV cannot encode a {image.dtype} {image.shape} image as {path.suffix!r}"
        )
    return atomic_write(path, lambda f: f.write(encoded.tobytes()), fsync=False)


def write_pfm(path: PathLike, data: np.ndarray, valid: np.ndarray | None = None, little_endian: bool = True) -> None:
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
    atomic_write(path, lambda f: f.write(header + body), fsync=False)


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
    write_image(path, encoded)


# -- images -------------------------------------------------------------------------------------------


def _png_header(path: PathLike) -> ImageHeader:
    with open(path, "rb") as f:
        head = f.read(26)
        size = os.fstat(f.fileno()).st_size
        f.seek(max(0, size - 64))
        tail = f.read()
    if len(head) < 26 or head[:8] != _PNG_SIGNATURE or head[12:16] != b"IHDR":
        raise UnreadableFileError(f"{path}: not a PNG file (bad signature or header)")
    # the IEND chunk closes every complete PNG: its absence means a truncated download
    if b"IEND" not in tail:
        raise UnreadableFileError(f"{path}: truncated PNG (no IEND chunk at its end)")
    width = int.from_bytes(head[16:20], "big")
    height = int.from_bytes(head[20:24], "big")
    depth, colour = head[24], head[25]
    if colour not in _PNG_CHANNELS or width == 0 or height == 0:
        raise UnreadableFileError(f"{path}: bad PNG header ({width}x{height}, colour type {colour})")
    return ImageHeader(height, width, _PNG_CHANNELS[colour], depth)


def _pnm_header(path: PathLike) -> ImageHeader:
    with open(path, "rb") as f:
        head = f.read(512)
    tokens, end = [], 0
    for _ in range(4):
        match = _PNM_TOKEN.match(head, end)
        if match is None:
            break
        tokens.append(match.group(1))
        end = match.end()
    if len(tokens) < 4 or not all(t.isdigit() for t in tokens[1:]) or end >= len(head):
        raise UnreadableFileError(f"{path}: bad PGM/PPM header {head[:24]!r} (expected P5/P6 width height maxval)")
    width, height, maxval = (int(t) for t in tokens[1:])
    channels, depth = (1 if tokens[0] == b"P5" else 3), (8 if maxval < 256 else 16)
    if width == 0 or height == 0 or not 0 < maxval < 65536:
        raise UnreadableFileError(f"{path}: bad PGM/PPM header ({width}x{height}, maxval {maxval})")
    expected = end + 1 + width * height * channels * depth // 8  # one whitespace byte, then the pixels
    actual = os.path.getsize(path)
    if actual < expected:
        raise UnreadableFileError(f"{path}: truncated PGM/PPM: {actual} bytes, its header needs {expected}")
    return ImageHeader(height, width, channels, depth)


def _jpeg_header(path: PathLike) -> ImageHeader:
    with open(path, "rb") as f:
        data = f.read(1 << 16)
        size = os.fstat(f.fileno()).st_size
        f.seek(max(0, size - 64))
        tail = f.read()
    k = 2
    while k + 9 < len(data):
        if data[k] != 0xFF:
            break
        marker, length = data[k + 1], int.from_bytes(data[k + 2 : k + 4], "big")
        if marker in _JPEG_SOF:
            depth, height, width, channels = (
                data[k + 4],
                *(int.from_bytes(data[j : j + 2], "big") for j in (k + 5, k + 7)),
                data[k + 9],
            )
            if b"\xff\xd9" not in tail:
                raise UnreadableFileError(f"{path}: truncated JPEG (no end-of-image marker at its end)")
            return ImageHeader(height, width, channels, depth)
        k += 2 + length
    raise UnreadableFileError(f"{path}: bad JPEG header (no frame header in its first 64 KiB)")


def image_header(path: PathLike) -> ImageHeader:
    """What the header of an image or PFM says (PNG, JPEG, PGM/PPM, PFM), else what decoding it gives.

    Raises:
        FileNotFoundError: the file is missing.
        UnreadableFileError: the header is malformed or the file is truncated.
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"missing file: {path}")
    try:
        return _image_header(path)
    except PermissionError as error:
        raise UnreadableFileError(
            f"{path}: cannot be read ({error.strerror or 'permission denied'}): check its permissions"
        ) from None


def _image_header(path: Path) -> ImageHeader:
    with open(path, "rb") as f:
        magic = f.read(8)
    if magic == _PNG_SIGNATURE:
        return _png_header(path)
    if not magic:
        raise UnreadableFileError(f"{path}: empty file (0 bytes)")
    if path.suffix.lower() == ".png":
        raise UnreadableFileError(f"{path}: not a PNG file (its first bytes are {magic!r})")
    if magic[:2] in (b"PF", b"Pf"):
        height, width, channels, _, _ = _pfm_header(path, open(path, "rb").read(256))
        _pfm_size(path)
        return ImageHeader(height, width, channels, 32)
    if magic[:2] in (b"P5", b"P6"):
        return _pnm_header(path)
    if magic[:3] == b"\xff\xd8\xff":
        return _jpeg_header(path)
    image = read_image(path)
    return ImageHeader(
        image.shape[0], image.shape[1], 1 if image.ndim == 2 else image.shape[2], image.dtype.itemsize * 8
    )


def image_size(path: PathLike) -> tuple[int, int]:
    """``(H, W)`` of an image or PFM from its header (:func:`image_header`).

    Raises:
        FileNotFoundError: the file is missing.
        UnreadableFileError: the header is malformed or the file is truncated.
    """
    header = image_header(path)
    return header.height, header.width


@contextlib.contextmanager
def _libjpeg_warnings() -> Iterator[list[str]]:
    """The lines libjpeg writes to the process's stderr (fd 2) inside the block: its "Corrupt JPEG data"
    warnings are all a decoder tells of garbled scan data behind an intact end marker (OpenCV still returns
    an image). Lines that are not libjpeg's are written back to stderr."""
    import sys

    lines: list[str] = []
    try:
        sys.stderr.flush()
        saved = os.dup(2)
    except (OSError, ValueError):  # no fd 2 to borrow (an embedded interpreter): decode without the check
        yield lines
        return
    with tempfile.TemporaryFile() as capture:
        os.dup2(capture.fileno(), 2)
        try:
            yield lines
        finally:
            os.dup2(saved, 2)
            os.close(saved)
            capture.seek(0)
            text = capture.read().decode(errors="replace")
            lines.extend(text.splitlines())
            others = [line for line in lines if "JPEG" not in line]
            if others:
                print("\n".join(others), file=sys.stderr)


def read_image(path: PathLike) -> np.ndarray:
    """Decode an image file as stored: ``(H, W)`` or ``(H, W, 3)`` RGB, uint8 or uint16; PFM as float32.

    Raises:
        FileNotFoundError: the file is missing.
        UnreadableFileError: it exists but does not decode (the message names the path).
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"missing file: {path}")
    if not os.access(path, os.R_OK):  # OpenCV would say only that it cannot decode it
        raise UnreadableFileError(f"{path}: cannot be read (permission denied): check its permissions")
    if path.suffix.lower() == ".pfm":
        data, valid = read_pfm(path)
        data[~valid] = np.nan  # an image has no "unknown" pixels: kept, for to_gray to refuse with their place
        return data
    import cv2  # heavy import only when pixels are decoded

    with open(path, "rb") as f:
        jpeg = f.read(3) == b"\xff\xd8\xff"
    try:
        with _libjpeg_warnings() if jpeg else contextlib.nullcontext([]) as warned:
            image = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    except cv2.error as error:  # pragma: no cover - depends on the codec
        raise UnreadableFileError(f"{path}: cannot decode: {error}") from error
    corrupt = [line for line in warned if "Corrupt JPEG data" in line or "Premature end of JPEG" in line]
    if corrupt:
        raise UnreadableFileError(
            f"{path}: corrupt JPEG data (libjpeg: {corrupt[0].strip()}): it decodes to a garbled image; "
            "export or download it again"
        )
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
        return to_gray(image.astype(np.float32) / 257.0, str(path))
    return to_gray(image, str(path))
