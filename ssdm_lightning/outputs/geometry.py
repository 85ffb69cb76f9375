"""From disparity to depth and 3D: stereo calibrations, depth maps and coloured point clouds.

Conventions: disparities are aligned to the LEFT image, x_right = x_left - d, in pixels of the images the
disparity was computed on. Depth is ``Z = f * B / (d + doffs)`` (metres: the baseline ``B`` is held in
metres, whatever the file's unit) with ``doffs = cx_right - cx_left``, the x-difference of the principal
points (Middlebury's ``doffs``; 0 for KITTI and most rigs). A pixel ``(x, y)`` at depth ``Z`` is the point
``((x - cx) Z / f, (y - cy) Z / f, Z)`` in the left camera's frame (x right, y down, z forward).

Calibration files read (:func:`read_calibration` tells them apart by content):

* Middlebury ``calib.txt``: ``cam0=[f 0 cx; 0 f cy; 0 0 1]``, ``doffs``, ``baseline`` (mm);
* KITTI: ``P2:`` / ``P3:`` (object benchmark, ``calib/<id>.txt``) or ``P_rect_02:`` / ``P_rect_03:``
  (``calib_cam_to_cam.txt``), 3x4 rectified projections; ``B = (P2[0,3] - P3[0,3]) / f``;
* an OAK-D-style JSON (stereodemo's ``stereodemo_calibration.json``): ``fx``, ``baseline_meters``, ``cx0``,
  ``cx1``, ``cy``, and optionally ``left_image_rect_normalized`` ``[x0, y0, x1, y1]``, the part of the left
  image inside the rectified view (``ssdm predict`` marks the rest invalid in the mask).

Every reader fails in one line naming the file and what is missing.
"""

from __future__ import annotations

import json
import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from datamodules.formats import atomic_write, write_image

__all__ = [
    "StereoCalibration",
    "CalibrationError",
    "read_calibration",
    "read_middlebury_calib",
    "read_kitti_calib",
    "read_oakd_json",
    "depth_from_disparity",
    "points_from_depth",
    "point_cloud",
    "write_ply",
    "write_depth_png",
]


class CalibrationError(ValueError):
    """A calibration that is missing, unreadable, lacks a key, or has a focal length or baseline <= 0."""


@dataclass(frozen=True)
class StereoCalibration:
    """A rectified pair's geometry.

    Attributes:
        focal: focal length in pixels (> 0).
        baseline: distance between the optical centres in metres (> 0).
        cx, cy: the left camera's principal point in pixels (None: the image centre).
        doffs: ``cx_right - cx_left`` in pixels.
        source: where it came from (for messages).
        valid_region: ``(x0, y0, x1, y1)`` of the left image that holds rectified pixels, as fractions of the
            width and height (OAK-D's ``left_image_rect_normalized``); None: all of it.
    """

    focal: float
    baseline: float
    cx: float | None = None
    cy: float | None = None
    doffs: float = 0.0
    source: str = "--focal/--baseline"
    valid_region: tuple[float, float, float, float] | None = None

    def __post_init__(self) -> None:
        for name in ("focal", "baseline"):
            value = getattr(self, name)
            if not np.isfinite(value) or value <= 0:
                raise CalibrationError(f"{self.source}: {name} must be > 0, got {value}")

    def region_mask(self, height: int, width: int) -> np.ndarray:
        """``(H, W)`` bool, True inside :attr:`valid_region` (everywhere without one)."""
        mask = np.ones((height, width), dtype=bool)
        if self.valid_region is not None:
            x0, y0, x1, y1 = self.valid_region
            xs, ys = (np.arange(width) + 0.5) / width, (np.arange(height) + 0.5) / height
            mask &= ((ys >= y0) & (ys <= y1))[:, None] & ((xs >= x0) & (xs <= x1))[None, :]
        return mask

    def camera_matrix(self, height: int, width: int) -> torch.Tensor:
        """``(3, 3)`` float64 intrinsics of the left camera (principal point defaults to the image centre)."""
        cx = (width - 1) / 2 if self.cx is None else self.cx
        cy = (height - 1) / 2 if self.cy is None else self.cy
        return torch.tensor([[self.focal, 0.0, cx], [0.0, self.focal, cy], [0.0, 0.0, 1.0]], dtype=torch.float64)


