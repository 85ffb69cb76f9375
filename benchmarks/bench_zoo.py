"""Speed of the zoo's metrics on a KITTI-sized pair: WTA disparity and one training step, vs a matmul.

For each model: the time to a winner-take-all disparity map of a 370x1226 pair at D = 228 (embedding +
cost volume + argmax, under ``torch.inference_mode``), its FLOPs, the achieved GFLOP/s, and the ratio to
the FLOP bound at the float32 matmul rate measured in the same run; then one training step (forward,
backward, Adam) on 64 line pairs (strips ``(64, 1, rf, 1226)`` x2, ``S(r, +)``, a hinge loss).

    python benchmarks/bench_zoo.py [--models mccnn_fst ad] [--repeats 3]

``mccnn_acrt`` evaluates its head on all ``W * (D+1)`` pairs of every row (about 90 TFLOP for the pair):
its WTA time is measured on ``--acrt-rows`` rows and scaled to the image (marked ``*``); its training
step likewise on ``--acrt-lines`` lines. FLOPs count multiply-adds as 2; band FLOPs of the ``l1``/``l2``
metrics and of AD count 3 per descriptor element and pair (difference, abs/square, sum).
"""

from __future__ import annotations

import argparse
import platform
import statistics
import time
from collections.abc import Callable

import torch

import zoo
from zoo.base import StereoMetric

HEIGHT, WIDTH, DISP = 370, 1226, 228


def timed(fn: Callable[[], object], repeats: int) -> float:
    """Median wall time of ``repeats`` calls after one warm-up call."""
    fn()
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        times.append(time.perf_counter() - start)
    return statistics.median(times)


def matmul_rate(repeats: int, n: int = 2048) -> float:
    """GFLOP/s of a float32 ``n x n`` matmul."""
    a, b = torch.randn(n, n), torch.randn(n, n)
    return 2 * n**3 / timed(lambda: a @ b, max(repeats, 5)) / 1e9


def tower_flops(convs: torch.nn.ModuleList, rows: int, width: int, pad_height: bool) -> float:
    """FLOPs of a conv tower on one ``rows x width`` image (or strip, without height padding)."""
    total = 0.0
    for conv in convs:
        k = conv.kernel_size[0]
        if not pad_height:
            rows -= k - 1
        total += 2.0 * rows * width * conv.out_channels * conv.in_channels * k * k
    return total


def embed_flops(model: StereoMetric, rows: int, width: int, pad_height: bool) -> float:
    """FLOPs to embed one image (or strip)."""
    if isinstance(model, zoo.MCCNNAcrt):
        return tower_flops(model.tower.convs, rows, width, pad_height)
    tower = getattr(model, "tower", None) or getattr(model, "tower_left", None)
    if tower is not None:
        return tower_flops(tower.convs, rows, width, pad_height)
    out_rows = rows if pad_height else rows - model.receptive_field + 1
    return float(out_rows * width * model.receptive_field**2)  # copies (AD) or comparisons (census)


def band_flops(model: StereoMetric, lines: int, width: int, disp: int) -> float:
    """FLOPs of the banded similarity of ``lines`` line pairs."""
    pairs = float(lines) * width * (disp + 1)
    if isinstance(model, zoo.MCCNNAcrt):
        units, feats = model.fc[0].out_features, model.fc[0].in_features // 2
        per_pixel = 2 * 2.0 * feats * units  # the split first layer, once per pixel and side
        per_pair = 2.0 * units + (len(model.fc) - 1) * (2.0 * units * units + units) + 2.0 * units
        return lines * width * per_pixel + pairs * per_pair
    if isinstance(model, zoo.AbsoluteDifference):
        return 3.0 * pairs * model.receptive_field**2
    feats = model.embed(torch.zeros(1, model.in_channels, model.receptive_field, 16), pad_height=False).shape[1]
    return pairs * feats * (2.0 if model.band_metric == "dot" or isinstance(model, zoo.Census) else 3.0)


def bench_wta(model: StereoMetric, left: torch.Tensor, right: torch.Tensor, repeats: int) -> dict[str, float]:
    """Seconds for embedding alone, the cost volume (embedding + band) and WTA (volume + argmax)."""
    with torch.inference_mode():
        t_embed = timed(lambda: (model.embed(left, "left"), model.embed(right, "right")), repeats)
        t_volume = timed(lambda: model.cost_volume(left, right, DISP), repeats)
        t_wta = timed(lambda: model.cost_volume(left, right, DISP).argmax(dim=1), repeats)
    return {"embed": t_embed, "volume": t_volume, "wta": t_wta}


