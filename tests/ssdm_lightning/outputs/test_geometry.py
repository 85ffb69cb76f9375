"""Calibration readers on small files in the real formats, depth and point clouds against hand-computed
points, and the one-line errors for bad calibrations."""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np
import pytest

from ssdm_lightning.outputs.geometry import (
    CalibrationError,
    StereoCalibration,
    depth_from_disparity,
    point_cloud,
    read_calibration,
    write_depth_png,
    write_ply,
)

MIDDLEBURY = """cam0=[1000 0 100; 0 1000 50; 0 0 1]
cam1=[1000 0 110; 0 1000 50; 0 0 1]
doffs=10
baseline=100
width=200
height=80
ndisp=64
"""
# KITTI object benchmark calib/<id>.txt, the numbers of a real frame (f 721.5377, B 0.5327 m)
KITTI = """P0: 7.215377e+02 0 6.095593e+02 0 0 7.215377e+02 1.72854e+02 0 0 0 1 0
P1: 7.215377e+02 0 6.095593e+02 -3.875744e+02 0 7.215377e+02 1.72854e+02 0 0 0 1 0
P2: 7.215377e+02 0 6.095593e+02 4.485728e+01 0 7.215377e+02 1.72854e+02 2.163791e-01 0 0 1 2.745884e-03
P3: 7.215377e+02 0 6.095593e+02 -3.395242e+02 0 7.215377e+02 1.72854e+02 2.199936e+00 0 0 1 2.729905e-03
R0_rect: 1 0 0 0 1 0 0 0 1
"""
OAKD = {"width": 640, "height": 480, "baseline_meters": 0.075, "fx": 451.0, "fy": 451.0, "cx0": 299.0,
        "cx1": 299.0, "cy": 255.0, "depth_range": [1.0, 5.0], "left_image_rect_normalized": [0, 0.0417, 0.9547, 1]}  # fmt: skip


@pytest.fixture
def calib_files(tmp_path: Path) -> dict[str, Path]:
    (tmp_path / "calib.txt").write_text(MIDDLEBURY)
    (tmp_path / "000019.txt").write_text(KITTI)
    (tmp_path / "oakd.json").write_text(json.dumps(OAKD))
    return {"middlebury": tmp_path / "calib.txt", "kitti": tmp_path / "000019.txt", "oakd": tmp_path / "oakd.json"}


def test_readers_tell_formats_apart(calib_files):
    mb = read_calibration(calib_files["middlebury"])
    assert (mb.focal, mb.baseline, mb.cx, mb.cy, mb.doffs) == (1000.0, 0.1, 100.0, 50.0, 10.0)
    kitti = read_calibration(calib_files["kitti"])
    assert kitti.focal == pytest.approx(721.5377)
    assert kitti.baseline == pytest.approx((44.85728 + 339.5242) / 721.5377)  # 0.5327 m
    assert kitti.doffs == 0.0 and kitti.cy == pytest.approx(172.854)
    oakd = read_calibration(calib_files["oakd"])
    assert (oakd.focal, oakd.baseline, oakd.cx, oakd.doffs) == (451.0, 0.075, 299.0, 0.0)
    region = oakd.region_mask(480, 640)  # outside the rectified view: the right 29 columns, the top 20 rows
    assert region[20:, :611].all() and not region[:, 611:].any() and not region[:20].any()
    assert mb.region_mask(80, 200).all()


def test_hand_computed_point(calib_files):
    # pixel (x 120, y 60), d 40, doffs 10: Z = 1000 * 0.1 / 50 = 2 m; X = 20 * 2 / 1000; Y = 10 * 2 / 1000
    calib = read_calibration(calib_files["middlebury"])
    disparity = np.zeros((80, 200), np.float32)
    disparity[60, 120] = 40.0
    disparity[10, 10] = 30.0  # valid disparity, masked out below
    mask = np.zeros_like(disparity, dtype=bool)
    mask[60, 120] = True
    image = np.zeros((80, 200, 3), np.uint8)
    image[60, 120] = (10, 20, 30)
    points, colors = point_cloud(disparity, calib, image, mask)
    np.testing.assert_allclose(points, [[0.04, 0.02, 2.0]], rtol=1e-6)
    np.testing.assert_array_equal(colors, [[10, 20, 30]])
    depth = depth_from_disparity(disparity, calib, mask)
    assert depth[60, 120] == pytest.approx(2.0) and np.isinf(depth[10, 10])


def test_nonpositive_disparity_is_left_out():
    calib = StereoCalibration(focal=100.0, baseline=0.1, doffs=-5.0)
    depth = depth_from_disparity(np.array([[5.0, 6.0]]), calib)  # d + doffs = 0 and 1
    assert np.isinf(depth[0, 0]) and depth[0, 1] == pytest.approx(10.0)


