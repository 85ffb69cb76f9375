"""Tiny fake copies of every dataset layout the datamodules read, seeded and photometrically consistent.

Each left image is random texture; the right image is the left shifted by a known integer disparity ``d``
(``R(x - d) = L(x)``, the x_right = x_left - d convention), so that the ground truth written next to it is
right. Usage: ``python tests/data/make_fake_datasets.py OUT_DIR``; tests call :func:`make_all`.

What is made under ``root`` (H = 24 rows):

- ``kitti2012/``: training 000000..000002 (gray ``image_0/1`` only for 000000, ``colored_0/1`` for all,
  ``disp_occ`` and ``disp_noc``), testing 000000..000001 (colour), multi-view frames of training 000000
  (``colored_*`` 00..20 minus 10, frame 05 without its right view; frames 00, 01 also gray).
- ``kitti2015/``: training 000000..000001 (``image_2/3``, ``disp_occ_0``, ``disp_noc_0``), testing
  000000..000001, multi-view frames of training 000001 (frame 20 without its left view).
- ``middlebury/``: ``MiddEval3/trainingQ/Alpha`` (PFM GT, mask0nocc with 255/128/0, calib ndisp),
  ``MiddEval3/testQ/Beta``, ``2014/Gamma-perfect`` (big-endian PFM), ``2005/ThirdSize/Art`` (disp1 = 3 d),
  ``v2/tsukuba`` (groundtruth = 16 d in 3 channels, info.txt, nonocc.png).
- ``folder/``: ``scene_a``, ``scene_b`` with ``im0.png``, ``im1.png``, ``disp0.pfm``, ``disp0.png`` (x 256),
  ``nonocc.png``.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

HEIGHT = 24
KITTI_WIDTH = 80
MB_WIDTH = 64
# the known disparity of each fake scene: its index gives it, so that tests can check it
DISPARITIES = (3, 5, 7, 4, 6, 2)


def _imwrite(path: Path, image: np.ndarray) -> None:
    import cv2

    path.parent.mkdir(parents=True, exist_ok=True)
    if image.ndim == 3:
        image = image[..., ::-1]  # RGB -> OpenCV's BGR
    if not cv2.imwrite(str(path), np.ascontiguousarray(image)):
        raise OSError(f"could not write {path}")


def stereo_views(
    rng: np.random.Generator, disparity: int, height: int, width: int, colour: bool
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(left, right, gt)``: uint8 views with ``right[:, x - d] = left[:, x]`` and ``gt`` float32 (0 where
    ``x < d``: no match inside the right image)."""
    shape = (height, width + disparity) + ((3,) if colour else ())
    wide = rng.integers(0, 256, size=shape, dtype=np.uint8)
    left = wide[:, :width].copy()
    right = wide[:, disparity:].copy()  # right[:, y] = left[:, y + d]
    gt = np.full((height, width), float(disparity), dtype=np.float32)
    gt[:, :disparity] = 0.0
    return left, right, gt


def _kitti_gt(gt: np.ndarray, occluded_columns: slice) -> tuple[np.ndarray, np.ndarray]:
    occ = np.round(gt * 256).astype(np.uint16)
    noc = occ.copy()
    noc[:, occluded_columns] = 0  # pretend a band is occluded: in disp_occ, not in disp_noc
    return occ, noc


def _kitti_scene(root: Path, rng: np.random.Generator, split: str, k: int, d: int, layout: dict) -> tuple:
    """Scene ``k`` of a KITTI split at disparity ``d``: its colour views and, in training, its uint16
    disparities (occ, and noc without the ``layout["occluded"]`` columns), in the folders ``layout`` names;
    returns the views."""
    left, right, gt = stereo_views(rng, d, HEIGHT, KITTI_WIDTH, colour=True)
    images = {"left": left, "right": right}
    if split == "training":
        images["occ"], images["noc"] = _kitti_gt(gt, layout["occluded"])
    for key, image in images.items():
        _imwrite(root / split / layout[key] / f"{k:06d}_10.png", image)
    return left, right


def _kitti_frames(root: Path, rng: np.random.Generator, k: int, layout: dict, missing: tuple[int, str]) -> dict:
    """The multi-view frames 00..20 but 10 of training scene ``k`` (at disparity 4), frame ``missing[0]``
    without its ``missing[1]`` view; returns the views by frame."""
    frames = {}
    for frame in range(21):
        if frame == 10:
            continue
        left, right, _ = stereo_views(rng, 4, HEIGHT, KITTI_WIDTH, colour=True)
        for key, image in {"left": left, "right": right}.items():
            if (frame, key) != missing:
                _imwrite(root / "training" / layout[key] / f"{k:06d}_{frame:02d}.png", image)
        frames[frame] = left, right
    return frames


def make_kitti2012(root: Path, rng: np.random.Generator) -> None:
    layout = dict(left="colored_0", right="colored_1", occ="disp_occ", noc="disp_noc", occluded=slice(40, 44))
    for split, scenes in (("training", 3), ("testing", 2)):
        for k in range(scenes):
            left, right = _kitti_scene(root, rng, split, k, DISPARITIES[k], layout)
            if split == "training" and k == 0:
                # gray views of the same scene: luma of the colour, as KITTI's gray cameras see it
                gray = lambda im: np.round(im.astype(np.float32) @ np.float32([0.299, 0.587, 0.114]))  # noqa: E731
                _imwrite(root / split / "image_0" / f"{k:06d}_10.png", gray(left).astype(np.uint8))
                _imwrite(root / split / "image_1" / f"{k:06d}_10.png", gray(right).astype(np.uint8))
    frames = _kitti_frames(root, rng, 0, layout, missing=(5, "right"))  # frame 05 has one view only: it must be skipped
    for frame in (0, 1):
        left, right = frames[frame]
        _imwrite(root / "training" / "image_0" / f"000000_{frame:02d}.png", left[..., 1])
        _imwrite(root / "training" / "image_1" / f"000000_{frame:02d}.png", right[..., 1])


