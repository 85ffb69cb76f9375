"""Training throughput: lines/s, GFLOP/s and the share of the matmul rate, single-line strips vs line blocks.

For each preset (KITTI: W = 1226, D = 228; Middlebury: a quarter-size MiddEval3-like pair, W = 741,
D = 96), each block height k (1 = today's single-line strips) and each precision (float32, bf16 autocast),
one MC-CNN fst training step of ``--lines`` lines with CONTRASTIVE-DP (the default strategy) is timed phase
by phase, as ``SSDMModule.training_step`` runs it: data (the dataset item), embedding, similarity, DP, loss,
backward, optimizer. FLOPs count the convolutions and the band's products (multiply-adds as 2; the
backward as twice the forward); the share is against a 2048^3 matmul of the same precision measured in
the same run, on the same threads. The pairs are real where ``SSDM_DATA_ROOT`` holds KITTI 2012 and
MiddEval3 (else synthetic), and the weights are the shipped ones, so the DP sees trained similarities.

    python benchmarks/bench_train.py [--blocks 1 4 16 64] [--precisions float32 bf16] [--repeat 3]

The header prints the CPU model and its bf16 flags: bf16 pays only where the CPU has native bf16
(``amx_bf16`` / ``avx512_bf16``) or on a GPU; elsewhere it is emulated and many times slower.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import platform
import statistics
import time
from pathlib import Path

import torch

import datamodules
import zoo
from datamodules.lines import line_groups
from ssdm_lightning.strategies import ContrastiveDP, contrastive_dp, dp
from ssdm_lightning.system.hardware import cpu_description, matmul_rate

PRESETS = {
    # preset: (width, max_disparity, weights, pair source)
    "kitti": (1226, 228, "mccnn_fst_kitti_9x9"),
    "middlebury": (741, 96, "mccnn_fst_mb"),
}
PHASES = ("data", "embed", "similarity", "dp", "select", "loss", "backward", "optimizer")


def real_pairs(preset: str, width: int, max_disparity: int) -> list | None:
    """KITTI 2012 training pairs or MiddEval3 trainingQ pairs from SSDM_DATA_ROOT, cropped to ``width``."""
    root = os.environ.get("SSDM_DATA_ROOT")
    if not root:
        return None
    try:
        if preset == "kitti":
            module = datamodules.get_datamodule(
                "kitti2012", root=str(Path(root) / "kitti2012"), max_disparity=max_disparity
            )
        else:
            module = datamodules.get_datamodule(
                "middlebury",
                root=str(Path(root) / "middlebury"),
                resolution="Q",
                strip_height=11,
                max_disparity=max_disparity,
            )
        module.setup("fit")
    except (FileNotFoundError, ValueError) as err:
        print(f"# {preset}: no real pairs ({err}); synthetic instead")
        return None
    pairs = []
    for pair in module.pairs("train"):
        pair = pair.load()
        if pair.shape[1] >= width and pair.shape[0] >= 160:
            pairs.append(datamodules.StereoPair(pair.name, pair.left[:, :width], pair.right[:, :width], max_disparity))
    return pairs or None


def synthetic_pairs(width: int, max_disparity: int) -> list:
    return [datamodules.make_synthetic_pair(370, width, max_disparity, seed=k, name=f"synthetic/{k}") for k in range(2)]


def step_flops(metric: zoo.StereoMetric, groups: list[dict]) -> float:
    """FLOPs of one training step (forward x 3): the tower on every strip and the band of every line."""
    total = 0.0
    for group in groups:
        blocks, _, rows, width = group["reference"].shape
        lines = group["rows"].numel()
        n_disp = int(group["max_disparity"]) + 1
        for conv in metric.tower.convs:
            k = conv.kernel_size[0]
            rows -= k - 1
            total += 2 * 2.0 * blocks * rows * width * conv.out_channels * conv.in_channels * k * k  # 2 sides
        total += 2.0 * lines * width * n_disp * metric.tower.features
    return 3 * total


class _Timer:
    """Accumulates the seconds spent in a wrapped function (the DP inside a strategy's selection)."""

    def __init__(self, fn):
        self.fn, self.seconds = fn, 0.0

    def __call__(self, *args, **kwargs):
        start = time.perf_counter()
        try:
            return self.fn(*args, **kwargs)
        finally:
            self.seconds += time.perf_counter() - start


def time_step(
    metric, strategy, optimizer, dataset, key: int, precision: str, path: str
) -> tuple[dict[str, float], int]:
    """Seconds per phase of one training step on dataset item ``key`` as ``SSDMModule.training_step``
    runs it, and the DP iterations. ``path``: ``"select"`` (bands without autograd, the strategy's cells
    recomputed with it: the training step's way) or ``"dense"`` (bands with autograd and the strategy's
    forward: the way before line blocks)."""
    times = dict.fromkeys(PHASES, 0.0)
    clock = time.perf_counter
    dp_timer = _Timer(dp.solve_max_mean_path)
    contrastive_dp.solve_max_mean_path = dp.solve_max_mean_path = dp_timer
    t0 = clock()
    groups = line_groups(dataset[key])
    times["data"] = clock() - t0
    autocast = torch.autocast("cpu", dtype=torch.bfloat16) if precision == "bf16" else contextlib.nullcontext()
    optimizer.zero_grad(set_to_none=True)
    losses, iterations = [], 0
    try:
        with autocast:
            for group in groups:
                k = group["rows"].numel() // group["reference"].shape[0]
                max_disparity = int(group["max_disparity"])
                t = clock()
                ref = metric.embed_blocks(group["reference"], "left", k)
                pos = metric.embed_blocks(group["positive"], "right", k)
                times["embed"] += clock() - t
                t = clock()
                if path == "select":
                    with torch.no_grad():
                        sim = metric.similarity(ref, pos, max_disparity)
                    times["similarity"] += clock() - t
                    t = clock()
                    terms = strategy.select(sim)
                    times["select"] += clock() - t
                    t = clock()
                    out = terms.loss(lambda band, line, i, d: metric.cell_similarity(ref, pos, line, i, d))
                else:
                    sim = metric.similarity(ref, pos, max_disparity)
                    times["similarity"] += clock() - t
                    t = clock()
                    out = strategy(sim)
                times["loss"] += clock() - t
                losses.append(out.loss * group["rows"].numel())
        t = clock()
        loss = torch.stack(losses).sum() / sum(g["rows"].numel() for g in groups)
        loss.backward()
        times["backward"] = clock() - t
        t = clock()
        optimizer.step()
        times["optimizer"] = clock() - t
    finally:
        contrastive_dp.solve_max_mean_path = dp.solve_max_mean_path = dp_timer.fn
    # the DP ran inside the selection (or inside forward's loss): its own column
    times["dp"] = dp_timer.seconds
    times["select" if path == "select" else "loss"] -= dp_timer.seconds
    return times, iterations


def bench(preset: str, block: int, precision: str, path: str, args, pairs: list) -> dict:
    width, max_disparity, weights = PRESETS[preset]
    metric = zoo.pretrained(weights) if weights in zoo.list_pretrained() else zoo.get_model("mccnn_fst", preset=preset)
    metric.train()
    strategy = ContrastiveDP()
    optimizer = torch.optim.Adam(metric.parameters(), lr=1e-4)
    groups = max(1, min(args.pairs_per_batch, args.lines // block))
    dataset = datamodules.LineTripletDataset(
        pairs, metric.receptive_field, args.lines, 10_000, seed=0, block_height=block, pairs_per_batch=groups
    )
    step = lambda key: time_step(metric, strategy, optimizer, dataset, key, precision, path)  # noqa: E731
    step(0)  # warm-up: kernels compiled, caches filled
    runs = [step(1 + r) for r in range(args.repeat)]
    phases = {p: statistics.median(r[0][p] for r in runs) for p in PHASES}
    total = sum(phases.values())
    flops = step_flops(metric, line_groups(dataset[1]))
    return {
        "preset": preset,
        "block_height": block,
        "precision": precision,
        "path": path,
        "lines": args.lines,
        "pairs_per_batch": groups,
        "step_s": total,
        "lines_per_s": args.lines / total,
        "gflops": flops / 1e9,
        "gflop_per_s": flops / total / 1e9,
        "phases_s": phases,
    }


BASELINE_SNIPPET = """
import contextlib, json, os, statistics, sys, time
import torch, datamodules, zoo
from ssdm_lightning.training.module import SSDMModule
preset, precision, lines, root = sys.argv[1], sys.argv[2], int(sys.argv[3]), sys.argv[4]
if preset == "kitti":
    dm = datamodules.get_datamodule("kitti2012", root=root + "/kitti2012", lines_per_batch=lines)
    weights = "mccnn_fst_kitti_9x9"
else:
    dm = datamodules.get_datamodule("middlebury", root=root + "/middlebury", resolution="Q", strip_height=11,
                                    max_disparity=96, lines_per_batch=lines)
    weights = "mccnn_fst_mb"
dm.setup("fit")
module = SSDMModule(net=zoo.PRETRAINED[weights].model, preset=preset)  # the architecture of the shipped weights
module.metric.load_state_dict(zoo.pretrained(weights).state_dict())
module.log = lambda *a, **k: None
optimizer = torch.optim.Adam(module.metric.parameters(), lr=1e-4)
dataset = dm.train_dataset()
def step(k):
    start = time.perf_counter()
    batch = dataset[k]
    optimizer.zero_grad()
    with torch.autocast("cpu", dtype=torch.bfloat16) if precision == "bf16" else contextlib.nullcontext():
        loss = module.training_step(batch, k)
    loss.backward()
    optimizer.step()
    return time.perf_counter() - start
step(0)
print(json.dumps(statistics.median(step(k) for k in range(1, 6))))
"""


def baseline_step(checkout: Path, preset: str, precision: str, lines: int) -> float | None:
    """Seconds of one ``SSDMModule.training_step`` (+ backward, Adam) of another checkout (e.g. the commit
    before line blocks) on the real pairs, run in a subprocess with that checkout first on the path."""
    import subprocess
    import sys

    root = os.environ.get("SSDM_DATA_ROOT")
    if not root:
        return None
    proc = subprocess.run(
        [sys.executable, "-c", BASELINE_SNIPPET, preset, precision, str(lines), root],
        env=dict(os.environ, PYTHONPATH=str(checkout)),
        capture_output=True,
        text=True,
    )
    if proc.returncode != 0:
        print(f"# baseline {checkout} failed: {proc.stderr.strip().splitlines()[-1:]}")
        return None
    return float(proc.stdout.strip().splitlines()[-1])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--presets", nargs="+", default=list(PRESETS), choices=list(PRESETS))
    parser.add_argument("--blocks", nargs="+", type=int, default=[1, 4, 16, 64])
    parser.add_argument(
        "--paths",
        nargs="+",
        default=["dense", "select"],
        choices=["dense", "select"],
        help="dense: bands with autograd and the strategy's forward (before line blocks); "
        "select: the strategy's cells recomputed with autograd (the training step)",
    )
    parser.add_argument("--precisions", nargs="+", default=["float32", "bf16"], choices=["float32", "bf16"])
    parser.add_argument("--lines", type=int, default=64)
    parser.add_argument("--pairs-per-batch", type=int, default=4, help="groups per batch (capped at the blocks)")
    parser.add_argument("--repeat", type=int, default=3)
    parser.add_argument("--json", type=Path, default=None, help="also write the rows here")
    parser.add_argument(
        "--baseline-checkout",
        type=Path,
        default=None,
        help="also time the training step of this checkout (e.g. a worktree of the commit before "
        "line blocks) on the same pairs; lines/s are then also given against it",
    )
    args = parser.parse_args()
    torch.manual_seed(0)
    print(f"# {cpu_description()}")
    print(
        f"# {torch.get_num_threads()} threads, torch {torch.__version__}, python {platform.python_version()}, "
        f"{args.lines} lines a step in up to {args.pairs_per_batch} pairs, CONTRASTIVE-DP, MC-CNN fst (shipped weights)"
    )
    rates = {p: matmul_rate(torch.bfloat16 if p == "bf16" else torch.float32) for p in args.precisions}
    print("# matmul 2048^3: " + ", ".join(f"{p} {r:.0f} GFLOP/s" for p, r in rates.items()))
    rows = []
    header = (
        f"{'preset':<11}{'path':>7}{'k':>4}{'prec':>8}{'step s':>8}{'lines/s':>9}{'x base':>7}{'GFLOP/s':>9}"
        f"{'%mm':>6}" + "".join(f"{p[:6]:>8}" for p in PHASES)
    )
    print(header)
    baselines = {}
    for preset in args.presets:
        width, max_disparity, _ = PRESETS[preset]
        pairs = real_pairs(preset, width, max_disparity) or synthetic_pairs(width, max_disparity)
        base = None
        if args.baseline_checkout is not None:
            for precision in args.precisions:
                seconds = baseline_step(args.baseline_checkout, preset, precision, args.lines)
                if seconds is not None:
                    baselines[preset, precision] = args.lines / seconds
                    print(
                        f"{preset:<11}{'before':>7}{1:>4}{precision:>8}{seconds:>8.2f}{args.lines / seconds:>9.1f}"
                        f"   (the training step of {args.baseline_checkout}, real pairs of the preset)",
                        flush=True,
                    )
        for precision in args.precisions:
            for path in args.paths:
                # the dense path is the step before line blocks: single-line strips only
                for block in [1] if path == "dense" and len(args.paths) > 1 else args.blocks:
                    row = bench(preset, block, precision, path, args, pairs)
                    row["matmul_gflop_per_s"] = rates[precision]
                    row["share_of_matmul"] = row["gflop_per_s"] / rates[precision]
                    base = row["lines_per_s"] if base is None else base
                    row["speedup_vs_base"] = row["lines_per_s"] / base
                    before = baselines.get((preset, "float32"))
                    row["speedup_vs_before_float32"] = None if before is None else row["lines_per_s"] / before
                    rows.append(row)
                    shares = "".join(f"{100 * row['phases_s'][p] / row['step_s']:>7.0f}%" for p in PHASES)
                    print(
                        f"{preset:<11}{path:>7}{block:>4}{precision:>8}{row['step_s']:>8.2f}{row['lines_per_s']:>9.1f}"
                        f"{row['speedup_vs_base']:>7.1f}{row['gflop_per_s']:>9.0f}{100 * row['share_of_matmul']:>5.0f}%"
                        f"{shares}" + (f"  {row['speedup_vs_before_float32']:.1f}x before" if before else ""),
                        flush=True,
                    )
    print(
        "# x base: lines/s against the preset's first row (float32, dense, k = 1: the step before line blocks, "
        "with today's DP kernel); %mm: GFLOP/s against the matmul rate of the row's precision; phase columns: share "
        "of the step (select: the strategy's maxima and cell lists, without the DP)"
    )
    if args.json:
        args.json.write_text(
            json.dumps(
                {
                    "cpu": cpu_description(),
                    "matmul": rates,
                    "rows": rows,
                    "before": {f"{p}/{q}": v for (p, q), v in baselines.items()},
                },
                indent=2,
            )
        )


if __name__ == "__main__":
    main()