def _read_text(path: Path, what: str) -> str:
    if path.is_dir():
        raise CalibrationError(f"calibration {str(path)!r} is a folder, not a calibration file")
    if not path.is_file():
        raise CalibrationError(f"calibration file {str(path)!r} does not exist")
    try:
        return path.read_text()
    except (OSError, UnicodeDecodeError) as err:
        raise CalibrationError(f"{path}: cannot read the {what} calibration: {err}") from None


def _numbers(text: str, path: Path, key: str) -> list[float]:
    try:
        return [float(v) for v in re.split(r"[\s;,\[\]]+", text.strip()) if v]
    except ValueError:
        raise CalibrationError(f"{path}: {key} is not a list of numbers: {text.strip()!r}") from None


def _first_number(values: dict[str, str], key: str, path: Path) -> float:
    """The first number of ``key``'s value (``baseline=`` with nothing after it is refused, not an IndexError)."""
    numbers = _numbers(values.get(key, ""), path, key)
    if not numbers:
        raise CalibrationError(f"{path}: {key} has no value (got {values.get(key, '')!r}); expected a number")
    return numbers[0]


def _json_number(values: dict, key: str, path: Path) -> float:
    """A JSON number: ``true`` is not 1 px, ``"800"`` is text, NaN and infinities are no focal length."""
    value = values[key]
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not np.isfinite(value):
        raise CalibrationError(f"{path}: {key} must be a finite number, got {json.dumps(value)}")
    return float(value)


def _json_region(values: dict, path: Path) -> tuple[float, float, float, float] | None:
    """``left_image_rect_normalized`` as ``(x0, y0, x1, y1)`` fractions with ``x0 < x1``, ``y0 < y1``; None if absent."""
    region = values.get("left_image_rect_normalized")
    if region is None:
        return None
    ok = (
        isinstance(region, list)
        and len(region) == 4
        and all(not isinstance(v, bool) and isinstance(v, (int, float)) and 0 <= v <= 1 for v in region)
    )
    if not ok or not (region[0] < region[2] and region[1] < region[3]):
        raise CalibrationError(
            f"{path}: left_image_rect_normalized must be 4 numbers [x0, y0, x1, y1] in [0, 1] with x0 < x1 and "
            f"y0 < y1, got {json.dumps(region)}"
        )
    return tuple(float(v) for v in region)


def _key_values(text: str, separator: str) -> dict[str, str]:
    """``key<separator>value`` lines as a dict (other lines skipped; keys and values stripped)."""
    values = {}
    for line in text.splitlines():
        key, sep, value = line.partition(separator)
        if sep:
            values[key.strip()] = value.strip()
    return values


def read_middlebury_calib(path: str | Path) -> StereoCalibration:
    """Middlebury ``calib.txt`` (``cam0``, ``cam1``, ``doffs``, ``baseline`` in mm)."""
    path = Path(path)
    values = _key_values(_read_text(path, "Middlebury"), "=")
    missing = [k for k in ("cam0", "baseline") if k not in values]
    if missing:
        raise CalibrationError(
            f"{path}: missing key(s) {', '.join(missing)} (a Middlebury calib.txt has cam0, doffs, baseline)"
        )
    cam0 = _numbers(values["cam0"], path, "cam0")
    if len(cam0) != 9:
        raise CalibrationError(f"{path}: cam0 must be a 3x3 matrix, got {len(cam0)} numbers")
    doffs = _first_number(values, "doffs", path) if "doffs" in values else 0.0
    baseline = _first_number(values, "baseline", path)
    return StereoCalibration(
        focal=cam0[0],
        baseline=baseline / 1000.0,
        cx=cam0[2],
        cy=cam0[5],
        doffs=doffs,
        source=str(path),
    )