def make_kitti2015(root: Path, rng: np.random.Generator) -> None:
    layout = dict(left="image_2", right="image_3", occ="disp_occ_0", noc="disp_noc_0", occluded=slice(10, 12))
    for split in ("training", "testing"):
        for k in range(2):
            _kitti_scene(root, rng, split, k, DISPARITIES[k + 2], layout)
    _kitti_frames(root, rng, 1, layout, missing=(20, "left"))  # frame 20 has its right view only: it must be skipped


def _write_pfm(path: Path, data: np.ndarray, valid: np.ndarray, little_endian: bool) -> None:
    from datamodules.formats import write_pfm

    path.parent.mkdir(parents=True, exist_ok=True)
    write_pfm(path, data, valid, little_endian=little_endian)


def make_middlebury(root: Path, rng: np.random.Generator) -> None:
    # MiddEval3 training: PFM GT with inf where unknown, mask0nocc 255 / 128 (occluded) / 0 (invalid)
    scene = root / "MiddEval3" / "trainingQ" / "Alpha"
    left, right, gt = stereo_views(rng, 5, HEIGHT, MB_WIDTH, colour=True)
    _imwrite(scene / "im0.png", left)
    _imwrite(scene / "im1.png", right)
    _write_pfm(scene / "disp0GT.pfm", gt, gt > 0, little_endian=True)
    mask = np.where(gt > 0, 255, 0).astype(np.uint8)
    mask[:, 20:24] = 128
    _imwrite(scene / "mask0nocc.png", mask)
    (scene / "calib.txt").write_text(
        "cam0=[1 0 0; 0 1 0; 0 0 1]\ndoffs=0\nbaseline=100\nwidth=64\nheight=24\nndisp=16\n"
    )
    scene = root / "MiddEval3" / "testQ" / "Beta"
    left, right, _ = stereo_views(rng, 6, HEIGHT, MB_WIDTH, colour=True)
    _imwrite(scene / "im0.png", left)
    _imwrite(scene / "im1.png", right)
    (scene / "calib.txt").write_text("width=64\nheight=24\nndisp=12\n")
    # 2014 full size: big-endian PFM, the lighting variants beside im1
    scene = root / "2014" / "Gamma-perfect"
    left, right, gt = stereo_views(rng, 7, HEIGHT, MB_WIDTH, colour=True)
    for name, image in (("im0.png", left), ("im1.png", right), ("im1E.png", right // 2), ("im1L.png", right // 3)):
        _imwrite(scene / name, image)
    _write_pfm(scene / "disp0.pfm", gt, gt > 0, little_endian=False)
    (scene / "calib.txt").write_text("width=64\nheight=24\nndisp=20\n")
    # 2005 third size: disp1 stores the full-size disparity, 3 d
    scene = root / "2005" / "ThirdSize" / "Art"
    left, right, gt = stereo_views(rng, 4, HEIGHT, MB_WIDTH, colour=True)
    _imwrite(scene / "view1.png", left)
    _imwrite(scene / "view5.png", right)
    _imwrite(scene / "disp1.png", np.round(gt * 3).astype(np.uint8))
    # 2001 v2 layout: groundtruth = 16 d in three equal channels; info.txt: scale, max disparity
    scene = root / "v2" / "tsukuba"
    left, right, gt = stereo_views(rng, 3, HEIGHT, MB_WIDTH, colour=True)
    _imwrite(scene / "imL.png", left)
    _imwrite(scene / "imR.png", right)
    _imwrite(scene / "groundtruth.png", np.repeat(np.round(gt * 16).astype(np.uint8)[..., None], 3, axis=2))
    nonocc = np.where(gt > 0, 255, 0).astype(np.uint8)
    nonocc[:, 30:33] = 0
    _imwrite(scene / "nonocc.png", np.repeat(nonocc[..., None], 3, axis=2))
    (scene / "info.txt").write_text("16\n15\n")


def make_folder(root: Path, rng: np.random.Generator) -> None:
    for k, name in enumerate(("scene_a", "scene_b")):
        left, right, gt = stereo_views(rng, DISPARITIES[k], HEIGHT, MB_WIDTH, colour=False)
        _imwrite(root / name / "im0.png", left)
        _imwrite(root / name / "im1.png", right)
        _write_pfm(root / name / "disp0.pfm", gt, gt > 0, little_endian=True)
        _imwrite(root / name / "disp0.png", np.round(gt * 256).astype(np.uint16))
        nonocc = (gt > 0).astype(np.uint8) * 255
        nonocc[:, 50:52] = 0
        _imwrite(root / name / "nonocc.png", nonocc)


def make_all(root: str | Path, seed: int = 0) -> Path:
    """Write every fake dataset under ``root`` (``kitti2012``, ``kitti2015``, ``middlebury``, ``folder``)."""
    root = Path(root)
    rng = np.random.default_rng(seed)
    make_kitti2012(root / "kitti2012", rng)
    make_kitti2015(root / "kitti2015", rng)
    make_middlebury(root / "middlebury", rng)
    make_folder(root / "folder", rng)
    return root


if __name__ == "__main__":
    if len(sys.argv) != 2:
        sys.exit("usage: make_fake_datasets.py OUT_DIR")
    print(make_all(sys.argv[1]))
