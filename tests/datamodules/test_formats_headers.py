"""What headers tell without decoding: size, channels, bit depth, and truncation, for every format read."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from datamodules import ImageHeader, UnreadableFileError, image_header, write_pfm


def _write(path, image) -> None:
    assert cv2.imwrite(str(path), image)


@pytest.mark.parametrize(
    "name, image, expected",
    [
        ("gt16.png", np.zeros((5, 7), np.uint16), ImageHeader(5, 7, 1, 16)),
        ("rgb.png", np.zeros((5, 7, 3), np.uint8), ImageHeader(5, 7, 3, 8)),
        ("rgb.jpg", np.zeros((5, 7, 3), np.uint8), ImageHeader(5, 7, 3, 8)),
        ("gray.pgm", np.zeros((5, 7), np.uint8), ImageHeader(5, 7, 1, 8)),
        ("gray16.pgm", np.zeros((5, 7), np.uint16), ImageHeader(5, 7, 1, 16)),
    ],
)
def test_header_matches_the_decoded_image(tmp_path, name, image, expected):
    _write(tmp_path / name, image)
    assert image_header(tmp_path / name) == expected


def test_pfm_header(tmp_path):
    write_pfm(tmp_path / "d.pfm", np.zeros((5, 7), np.float32))
    assert image_header(tmp_path / "d.pfm") == ImageHeader(5, 7, 1, 32)


@pytest.mark.parametrize("name", ["a.png", "a.jpg", "a.pgm", "a.pfm"])
@pytest.mark.parametrize("keep", [0.0, 0.3, 0.9])
def test_truncated_or_empty_files_are_one_line_naming_the_file(tmp_path, name, keep):
    path = tmp_path / name
    rng = np.random.default_rng(0)
    if name.endswith(".pfm"):
        write_pfm(path, rng.random((40, 50)).astype(np.float32))
    else:
        _write(path, rng.integers(0, 256, (40, 50), dtype=np.uint8))
    data = path.read_bytes()
    path.write_bytes(data[: int(len(data) * keep)])
    with pytest.raises(UnreadableFileError) as error:
        image_header(path)
    assert str(path) in str(error.value) and len(str(error.value).splitlines()) == 1
