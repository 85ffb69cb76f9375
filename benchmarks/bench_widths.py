"""How fast the WTA map of ``mccnn_fst_skip`` runs at other widths: the measurement that chose the fast tier.

Rule 5 of docs/selection.md, written before the fast weights trained: of the widths measured, the one with the most
FLOPs that has at most a quarter of the full network's FLOPs (towers and band, KITTI D 228) and whose WTA map runs at
least 4x as fast as the full network's in the same run. Untrained weights (the speed does not depend on them), the
volume as ``disparity()`` computes it (``cost_volume``) and the argmax, best of ``--repeat``, on KITTI 2015
``000000_10`` (1242x375, D 228) and the OAK-D corridor pair (640x480, D 96).

    python benchmarks/bench_widths.py --data-root /work/shared/data [--threads 2]
"""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))  # the other benchmarks
from bench_predict import best, tower_flops  # noqa: E402

CASES = (
    ("kitti", "kitti2015/training/image_2/000000_10.png", "kitti2015/training/image_3/000000_10.png", 228),
    ("oakd", "oakd/corridor_left.png", "oakd/corridor_right.png", 96),
)
# maps, layers, skip maps; the first is mccnn_fst_mb's and mccnn_fst_kitti's network
WIDTHS = ((64, 5, 32), (32, 5, 16), (32, 4, 16), (28, 5, 16), (32, 5, 8), (28, 5, 8), (24, 5, 16), (24, 5, 8))


def flops_per_pixel(metric, max_disparity: int) -> float:
    """Both towers (the skip's 1x1 conv too) and the band's dot products, per pixel (as bench_predict.py counts)."""
    descriptor = metric.tower.features + metric.skip_features
    return 2 * tower_flops(metric, 1, 1) + 2.0 * descriptor * (max_disparity + 1)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data-root", default=os.environ.get("SSDM_DATA_ROOT", ""))
    parser.add_argument("--threads", type=int, default=0, help="torch threads (0: its default)")
    parser.add_argument("--repeat", type=int, default=3)
    args = parser.parse_args()
    root = Path(args.data_root) if args.data_root else None
    if root is None or not root.is_dir():
        sys.exit("skipped: no data root; give --data-root or set SSDM_DATA_ROOT (e.g. /work/shared/data)")
    import zoo
    from datamodules.formats import read_gray
    from datamodules.lines import pair_to_sample
    from datamodules.pairs import StereoPair
    from ssdm_lightning.evaluation.metrics import wta_disparity
    from ssdm_lightning.system.hardware import cpu_description, matmul_rate

    if args.threads:
        torch.set_num_threads(args.threads)
    torch.manual_seed(0)
    pairs = {}
    for name, left, right, max_disp in CASES:
        if not (root / left).is_file() or not (root / right).is_file():
            print(f"# {name}: skipped, {root / left} or {root / right} not found")
            continue
        sample = pair_to_sample(StereoPair(name, read_gray(root / left), read_gray(root / right), max_disp))
        pairs[name] = (sample["left"][None], sample["right"][None], max_disp)
    print(f"# CPU: {cpu_description()}; torch {torch.__version__}, {torch.get_num_threads()} threads")
    print(f"# float32 matmul {matmul_rate(torch.float32):.0f} GFLOP/s (2048^2)")
    times: dict[tuple, dict[str, float]] = {}
    flops: dict[tuple, dict[str, float]] = {}
    with torch.inference_mode():
        for width in WIDTHS:
            maps, layers, skip = width
            metric = zoo.get_model(
                "mccnn_fst_skip", preset="middlebury", features=maps, num_layers=layers, skip_features=skip
            ).eval()
            times[width], flops[width] = {}, {}
            for name, (left, right, max_disp) in pairs.items():
                _, seconds = best(lambda: wta_disparity(metric.cost_volume(left, right, max_disp)), args.repeat)
                times[width][name], flops[width][name] = seconds, flops_per_pixel(metric, max_disp)
    full = WIDTHS[0]
    names = list(pairs)
    print(
        "| maps, layers, skip maps | " + " | ".join(f"{n}: FLOPs / full | {n}: s | {n}: speed-up" for n in names) + " |"
    )
    print("|---" * (1 + 3 * len(names)) + "|")
    for width in WIDTHS:
        cells = [
            f"{flops[width][n] / flops[full][n]:.2f} | {times[width][n]:.2f} | {times[full][n] / times[width][n]:.2f}"
            for n in names
        ]
        print(f"| {', '.join(map(str, width))} | " + " | ".join(cells) + " |")


if __name__ == "__main__":
    main()