def test_ply_and_depth_png(tmp_path):
    import cv2

    path = write_ply(tmp_path / "c.ply", np.array([[1.0, 2.0, 3.0]]), np.array([[1, 2, 3]]))
    data = path.read_bytes()
    header, body = data.split(b"end_header\n")
    assert b"element vertex 1" in header and b"property uchar red" in header
    assert np.frombuffer(body[:12], "<f4").tolist() == [1.0, 2.0, 3.0] and list(body[12:]) == [1, 2, 3]
    write_depth_png(tmp_path / "d.png", np.array([[1.2345, np.inf, 70.0]]))
    png = cv2.imread(str(tmp_path / "d.png"), cv2.IMREAD_UNCHANGED)
    assert png.dtype == np.uint16 and png.tolist() == [[1234, 0, 0]]  # mm; invalid and too far: 0


@pytest.mark.parametrize(
    "content, needle",
    [
        (None, "does not exist"),
        ("cam0=[1000 0 100; 0 1000 50; 0 0 1]\ndoffs=0\n", "missing key(s) baseline"),
        ("P2: 1 0 0 0 0 1 0 0 0 0 1 0\n", "missing key(s) P2 and P3"),
        ("hello\n", "not a calibration"),
        ("cam0=[0 0 100; 0 0 50; 0 0 1]\nbaseline=100\n", "focal must be > 0, got 0.0"),
        ("cam0=[1000 0 100; 0 1000 50; 0 0 1]\nbaseline=-3\n", "baseline must be > 0"),
        ("cam0=[1000 0 100; 0 1000 x; 0 0 1]\nbaseline=1\n", "cam0 is not a list of numbers"),
        ("cam0=[1000 0 100; 0 1000 50; 0 0 1]\nbaseline=\n", "baseline has no value"),  # was an IndexError
    ],
)
def test_bad_text_calibrations(tmp_path, content, needle):
    path = tmp_path / "calib.txt"
    if content is not None:
        path.write_text(content)
    with pytest.raises(CalibrationError) as err:
        read_calibration(path)
    assert needle in str(err.value) and "\n" not in str(err.value)


@pytest.mark.parametrize(
    "content, needle",
    [("{", "not valid JSON"), (json.dumps({"fx": 1.0, "cx0": 1, "cy": 1}), "missing key(s) baseline_meters"),
     (json.dumps({**OAKD, "fx": 0}), "focal must be > 0"),
     # true was taken as 1 px (depths of 5-75 mm); a 3-number region raised after a pair was computed
     (json.dumps({**OAKD, "fx": True}), "fx must be a finite number, got true"),
     (json.dumps({**OAKD, "cy": "240"}), 'cy must be a finite number, got "240"'),
     (json.dumps({**OAKD, "left_image_rect_normalized": [0.0, 0.1, 0.9]}), "left_image_rect_normalized must be 4 numbers"),
     (json.dumps({**OAKD, "left_image_rect_normalized": [0.9, 0.1, 0.1, 0.9]}), "with x0 < x1")],
)  # fmt: skip
def test_bad_json_calibrations(tmp_path, content, needle):
    path = tmp_path / "c.json"
    path.write_text(content)
    with pytest.raises(CalibrationError, match=needle.replace("(", r"\(").replace(")", r"\)")):
        read_calibration(path)


def test_a_folder_as_calibration_says_so(tmp_path):
    with pytest.raises(CalibrationError, match="is a folder, not a calibration file"):
        read_calibration(tmp_path)


def test_unreadable_calibration(tmp_path):
    path = tmp_path / "calib.txt"
    path.write_bytes(b"\xff\xfe\x00garbage")
    with pytest.raises(CalibrationError, match="cannot read"):
        read_calibration(path)


@pytest.mark.parametrize("focal, baseline", [(0.0, 0.1), (100.0, -0.1), (float("nan"), 1.0)])
def test_focal_and_baseline_must_be_positive(focal, baseline):
    with pytest.raises(CalibrationError, match="must be > 0"):
        StereoCalibration(focal=focal, baseline=baseline)


@pytest.mark.skipif(not os.environ.get("SSDM_DATA_ROOT"), reason="SSDM_DATA_ROOT is unset (real calibrations)")
def test_real_calibrations():
    root = Path(os.environ["SSDM_DATA_ROOT"])
    oakd = read_calibration(root / "oakd" / "stereodemo_calibration.json")
    assert oakd.baseline == pytest.approx(0.075) and oakd.focal == pytest.approx(451.03, abs=0.01)
    kitti = read_calibration(sorted((root / "kitti_object" / "calib").glob("*[0-9].txt"))[0])
    assert kitti.baseline == pytest.approx(0.5327, abs=1e-3) and kitti.focal == pytest.approx(721.5377)