def read_kitti_calib(path: str | Path) -> StereoCalibration:
    """KITTI rectified projections ``P2``/``P3`` (or ``P_rect_02``/``P_rect_03``) of the colour cameras."""
    path = Path(path)
    values = _key_values(_read_text(path, "KITTI"), ":")
    for left_key, right_key in (("P2", "P3"), ("P_rect_02", "P_rect_03")):
        if left_key in values and right_key in values:
            break
    else:
        raise CalibrationError(f"{path}: missing key(s) P2 and P3 (or P_rect_02 and P_rect_03) of a KITTI calibration")
    p2 = _numbers(values[left_key], path, left_key)
    p3 = _numbers(values[right_key], path, right_key)
    if len(p2) != 12 or len(p3) != 12:
        raise CalibrationError(f"{path}: {left_key} and {right_key} must be 3x4 matrices (12 numbers each)")
    focal = p2[0]
    if focal <= 0:
        raise CalibrationError(f"{path}: focal must be > 0, got {focal} ({left_key}[0, 0])")
    return StereoCalibration(
        focal=focal, baseline=(p2[3] - p3[3]) / focal, cx=p2[2], cy=p2[6], doffs=p3[2] - p2[2], source=str(path)
    )


def read_oakd_json(path: str | Path) -> StereoCalibration:
    """An OAK-D-style JSON: ``fx``, ``baseline_meters``, ``cx0``, ``cx1`` (optional), ``cy``."""
    path = Path(path)
    try:
        values = json.loads(_read_text(path, "JSON"))
    except json.JSONDecodeError as err:
        raise CalibrationError(f"{path}: not valid JSON: {err}") from None
    if not isinstance(values, dict):
        raise CalibrationError(f"{path}: expected a JSON object with fx, baseline_meters, cx0, cy")
    missing = [k for k in ("fx", "baseline_meters", "cx0", "cy") if k not in values]
    if missing:
        raise CalibrationError(
            f"{path}: missing key(s) {', '.join(missing)} (an OAK-D JSON has fx, baseline_meters, cx0, cx1, cy)"
        )
    number = {
        key: _json_number(values, key, path) for key in ("fx", "baseline_meters", "cx0", "cx1", "cy") if key in values
    }
    cx0 = number["cx0"]
    return StereoCalibration(
        focal=number["fx"],
        baseline=number["baseline_meters"],
        cx=cx0,
        cy=number["cy"],
        doffs=number.get("cx1", cx0) - cx0,
        source=str(path),
        valid_region=_json_region(values, path),
    )


def read_calibration(path: str | Path) -> StereoCalibration:
    """Any of the three formats, told apart by content (``.json``: OAK-D; ``cam0=``: Middlebury; else KITTI)."""
    path = Path(path)
    if path.suffix.lower() == ".json":
        return read_oakd_json(path)
    text = _read_text(path, "stereo")
    if re.search(r"^\s*cam0\s*=", text, re.MULTILINE):
        return read_middlebury_calib(path)
    if re.search(r"^\s*(P2|P_rect_02)\s*:", text, re.MULTILINE):
        return read_kitti_calib(path)
    raise CalibrationError(
        f"{path}: not a calibration this package reads (Middlebury calib.txt with cam0=, KITTI with P2:/P3:, "
        "or an OAK-D JSON)"
    )


def _as_tensor(array: np.ndarray | torch.Tensor, name: str) -> torch.Tensor:
    tensor = torch.as_tensor(np.asarray(array) if not isinstance(array, torch.Tensor) else array)
    if tensor.dim() != 2:
        raise ValueError(f"{name}: expected an (H, W) map, got shape {tuple(tensor.shape)}")
    return tensor


def depth_from_disparity(
    disparity: np.ndarray | torch.Tensor, calibration: StereoCalibration, mask: np.ndarray | torch.Tensor | None = None
) -> np.ndarray:
    """``(H, W)`` depth in metres, ``inf`` where the mask is False or ``d + doffs <= 0``.

    Uses :func:`kornia.geometry.depth.depth_from_disparity` on ``d + doffs``.

    Example:
        >>> calib = StereoCalibration(focal=1000.0, baseline=0.1, doffs=10.0)
        >>> depth_from_disparity(np.full((1, 2), 40.0), calib).tolist()  # 1000 * 0.1 / 50
        [[2.0, 2.0]]
    """
    from kornia.geometry.depth import depth_from_disparity as kornia_depth

    d = _as_tensor(disparity, "disparity").to(torch.float64) + calibration.doffs
    ok = torch.isfinite(d) & (d > 0)
    if mask is not None:
        mask = _as_tensor(mask, "mask").bool()
        if mask.shape != d.shape:
            raise ValueError(f"mask {tuple(mask.shape)} and disparity {tuple(d.shape)} differ")
        ok &= mask
    depth = kornia_depth(torch.where(ok, d, torch.ones_like(d)), calibration.baseline, calibration.focal)
    return torch.where(ok, depth, torch.full_like(depth, float("inf"))).float().numpy()


