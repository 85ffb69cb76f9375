"""The validity mask of ``ssdm predict`` on real pairs: the share of pixels it keeps and their bad-3 error
against all pixels', for several confidence thresholds; the left border (the leftmost D columns) with and
without dense filling; and, on the OAK-D pairs (no GT), the mask's share beside OpenCV SGBM's valid share.

Usage::

    SSDM_DATA_ROOT=/work/shared/data python benchmarks/bench_mask.py [--oakd N] [--thresholds 0.7 0.85 1] \
        [--figure docs/figures/oakd_mask.png]

``--figure`` draws, for each OAK-D pair, the left image, the dense disparity, the mask (default threshold)
and OpenCV SGBM's disparity side by side, one pair a row.
"""

from __future__ import annotations

import argparse
import os
import platform
import sys
import time
from pathlib import Path

import numpy as np
import torch

import zoo
from datamodules import load_motorcycle, read_kitti_disparity
from datamodules.formats import read_gray
from datamodules.lines import pair_to_sample
from datamodules.pairs import StereoPair
from ssdm_lightning.inference import PredictOptions, cost_ratio, disparity_and_labels, validity_mask
from ssdm_lightning.pipeline import CORRECT, PipelineConfig


def pairs(root: Path, oakd: int, kitti_pairs: bool = True):
    """(name, left, right, gt or None, weights, preset, max_disparity)."""
    kitti = root / "kitti2015" / "training"
    gt, valid = read_kitti_disparity(kitti / "disp_occ_0" / "000000_10.png")
    if kitti_pairs:
        yield (
            "kitti2015/000000_10",
            read_gray(kitti / "image_2" / "000000_10.png"),
            read_gray(kitti / "image_3" / "000000_10.png"),
            np.where(valid, gt, np.nan),
            "mccnn_fst_kitti_9x9",
            "kitti2015",
            228,
        )
    moto = load_motorcycle(64)
    yield (
        "motorcycle",
        moto.left,
        moto.right,
        np.where(moto.valid, moto.disparity, np.nan),
        "mccnn_fst_mb",
        "middlebury",
        64,
    )
    for left in sorted((root / "oakd").glob("*_left.png"))[:oakd]:
        right = left.with_name(left.name.replace("_left", "_right"))
        yield (f"oakd/{left.name[:-9]}", read_gray(left), read_gray(right), None, "mccnn_fst_mb", "middlebury", 64)


def sgbm(left: np.ndarray, right: np.ndarray, max_disparity: int) -> np.ndarray:
    """OpenCV StereoSGBM (blockSize 5, P1 8 * 25, P2 32 * 25); negative values are invalid."""
    import cv2

    ndisp = (max_disparity + 16) // 16 * 16
    matcher = cv2.StereoSGBM_create(0, ndisp, 5, P1=8 * 25, P2=32 * 25)
    return matcher.compute(np.clip(left, 0, 255).astype(np.uint8), np.clip(right, 0, 255).astype(np.uint8)) / 16.0


def figure_row(left: np.ndarray, d: np.ndarray, mask: np.ndarray, d_sgbm: np.ndarray, top: float) -> np.ndarray:
    import cv2

    from ssdm_lightning.outputs.writers import colorize_disparity

    gray = cv2.cvtColor(np.clip(left, 0, 255).astype(np.uint8), cv2.COLOR_GRAY2BGR)
    shown = colorize_disparity(d, np.ones_like(mask), top)
    masked = colorize_disparity(d, mask, top)
    return np.hstack([gray, shown, masked, colorize_disparity(d_sgbm, d_sgbm >= 0, top)])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--oakd", type=int, default=3, help="OAK-D pairs (of 12)")
    parser.add_argument("--thresholds", type=float, nargs="+", default=[0.7, 0.85, 0.95, 1.0])
    parser.add_argument("--figure", default=None, help="write the OAK-D side-by-side figure here")
    parser.add_argument("--no-kitti", action="store_true", help="skip the KITTI 2015 pair (the slowest)")
    args = parser.parse_args()
    root = os.environ.get("SSDM_DATA_ROOT")
    if not root:
        sys.exit("SSDM_DATA_ROOT is unset: this benchmark needs the real pairs")
    print(
        f"# {platform.machine()}, {os.cpu_count()} cores, python {platform.python_version()}, torch {torch.__version__}"
    )
    header = "| pair | dense | LR-consistent % | " + " | ".join(f"mask % / bad-3 mask (t {t})" for t in args.thresholds)
    print(header + " | bad-3 all | bad-3 left border | SGBM valid % | s |")
    rows = []
    for name, left, right, gt, weights, preset, ndisp in pairs(Path(root), args.oakd, not args.no_kitti):
        metric = zoo.pretrained(weights)
        sample = pair_to_sample(StereoPair(name, left, right, ndisp))
        lt, rt = sample["left"][None], sample["right"][None]
        start = time.perf_counter()
        with torch.no_grad():
            volume = metric.cost_volume(lt, rt, ndisp)
        config = PipelineConfig.preset(preset, similarity="cosine01")
        for dense in (True, False):
            disp, labels = disparity_and_labels(volume, lt, rt, config, PredictOptions(dense=dense))
            seconds = time.perf_counter() - start
            ratio = cost_ratio(volume, disp, "cosine01")
            d = disp[0].numpy()
            cells = [f"{100 * float((labels == CORRECT).float().mean()):.1f}"]
            wrong = None if gt is None else (np.abs(d - gt) > 3)
            has_gt = None if gt is None else np.isfinite(gt)
            for t in args.thresholds:
                m = validity_mask(labels, ratio, t)[0].numpy()
                share = 100 * m.mean()
                err = "—" if gt is None else f"{100 * wrong[m & has_gt].mean():.1f}"
                cells.append(f"{share:.1f} / {err}")
            if gt is None:
                cells += ["—", "—"]
            else:
                border = np.zeros_like(has_gt)
                border[:, :ndisp] = True
                cells += [f"{100 * wrong[has_gt].mean():.2f}", f"{100 * wrong[has_gt & border].mean():.1f}"]
            d_sgbm = sgbm(left, right, ndisp)
            cells.append(f"{100 * float((d_sgbm >= 0).mean()):.1f}" if dense else "")
            if dense and gt is None and args.figure:
                default = validity_mask(labels, ratio, PredictOptions().confidence_threshold)[0].numpy()
                rows.append(figure_row(left, d, default, d_sgbm, ndisp))
            print(f"| {name} | {dense} | " + " | ".join(cells) + f" | {seconds:.1f} |", flush=True)
            start = time.perf_counter()
    if rows:
        import cv2

        cv2.imwrite(args.figure, np.vstack(rows))
        print(f"# figure: {args.figure} (left | dense disparity | masked | OpenCV SGBM)")


if __name__ == "__main__":
    main()