def bench_train(model: StereoMetric, lines: int, repeats: int) -> float:
    """Seconds per training step on ``lines`` strips x2 (forward, backward, Adam)."""
    gen = torch.Generator().manual_seed(0)
    ref = torch.randn(lines, model.in_channels, model.receptive_field, WIDTH, generator=gen)
    pos = torch.randn(lines, model.in_channels, model.receptive_field, WIDTH, generator=gen)
    optim = torch.optim.Adam(model.parameters(), lr=1e-4)

    def step() -> None:
        optim.zero_grad(set_to_none=True)
        band = model.line_similarity(ref, pos, DISP)  # (N, W, D+1)
        # hinge: disparity 0 should beat the best other disparity by 0.2 (only the cost matters here)
        others = band[:, DISP:, 1:].amax(dim=-1)
        loss = torch.relu(0.2 + others - band[:, DISP:, 0]).mean()
        loss.backward()
        optim.step()

    return timed(step, repeats)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--models", nargs="+", default=zoo.list_models())
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--acrt-rows", type=int, default=2)
    parser.add_argument("--acrt-lines", type=int, default=2)
    parser.add_argument("--train-lines", type=int, default=64)
    parser.add_argument("--no-train", action="store_true")
    parser.add_argument("--threads", type=int, default=0, help="torch threads (0: torch's default)")
    args = parser.parse_args()
    if args.threads:
        # on a shared, oversubscribed machine every parallel op waits for a descheduled thread: 1 is honest
        torch.set_num_threads(args.threads)
    torch.manual_seed(0)
    print(
        f"# {platform.processor() or platform.machine()}, {torch.get_num_threads()} threads, "
        f"torch {torch.__version__}, python {platform.python_version()}"
    )
    print(f"# pair {HEIGHT}x{WIDTH}, D={DISP}; training step on {args.train_lines} lines")
    header = (
        f"{'model':<17}{'mm GF/s':>8}{'WTA s':>9}{'embed s':>9}{'band %':>8}{'GFLOP':>10}{'GFLOP/s':>9}"
        f"{'x bound':>8}{'train s':>9}{'tr GFLOP':>9}{'tr GF/s':>8}{'tr %mm':>7}"
    )
    print(header)
    left = torch.randn(1, 1, HEIGHT, WIDTH)
    right = torch.randn(1, 1, HEIGHT, WIDTH)
    for name in args.models:
        model = zoo.get_model(name)
        acrt = isinstance(model, zoo.MCCNNAcrt)
        rows = args.acrt_rows if acrt else HEIGHT
        scale = HEIGHT / rows
        sub_l, sub_r = left[:, :, :rows], right[:, :, :rows]
        rate = matmul_rate(args.repeats)  # per model: the load of a shared machine drifts
        times = bench_wta(model, sub_l, sub_r, 1 if acrt else args.repeats)
        t_wta, t_embed = times["wta"] * scale, times["embed"] * scale
        flops = 2 * embed_flops(model, HEIGHT, WIDTH, True) + band_flops(model, HEIGHT, WIDTH, DISP)
        bound = flops / (rate * 1e9)
        mark = "*" if acrt else " "
        line = (
            f"{name:<17}{rate:>8.0f}{t_wta:>8.2f}{mark}{t_embed:>9.2f}"
            f"{100 * (times['volume'] * scale - t_embed) / t_wta:>7.0f}%"
            f"{flops / 1e9:>10.0f}{flops / t_wta / 1e9:>9.0f}{t_wta / bound:>8.2f}"
        )
        if model.trainable and not args.no_train:
            lines = args.acrt_lines if acrt else args.train_lines
            t_train = bench_train(model, lines, 1 if acrt else args.repeats) * args.train_lines / lines
            fwd = 2 * embed_flops(model, model.receptive_field, WIDTH, False) * args.train_lines
            fwd += band_flops(model, args.train_lines, WIDTH, DISP)
            train_flops = 3 * fwd  # backward ~ twice the forward
            gfs = train_flops / t_train / 1e9
            line += f"{t_train:>8.2f}{mark}{train_flops / 1e9:>9.0f}{gfs:>8.0f}{100 * gfs / rate:>6.0f}%"
        print(line, flush=True)
    print(
        "# mm GF/s = float32 2048^3 matmul measured just before the row; x bound = WTA time / (FLOPs at "
        "that rate); band % = (cost volume - embed) / WTA; tr %mm = training GFLOP/s / matmul rate; "
        "* = scaled from a few rows/lines"
    )


if __name__ == "__main__":
    main()
