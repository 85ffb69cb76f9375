"""Round-trips and error messages of datamodules.formats (PFM, KITTI uint16 PNG, image headers)."""

from __future__ import annotations

import numpy as np
import pytest

from datamodules.formats import (
    TEMP_SUFFIX,
    UnreadableFileError,
    atomic_write,
    image_size,
    read_disparity_pfm,
    read_gray,
    read_image,
    read_kitti_disparity,
    read_pfm,
    write_image,
    write_kitti_disparity,
    write_pfm,
)


@pytest.mark.parametrize("little_endian", [True, False])
@pytest.mark.parametrize("shape", [(5, 7), (4, 6, 3)])
def test_pfm_round_trip(tmp_path, little_endian, shape):
    rng = np.random.default_rng(0)
    data = rng.uniform(0.5, 100.0, size=shape).astype(np.float32)
    valid = rng.random(shape) > 0.3
    path = tmp_path / "x.pfm"
    write_pfm(path, data, valid, little_endian=little_endian)
    back, back_valid = read_pfm(path)
    np.testing.assert_array_equal(back_valid, valid)
    np.testing.assert_array_equal(back, np.where(valid, data, 0))
    assert back.dtype == np.float32 and back.shape == shape
    assert image_size(path) == shape[:2]


@pytest.mark.parametrize("little_endian", [True, False])
def test_pfm_layout_bottom_up_and_endianness(tmp_path, little_endian):
    # a hand-written file: rows are stored bottom-up, the scale's sign gives the byte order
    rows = np.array([[1, 2, 3], [4, 5, np.inf]], dtype=np.float32)  # top row first
    order = "<f4" if little_endian else ">f4"
    raw = b"Pf\n3 2\n%s\n" % (b"-1.0" if little_endian else b"1.0") + rows[::-1].astype(order).tobytes()
    (tmp_path / "h.pfm").write_bytes(raw)
    data, valid = read_pfm(tmp_path / "h.pfm")
    np.testing.assert_array_equal(data, [[1, 2, 3], [4, 5, 0]])
    np.testing.assert_array_equal(valid, [[True, True, True], [True, True, False]])


def test_pfm_truncated_and_garbage(tmp_path):
    path = tmp_path / "t.pfm"
    write_pfm(path, np.ones((4, 4), np.float32))
    path.write_bytes(path.read_bytes()[:-5])
    with pytest.raises(UnreadableFileError, match=r"t\.pfm: truncated PFM"):
        read_pfm(path)
    with pytest.raises(UnreadableFileError, match="truncated PFM"):
        image_size(path)
    (tmp_path / "g.pfm").write_bytes(b"P6\n1 1\n255\n\x00\x00\x00")
    with pytest.raises(UnreadableFileError, match=r"g\.pfm: not a PFM"):
        read_pfm(tmp_path / "g.pfm")


def test_disparity_pfm_keeps_zero_drops_negative_and_unknown(tmp_path, caplog):
    # in a PFM inf marks "unknown"; 0 is a disparity (a point at infinity), not "no GT" as in a PNG
    data = np.array([[0.0, 2.5, np.inf], [-1.0, 0.0, 7.0]], np.float32)
    path = tmp_path / "disp0.pfm"
    write_pfm(path, np.nan_to_num(data, posinf=0.0), np.isfinite(data))
    with caplog.at_level("WARNING", logger="datamodules.formats"):
        disparity, valid = read_disparity_pfm(path)
    assert valid.tolist() == [[True, True, False], [False, True, True]]
    assert disparity[valid].tolist() == [0.0, 2.5, 0.0, 7.0]
    assert "disp0.pfm: 1 negative disparities left out" in caplog.text
    write_pfm(tmp_path / "rgb.pfm", np.zeros((2, 3, 3), np.float32))
    with pytest.raises(UnreadableFileError, match=r"rgb\.pfm: a disparity PFM must be one-channel"):
        read_disparity_pfm(tmp_path / "rgb.pfm")


def test_write_pfm_rejects_bad_shape(tmp_path):
    with pytest.raises(ValueError, match="expects an"):
        write_pfm(tmp_path / "x.pfm", np.zeros((2, 2, 2)))


def test_outputs_are_written_whole_or_not_at_all(tmp_path):
    # a write cut short (an error, Ctrl-C) leaves the file that was there as it was, and no temp file
    target = tmp_path / "d.pfm"
    write_pfm(target, np.ones((3, 4), np.float32))
    before = target.read_bytes()

    def half_then_interrupted(f):
        f.write(before[: len(before) // 2])
        raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        atomic_write(target, half_then_interrupted)
    assert target.read_bytes() == before and not list(tmp_path.glob(f".*{TEMP_SUFFIX}"))
    # images go the same way; one OpenCV cannot encode names the file
    write_image(tmp_path / "m.png", np.full((3, 4), 255, np.uint8))
    np.testing.assert_array_equal(read_image(tmp_path / "m.png"), np.full((3, 4), 255, np.uint8))
    with pytest.raises(OSError, match=r"could not write .*x\.png: OpenCV cannot encode a float64 \(4, 4, 5\)"):
        write_image(tmp_path / "x.png", np.zeros((4, 4, 5)))
    assert sorted(p.name for p in tmp_path.iterdir()) == ["d.pfm", "m.png"]


def test_kitti_png_round_trip(tmp_path):
    rng = np.random.default_rng(1)
    disparity = rng.uniform(0, 200, size=(6, 9)).astype(np.float32)
    valid = rng.random((6, 9)) > 0.4
    path = tmp_path / "d.png"
    write_kitti_disparity(path, disparity, valid)
    raw = read_image(path)
    assert raw.dtype == np.uint16
    back, back_valid = read_kitti_disparity(path)
    np.testing.assert_array_equal(back_valid, valid)
    np.testing.assert_allclose(back[valid], disparity[valid], atol=0.5 / 256 + 1e-6)
    assert (back[~valid] == 0).all()
    assert image_size(path) == (6, 9)


def test_kitti_png_errors(tmp_path):
    with pytest.raises(ValueError, match=r"\[0, 256\)"):
        write_kitti_disparity(tmp_path / "x.png", np.full((2, 2), 300.0))
    import cv2

    cv2.imwrite(str(tmp_path / "u8.png"), np.ones((3, 3), np.uint8))
    with pytest.raises(UnreadableFileError, match=r"u8\.png: a KITTI disparity must be a one-channel uint16"):
        read_kitti_disparity(tmp_path / "u8.png")


def test_png_truncated_and_missing(tmp_path):
    import cv2

    path = tmp_path / "im.png"
    cv2.imwrite(str(path), np.random.default_rng(0).integers(0, 255, (20, 30, 3), dtype=np.uint8))
    assert image_size(path) == (20, 30)
    path.write_bytes(path.read_bytes()[: len(path.read_bytes()) // 2])
    with pytest.raises(UnreadableFileError, match=r"im\.png: truncated PNG"):
        image_size(path)
    with pytest.raises(UnreadableFileError, match=r"im\.png"):
        read_image(path)
    with pytest.raises(FileNotFoundError, match=r"missing file: .*nope\.png"):
        image_size(tmp_path / "nope.png")


def test_read_gray_luma_and_rgb_order(tmp_path):
    import cv2

    rgb = np.zeros((2, 2, 3), np.uint8)
    rgb[..., 0] = 200  # pure red
    cv2.imwrite(str(tmp_path / "r.png"), rgb[..., ::-1])
    np.testing.assert_allclose(read_image(tmp_path / "r.png"), rgb)
    np.testing.assert_allclose(read_gray(tmp_path / "r.png"), 0.299 * 200, rtol=1e-6)
