"""Cost of the CONTRASTIVE-DP matching step (max_mean_path) against one MC-CNN fst training step.

Batch: 64 lines of width 1226, D = 228 (KITTI 2012), strips (64, 1, 9, 1226) x 3. The DP runs on
S(r, +) of that very batch. Prints a table (seconds, ratio to the step) and the Dinkelbach iterations.

    python benchmarks/bench_max_mean_path.py [--lines 64] [--width 1226] [--max-disp 228] [--repeat 2]
"""

from __future__ import annotations

import argparse
import platform
import sys
from pathlib import Path

import torch

from ssdm_lightning.strategies import contrastive_loss, numba_available, solve_max_mean_path
from zoo import MCCNNFst

sys.path.insert(0, str(Path(__file__).resolve().parent))  # the other benchmarks
from bench_pipeline import timed as timed_once  # noqa: E402  (one synchronized wall-time measurement)


def timed(fn, repeat: int, device: torch.device) -> tuple[float, object]:
    """Best wall time of ``repeat`` runs (after one warm-up run) and the last result."""
    out = fn()
    best = float("inf")
    for _ in range(repeat):
        out, seconds = timed_once(fn, device)
        best = min(best, seconds)
    return best, out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--lines", type=int, default=64)
    ap.add_argument("--width", type=int, default=1226)
    ap.add_argument("--max-disp", type=int, default=228)
    ap.add_argument("--repeat", type=int, default=2)
    ap.add_argument("--device", default="cuda" if torch.cuda.is_available() else "cpu")
    args = ap.parse_args()
    dev = torch.device(args.device)
    torch.manual_seed(0)
    net = MCCNNFst("kitti").to(dev)
    opt = torch.optim.Adam(net.parameters(), lr=1e-4)
    # random-ish strips: a smooth random texture and its copy shifted by a disparity (a plausible S(r, +))
    base = torch.nn.functional.avg_pool2d(torch.randn(args.lines, 1, 9, args.width + 64), (1, 3), 1, (0, 1))
    ref = base[..., 32 : 32 + args.width].contiguous().to(dev)
    pos = base[..., 32 - 20 : 32 - 20 + args.width].contiguous().to(dev)
    neg = torch.randn(args.lines, 1, 9, args.width, device=dev)

    def step() -> torch.Tensor:
        opt.zero_grad(set_to_none=True)
        sim = net.line_similarity(ref, pos, args.max_disp)
        net.line_similarity(neg, pos, args.max_disp)  # the third strip's embedding, as MIL would need
        loss = contrastive_loss(sim).loss
        loss.backward()
        opt.step()
        return sim.detach()

    t_step, sim = timed(step, args.repeat, dev)
    rows = [("mccnn_fst step (fwd+bwd+Adam)", t_step, None)]
    backends = ["torch"] + (["numba"] if numba_available() else [])
    iterations = {}
    for backend in backends:
        t, res = timed(lambda: solve_max_mean_path(sim, backend), args.repeat, dev)
        iterations[backend] = res.iterations.float()
        rows.append((f"max_mean_path [{backend}]", t, None))
    print(f"machine: {platform.processor() or platform.machine()}, {torch.get_num_threads()} threads, device {dev}")
    print(f"torch {torch.__version__}; batch {args.lines} lines, W={args.width}, D={args.max_disp}")
    print(f"{'what':34s} {'seconds':>9s} {'/ step':>8s}")
    for name, t, _ in rows:
        print(f"{name:34s} {t:9.3f} {t / t_step:8.1%}")
    for backend, it in iterations.items():
        print(f"Dinkelbach iterations [{backend}]: mean {it.mean():.2f}, max {int(it.max())}")


if __name__ == "__main__":
    main()