def points_from_depth(depth: np.ndarray | torch.Tensor, calibration: StereoCalibration) -> np.ndarray:
    """``(H, W)`` depth -> ``(H, W, 3)`` float32 points in the left camera's frame (kornia's ``depth_to_3d_v2``);
    non-finite depths give non-finite points."""
    from kornia.geometry.depth import depth_to_3d_v2

    z = _as_tensor(depth, "depth").to(torch.float64)
    height, width = z.shape
    finite = torch.isfinite(z)
    z_in = torch.where(finite, z, torch.zeros_like(z))[None]
    points = depth_to_3d_v2(z_in, calibration.camera_matrix(height, width)[None])[0]  # (H, W, 3)
    points[~finite] = float("inf")
    return points.float().numpy()


def point_cloud(
    disparity: np.ndarray | torch.Tensor,
    calibration: StereoCalibration,
    image: np.ndarray | None = None,
    mask: np.ndarray | torch.Tensor | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """The valid pixels as 3D points with their colours.

    Args:
        disparity: ``(H, W)``.
        calibration: the pair's :class:`StereoCalibration`.
        image: the left image, ``(H, W)`` gray or ``(H, W, 3)`` RGB, 8 or 16 bit (None: white points).
        mask: ``(H, W)`` bool validity mask; False pixels are left out (so are pixels with ``d + doffs <= 0``).

    Returns:
        ``(points (N, 3) float32 metres, colors (N, 3) uint8 RGB)``, row-major over the kept pixels.
    """
    depth = depth_from_disparity(disparity, calibration, mask)
    points = points_from_depth(depth, calibration)
    keep = np.isfinite(depth)
    if image is None:
        colors = np.full((int(keep.sum()), 3), 255, dtype=np.uint8)
    else:
        image = np.asarray(image)
        if image.shape[:2] != depth.shape:
            raise ValueError(f"image {image.shape[:2]} and disparity {depth.shape} differ in size")
        if image.dtype == np.uint16:
            image = (image // 257).astype(np.uint8)
        image = np.clip(image, 0, 255).astype(np.uint8)
        if image.ndim == 2:
            image = np.repeat(image[..., None], 3, axis=2)
        colors = image[..., :3][keep]
    return points[keep], colors


def write_ply(path: str | Path, points: np.ndarray, colors: np.ndarray | None = None) -> Path:
    """A binary little-endian PLY of ``(N, 3)`` float32 points with optional ``(N, 3)`` uint8 RGB colours."""
    path = Path(path)
    points = np.asarray(points, dtype="<f4").reshape(-1, 3)
    fields = [("x", "<f4"), ("y", "<f4"), ("z", "<f4")]
    header = [
        "ply",
        "format binary_little_endian 1.0",
        f"element vertex {len(points)}",
        "property float x",
        "property float y",
        "property float z",
    ]
    if colors is not None:
        colors = np.asarray(colors, dtype=np.uint8).reshape(-1, 3)
        if len(colors) != len(points):
            raise ValueError(f"{len(colors)} colours for {len(points)} points")
        fields += [("red", "u1"), ("green", "u1"), ("blue", "u1")]
        header += ["property uchar red", "property uchar green", "property uchar blue"]
    header.append("end_header")
    rows = np.empty(len(points), dtype=fields)
    rows["x"], rows["y"], rows["z"] = points[:, 0], points[:, 1], points[:, 2]
    if colors is not None:
        rows["red"], rows["green"], rows["blue"] = colors[:, 0], colors[:, 1], colors[:, 2]
    return atomic_write(
        path, lambda f: f.write(("\n".join(header) + "\n").encode("ascii") + rows.tobytes()), fsync=False
    )


def write_depth_png(path: str | Path, depth: np.ndarray) -> Path:
    """Depth as a 16-bit PNG in millimetres (0: invalid or beyond 65.535 m)."""
    depth = np.asarray(depth, dtype=np.float64)
    mm = np.where(np.isfinite(depth), np.round(depth * 1000.0), 0.0)
    mm = np.where((mm > 0) & (mm <= 65535), mm, 0).astype(np.uint16)
    return write_image(path, mm)
