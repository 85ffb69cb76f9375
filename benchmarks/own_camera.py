"""Your own camera, worked on the OAK-D pairs (no GT): a metric trained by ``ssdm fit`` on the unlabelled
folder beside the shipped ``mccnn_fst_mb`` and OpenCV SGBM, pair by pair.

Usage (after ``ssdm fit ... --data configs/data/oakd.yaml``, see docs/training.md, "Your own camera")::

    SSDM_DATA_ROOT=/work/shared/data python benchmarks/own_camera.py --weights runs/ssdm/version_N/checkpoints/last.ckpt \
        [--pairs bedroom_chair corridor] [--figure docs/figures/oakd_own_camera.png]

Without GT there is no error to report; per pair it prints the share of pixels each map keeps as valid
(``ssdm``: left-right consistent and confident, ``ssdm_lightning.disparity(..., return_mask=True)``; SGBM:
its own uniqueness and left-right checks) and the mean absolute difference between the trained and the
shipped metric's dense maps on the pixels both keep. The figure is one pair a row: left image, the dense
map of the trained metric, its masked map, the shipped metric's masked map, OpenCV SGBM.
"""

from __future__ import annotations

import argparse
import functools
import os
import time
from pathlib import Path

import numpy as np
import torch
from bench_mask import sgbm  # the same SGBM settings as the mask benchmark

from datamodules.formats import read_gray
from ssdm_lightning import disparity
from ssdm_lightning.outputs.writers import colorize_disparity
from ssdm_lightning.system.hardware import cpu_description


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--weights", required=True, help="an ssdm fit checkpoint (or a shipped name)")
    parser.add_argument("--baseline", default="mccnn_fst_mb", help="the shipped weights to compare with")
    parser.add_argument("--pairs", nargs="+", default=None, help="scene names (default: all 12)")
    parser.add_argument("--max-disparity", type=int, default=96)
    parser.add_argument("--pipeline", default="middlebury")
    parser.add_argument("--figure", default=None)
    parser.add_argument("--figure-rows", type=int, default=2, help="pairs drawn in the figure (the first ones)")
    parser.add_argument("--data-root", default=os.environ.get("SSDM_DATA_ROOT"))
    args = parser.parse_args()
    if not args.data_root:
        raise SystemExit("own_camera.py: set SSDM_DATA_ROOT or --data-root (the folder holding oakd/)")
    folder = Path(args.data_root) / "oakd"
    names = args.pairs or sorted(p.name[: -len("_left.png")] for p in folder.glob("*_left.png"))
    if not names:
        raise SystemExit(f"own_camera.py: no *_left.png under {folder}")
    print(
        f"# {cpu_description()}, {os.cpu_count()} cores, torch {torch.__version__}; "
        f"trained {args.weights}, shipped {args.baseline}, pipeline {args.pipeline}, D {args.max_disparity}"
    )
    print("| pair | trained: valid % | shipped: valid % | SGBM valid % | trained vs shipped, mean abs diff px | s |")
    print("|---|---|---|---|---|---|")
    rows, shares = [], []
    masked = functools.partial(disparity, pipeline=args.pipeline, max_disparity=args.max_disparity, return_mask=True)
    for name in names:
        left_path, right_path = folder / f"{name}_left.png", folder / f"{name}_right.png"
        start = time.perf_counter()
        d, mask = masked(left_path, right_path, weights=args.weights)
        seconds = time.perf_counter() - start
        d_ship, mask_ship = masked(left_path, right_path, weights=args.baseline)
        left, right = read_gray(left_path), read_gray(right_path)
        d_sgbm = sgbm(left, right, args.max_disparity)
        both = mask & mask_ship
        diff = float(np.abs(d - d_ship)[both].mean()) if both.any() else float("nan")
        share = (100 * mask.mean(), 100 * mask_ship.mean(), 100 * (d_sgbm >= 0).mean())
        shares.append(share)
        print(f"| {name} | {share[0]:.1f} | {share[1]:.1f} | {share[2]:.1f} | {diff:.2f} | {seconds:.1f} |", flush=True)
        if args.figure and len(rows) < args.figure_rows:
            import cv2

            top = max(8.0, float(np.percentile(d, 99)))  # the scene's own range, not the search range
            gray = cv2.cvtColor(np.clip(left, 0, 255).astype(np.uint8), cv2.COLOR_GRAY2BGR)
            rows.append(
                np.hstack(
                    [
                        gray,
                        colorize_disparity(d, np.ones_like(mask), (0.0, top), legend=False),
                        colorize_disparity(d, mask, (0.0, top), legend=False),
                        colorize_disparity(d_ship, mask_ship, (0.0, top), legend=False),
                        colorize_disparity(d_sgbm, d_sgbm >= 0, (0.0, top), legend=False),
                    ]
                )
            )
    mean = np.mean(shares, axis=0)
    print(f"| mean of {len(names)} | {mean[0]:.1f} | {mean[1]:.1f} | {mean[2]:.1f} | | |")
    if rows:
        import cv2

        image = np.vstack(rows)  # half size: five 640-wide panels a row
        cv2.imwrite(
            args.figure, cv2.resize(image, (image.shape[1] // 2, image.shape[0] // 2), interpolation=cv2.INTER_AREA)
        )
        print(f"# figure: {args.figure} (left | trained, dense | trained, masked | shipped, masked | OpenCV SGBM)")


if __name__ == "__main__":
    main()
