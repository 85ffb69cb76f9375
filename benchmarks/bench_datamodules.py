"""Data loading + line sampling against an mccnn_fst training step on the same batch.

Loads KITTI 2015 (``--root``, default ``$SSDM_DATA_ROOT/kitti2015``) with :class:`Kitti2015DataModule`, then
times: ``setup`` (header checks), the first batch from each pair (decode + luma + normalisation, cached
per worker afterwards), a cached batch of ``--lines`` line triplets, and one training step of
``zoo.MCCNNFst`` on it (reference/positive/negative strips ``(N, 1, 9, W)``: embed, banded similarity,
a MIL-style hinge, backward, Adam). Target: cached sampling <= 5 % of the step.

    SSDM_DATA_ROOT=/work/shared/data python benchmarks/bench_datamodules.py [--device cuda]
"""

from __future__ import annotations

import argparse
import os
import platform
import time
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F

from datamodules import Kitti2015DataModule
from zoo import MCCNNFst


def _timed(fn, repeats: int, sync=lambda: None) -> float:
    sync()
    start = time.perf_counter()
    for _ in range(repeats):
        fn()
    sync()
    return (time.perf_counter() - start) / repeats


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--root", default=os.path.join(os.environ.get("SSDM_DATA_ROOT", "../shared/data"), "kitti2015"))
    parser.add_argument("--lines", type=int, default=64)
    parser.add_argument("--repeats", type=int, default=20)
    parser.add_argument("--steps", type=int, default=None, help="timed steps (default 10 on CUDA, 1 on CPU)")
    parser.add_argument("--device", default="cuda" if torch.cuda.is_available() else "cpu")
    args = parser.parse_args()
    if not Path(args.root).is_dir():
        raise SystemExit(f"no KITTI 2015 folder at {args.root!r}: pass --root or set SSDM_DATA_ROOT")
    device = torch.device(args.device)
    steps = args.steps or (10 if device.type == "cuda" else 1)
    sync = (lambda: torch.cuda.synchronize(device)) if device.type == "cuda" else (lambda: None)

    module = Kitti2015DataModule(args.root, use_test_images=True, lines_per_batch=args.lines, batches_per_epoch=10_000)
    start = time.perf_counter()
    module.setup("fit")
    setup_s = time.perf_counter() - start
    dataset = module.train_dataset()
    num_pairs = len(dataset.pairs)

    # cold: the first batch of every pair decodes it (once per worker)
    cold = []
    for index in range(num_pairs):
        start = time.perf_counter()
        dataset._decoded(index)
        cold.append(time.perf_counter() - start)
    cold_s = float(np.mean(cold))
    counter = iter(range(10**9))
    sample_s = _timed(lambda: dataset[next(counter) % len(dataset)], args.repeats)

    net = MCCNNFst("kitti").to(device)
    optimizer = torch.optim.Adam(net.parameters(), lr=1e-4)
    item = dataset[0]
    ref, pos, neg = (item[k].to(device) for k in ("reference", "positive", "negative"))
    max_disparity = int(item["max_disparity"])

    def step() -> None:
        optimizer.zero_grad(set_to_none=True)
        r, p, n = (net.embed_lines(x) for x in (ref, pos, neg))
        s_pos = net.similarity(r, p, max_disparity).amax(dim=2)  # (N, W): best match of each reference pixel
        s_neg = net.similarity(r, n, max_disparity).amax(dim=2)
        loss = F.relu(0.2 - s_pos[:, max_disparity:] + s_neg[:, max_disparity:]).mean()
        loss.backward()
        optimizer.step()

    step()  # warm-up (allocations, cudnn autotune)
    step_s = _timed(step, steps, sync)
    to_device_s = _timed(
        lambda: [item[k].to(device) for k in ("reference", "positive", "negative")], args.repeats, sync
    )

    width = ref.shape[-1]
    print(
        f"machine: {platform.machine()} {platform.processor() or ''} {os.cpu_count()} CPU(s); device {device}"
        f"{' ' + torch.cuda.get_device_name(device) if device.type == 'cuda' else ''}; "
        f"torch {torch.__version__}, numpy {np.__version__}, threads {torch.get_num_threads()}"
    )
    print(f"data: {args.root}: {num_pairs} training pairs (training + testing), {args.lines} lines x 9 rows x {width}")
    rows = [
        ("setup (header checks of all files)", setup_s),
        ("first batch of a pair (decode + normalise), mean", cold_s),
        ("batch of line triplets from the per-worker cache", sample_s),
        ("host -> device copy of the batch", to_device_s),
        ("mccnn_fst training step (fwd + bwd + Adam)", step_s),
    ]
    print(f"| {'what':<50} | {'ms':>9} |\n|{'-' * 52}|{'-' * 11}|")
    for what, seconds in rows:
        print(f"| {what:<50} | {seconds * 1e3:9.2f} |")
    print(f"ratio cached sampling / step: {sample_s / step_s:.3g} = {100 * sample_s / step_s:.3g} % (target <= 5%)")
    epoch = 100  # batches per epoch (the paper's)
    amortised = (cold_s * num_pairs + sample_s * epoch) / epoch
    print(f"ratio in the first epoch of {epoch} batches, decoding every pair once: {100 * amortised / step_s:.3g} %")


if __name__ == "__main__":
    main()
