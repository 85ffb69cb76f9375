"""Where the time of ``ssdm predict`` / ``disparity()`` goes, stage by stage, against the FLOP floor.

Two pairs: KITTI 2015 ``000000_10`` (1242x375, D 228, weights ``mccnn_fst_kitti``, pipeline ``kitti2015``) and
an OAK-D 640x480 pair (``corridor``, D 96, ``mccnn_fst_mb``, ``middlebury``). For each, the best of
``--repeat`` runs of every stage: loading the pair, the two towers, the banded similarity (from the towers'
descriptors), the volume as predict computes it (towers and similarity row chunk by row chunk), the argmax,
the WTA map (volume + argmax), each pipeline step alone on its own inputs, the mask,
writing the map, and the whole ``disparity()`` call without and with the pipeline; then OpenCV SGBM (3WAY,
blockSize 5) with its invalid pixels filled from the background, the same way.

The floor is measured in the same run, in the towers' precision: the FLOPs of both towers at the rate of one
3x3 64-map convolution of the towers' row chunk (channels-last), plus the band's FLOPs (``2 F (D+1) H W``)
at the float32 matmul rate (the similarities are float32 in every precision, :mod:`zoo.similarity`). The
WTA map's ratio is its time over that floor. The CPU's model, SIMD and bf16 flags head the output.

    python benchmarks/bench_predict.py --data-root /work/shared/data [--threads 2] [--precision auto]
    python benchmarks/bench_predict.py --data-root /work/shared/data --tiers   # full against fast weights, and SGBM

The data root comes from ``--data-root`` or ``SSDM_DATA_ROOT``; a pair whose files are absent is skipped
with a line saying which file. On a shared machine take the lock first (``flock /tmp/ssdm_cpu.lock ...``).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F

sys.path.insert(0, str(Path(__file__).resolve().parent))  # the other benchmarks
from pool_select import sgbm_filled  # noqa: E402  (OpenCV SGBM 3WAY with background fill, as the pools score it)

CASES = (
    # name, left, right (relative to the data root), weights, pipeline, max disparity, writer
    ("kitti2015 000000_10", "kitti2015/training/image_2/000000_10.png", "kitti2015/training/image_3/000000_10.png",
     "mccnn_fst_kitti", "kitti2015", 228, "kitti"),
    ("oakd corridor", "oakd/corridor_left.png", "oakd/corridor_right.png", "mccnn_fst_mb", "middlebury", 96, "pfm"),
)  # fmt: skip

# each case's full weights -> their fast tier (issue 42: a quarter of the FLOPs or less, the same recipe)
FAST_TIER = {"mccnn_fst_kitti": "mccnn_fst_kitti_fast", "mccnn_fst_mb": "mccnn_fst_mb_fast"}


def best(fn: Callable[[], object], repeat: int) -> tuple[object, float]:
    """``fn()``'s last result and its fastest wall time of ``repeat`` runs (the first also warms caches)."""
    times, out = [], None
    for _ in range(repeat):
        # the last result freed first: a volume kept alive while the next is made would add a fresh volume's
        # first touch to every run (the "volume as predict" row read 2x the WTA map's time that way)
        out = None
        start = time.perf_counter()
        out = fn()
        times.append(time.perf_counter() - start)
    return out, min(times)


def case_paths(case: tuple, root: Path) -> tuple[Path, Path] | None:
    """The case's left and right files under ``root``, or None (said in one line) where one is absent."""
    name, left_rel, right_rel = case[:3]
    paths = (root / left_rel, root / right_rel)
    for path in paths:
        if not path.is_file():
            print(f"\n## {name}: skipped, {path} not found")
            return None
    return paths


def sgbm_seconds(left_gray: np.ndarray, right_gray: np.ndarray, max_disparity: int, repeat: int) -> float:
    """The fastest of ``repeat`` runs of OpenCV SGBM with its fill (:func:`sgbm_filled`) on the 8-bit pair."""
    left8 = np.clip(left_gray, 0, 255).round().astype(np.uint8)
    right8 = np.clip(right_gray, 0, 255).round().astype(np.uint8)
    return best(lambda: sgbm_filled(left8, right8, max_disparity), repeat)[1]


def precision_context(dtype: torch.dtype | None):
    return (lambda: torch.autocast("cpu", dtype=dtype)) if dtype is not None else (lambda: torch.no_grad())


def conv_rate(width: int, rows: int, dtype: torch.dtype | None, repeat: int) -> float:
    """GFLOP/s of one 3x3 64 -> 64 convolution of a ``(1, 64, rows, width)`` channels-last map (zero padded),
    under ``dtype`` autocast (None: float32)."""
    x = torch.randn(1, 64, rows, width).contiguous(memory_format=torch.channels_last)
    w = torch.randn(64, 64, 3, 3)
    with torch.inference_mode(), precision_context(dtype)():
        _, t = best(lambda: F.conv2d(x, w, padding=1), max(repeat, 3) + 1)
    return 2.0 * 64 * 64 * 9 * rows * width / t / 1e9


def tower_flops(metric, height: int, width: int) -> float:
    """FLOPs of one image's tower (convolutions and the skip's 1x1), without the row chunks' halo."""
    total = 0.0
    for conv in metric.tower.convs:
        k = conv.kernel_size[0]
        total += 2.0 * height * width * conv.out_channels * conv.in_channels * k * k
    skip = getattr(metric, "skip", None)
    if skip is not None:
        total += 2.0 * height * width * skip.out_channels * skip.in_channels
    return total


def pipeline_stages(vol, left, right, config, workspace, repeat: int) -> list[tuple[str, float]]:
    """The dense pipeline's steps (the left-right check and both fills on, as ``disparity()`` runs it), each timed
    alone on its own inputs: SGM on both views with the left-right check (``stop_after="sgm"``; the compiled SGM
    reads the similarities, so their conversion to costs is part of it), then each refinement step the config
    runs, and last the whole pipeline. (A step timed as the pipeline up to it less the pipeline up to the step
    before was the difference of two noisy times, negative at times.) The sub-pixel step's costs are the left view's SGM costs, as in the presets
    timed here (no aggregation or adaptive weights before SGM)."""
    from ssdm_lightning.pipeline import bilateral_filter, fill_mismatches, fill_occlusions, median_filter, run_pipeline
    from ssdm_lightning.pipeline.refine import subpixel
    from ssdm_lightning.pipeline.sgm import aggregate_similarity
    from ssdm_lightning.pipeline.volume import cost_from_similarity

    cfg = dataclasses.replace(config, lr_check=True, fill_occlusions=True, fill_mismatches=True)
    details: dict = {}
    until_sgm = dataclasses.replace(cfg, stop_after="sgm")
    disp, t = best(lambda: run_pipeline(vol, None, left, right, until_sgm, workspace, details=details), repeat)
    labels = details["labels"]
    stages = [("pipeline: SGM, both views, and the left-right check", t)]
    occluded, t = best(lambda: fill_occlusions(disp, labels), repeat)
    stages.append(("pipeline: occlusion fill", t))
    filled, t = best(lambda: fill_mismatches(occluded, labels, backend=cfg.backend), repeat)
    stages.append(("pipeline: mismatch fill", t))
    if cfg.subpixel:
        if cfg.sgm:
            params = (cfg.pi1, cfg.pi2, cfg.q1, cfg.q2, cfg.alpha1, cfg.tau_so)
            cost, _ = aggregate_similarity(vol, left, right, params, cfg.similarity, -1, False, cfg.backend)
        else:
            cost = cost_from_similarity(vol, cfg.similarity)
        refined, t = best(lambda: subpixel(filled, cost), repeat)
        stages.append(("pipeline: subpixel", t))
        cost = None  # freed (a del would leave the timed closure above unbound)
    else:
        refined = filled
    if cfg.median:
        smoothed, t = best(lambda: median_filter(refined, cfg.median_size, backend=cfg.backend), repeat)
        stages.append(("pipeline: median", t))
    else:
        smoothed = refined
    if cfg.bilateral:
        _, t = best(lambda: bilateral_filter(smoothed, cfg.blur_sigma, cfg.blur_t, backend=cfg.backend), repeat)
        stages.append(("pipeline: bilateral", t))
    _, t = best(lambda: run_pipeline(vol, None, left, right, cfg, workspace, details={}), repeat)
    stages.append(("pipeline (whole, run_pipeline)", t))
    return stages


def run_case(case: tuple, root: Path, precision: str, repeat: int, mm32: float, tier: str = "full") -> dict | None:
    import zoo
    from datamodules.formats import read_gray, write_image, write_kitti_disparity, write_pfm
    from datamodules.lines import pair_to_sample
    from datamodules.pairs import StereoPair
    from ssdm_lightning.evaluation.metrics import wta_disparity
    from ssdm_lightning.inference import PredictOptions, disparity, predict_volume, textured
    from ssdm_lightning.pipeline import PipelineWorkspace, load_pipeline_config
    from ssdm_lightning.system.hardware import matmul_rate

    try:
        from ssdm_lightning.system.hardware import tower_precision
    except ImportError:  # a tree from before precision="auto" (a before / after comparison): float32

        def tower_precision(precision, device):
            return None, None

    name, left_rel, right_rel, weights, pipeline, max_disp, writer = case
    weights = FAST_TIER[weights] if tier == "fast" else weights
    paths = case_paths(case, root)
    if paths is None:
        return None
    left_path, right_path = paths
    dtype, line = tower_precision(precision, "cpu")
    if line:
        print(line)
    towers = precision_context(dtype)
    metric = zoo.pretrained(weights).eval()
    kind = metric.similarity_kind
    config = load_pipeline_config(pipeline, weights=weights, similarity=kind)

    def load():
        lg, rg = read_gray(left_path), read_gray(right_path)
        return lg, rg, pair_to_sample(StereoPair("pair", lg, rg, max_disp))

    (left_gray, right_gray, sample), t_load = best(load, repeat)
    left, right = sample["left"][None], sample["right"][None]
    height, width = left.shape[2:]
    stages: list[tuple[str, float, float | None]] = [("load (read both, normalise)", t_load, None)]

    with torch.inference_mode():
        with towers():
            (fl, fr), t_towers = best(lambda: (metric.embed(left, "left"), metric.embed(right, "right")), repeat)
        flops_towers = 2 * tower_flops(metric, height, width)
        stages.append(("towers (both images)", t_towers, flops_towers))
        feats = fl.shape[1]
        volume = torch.empty(1, height, width, max_disp + 1)
        chunk = metric.row_chunk or height

        def band():
            for r0 in range(0, height, chunk):
                r1 = min(height, r0 + chunk)
                metric._similarity_into(fl[0, :, r0:r1].permute(1, 0, 2), fr[0, :, r0:r1].permute(1, 0, 2), max_disp,
                                        volume[0, r0:r1])  # fmt: skip
            return volume

        _, t_band = best(band, repeat)
        flops_band = 2.0 * feats * (max_disp + 1) * height * width
        stages.append(("similarity (band, from descriptors)", t_band, flops_band))
        fl = fr = volume = None  # freed (a del would leave the timed closures above unbound)

        def cost_volume():
            with towers():
                return metric.cost_volume(left, right, max_disp)

        vol, t_vol = best(cost_volume, repeat)
        stages.append(("volume as predict (towers + band)", t_vol, flops_towers + flops_band))
        _, t_argmax = best(lambda: wta_disparity(vol), repeat)
        stages.append(("argmax (wta_disparity)", t_argmax, None))
        vol = None  # freed (a del would leave the timed closures above unbound)
        _, t_wta = best(lambda: wta_disparity(cost_volume()), repeat)
        stages.append(("WTA map (volume + argmax)", t_wta, flops_towers + flops_band))
        vol = cost_volume()

        options = PredictOptions(**({"precision": precision} if precision != "32" else {}))
        workspace = PipelineWorkspace()
        stages.extend((label, t, None) for label, t in pipeline_stages(vol, left, right, config, workspace, repeat))
        (disp, mask), t_pred = best(lambda: predict_volume(vol, left, right, config, options, kind, workspace), repeat)
        stages.append(("pipeline + mask (predict_volume)", t_pred, None))
        _, t_tex = best(lambda: textured(left, metric.receptive_field), repeat)
        stages.append(("mask: textured", t_tex, None))
        vol = None  # freed (a del would leave the timed closures above unbound)

    d, m = disp[0].numpy(), mask[0].numpy()
    with tempfile.TemporaryDirectory() as tmp:

        def write():
            if writer == "kitti":
                write_kitti_disparity(Path(tmp) / "000000_10.png", d)
            else:
                write_pfm(Path(tmp) / "disp0.pfm", d)
            write_image(Path(tmp) / "mask.png", m.astype(np.uint8) * 255)

        _, t_write = best(write, repeat)
    stages.append(("writing (map + mask)", t_write, None))

    kwargs = dict(
        weights=weights, max_disparity=max_disp, device="cpu", **({"precision": precision} if precision != "32" else {})
    )
    _, t_disp_wta = best(lambda: disparity(str(left_path), str(right_path), pipeline=None, **kwargs), repeat)
    _, t_disp = best(lambda: disparity(str(left_path), str(right_path), pipeline=pipeline, **kwargs), repeat)
    stages.append(("disparity(pipeline=None): WTA + mask + fills", t_disp_wta, None))
    stages.append((f"disparity(pipeline={pipeline!r})", t_disp, None))
    t_sgbm = sgbm_seconds(left_gray, right_gray, max_disp, repeat)
    stages.append(("OpenCV SGBM 3WAY + fill", t_sgbm, None))

    # the faster of the towers' row chunk and the whole image, and the matmul again after the stages: on a
    # shared machine one short measurement can fall in a busy moment, and the floor is what the CPU can do
    rate = max(
        conv_rate(width, chunk + metric.receptive_field - 1, dtype, repeat), conv_rate(width, height, dtype, repeat)
    )
    mm32 = max(mm32, matmul_rate(torch.float32))
    floor = flops_towers / rate / 1e9 + flops_band / mm32 / 1e9
    print(
        f"\n## {name}: {width}x{height}, D {max_disp}, weights {weights}, pipeline {pipeline}, "
        f"towers {'float32' if dtype is None else 'bf16 autocast'}, best of {repeat}"
    )
    print(
        f"# floor: towers {flops_towers / 1e9:.0f} GFLOP at {rate:.0f} GFLOP/s (3x3 64-map conv, the faster of "
        f"{chunk + metric.receptive_field - 1}x{width} and {height}x{width}) + band {flops_band / 1e9:.1f} GFLOP at {mm32:.0f} GFLOP/s "
        f"(float32 matmul) = {floor:.2f} s"
    )
    print(f"{'stage':48s} {'s':>7s} {'GFLOP/s':>8s} {'x floor':>8s}")
    floors = {
        "towers (both images)": flops_towers / rate / 1e9,
        "similarity (band, from descriptors)": flops_band / mm32 / 1e9,
    }
    for label, seconds, flops in stages:
        gflops = f"{flops / seconds / 1e9:8.1f}" if flops else f"{'':8s}"
        own = floors.get(label, floor if flops else None)
        ratio = f"{seconds / own:8.2f}" if own else ""
        print(f"{label:48s} {seconds:7.3f} {gflops} {ratio}")
    print(
        f"# WTA map {t_wta:.2f} s = {t_wta / floor:.2f}x the floor; with the pipeline {t_disp:.2f} s "
        f"({1 / t_disp:.2f} pairs/s); SGBM + fill {t_sgbm:.2f} s"
    )
    return {"wta": t_wta, "floor": floor, "pipeline": t_disp, "sgbm": t_sgbm}


def side_by_side(
    case: tuple, root: Path, repeat: int, fast_settings: dict | None = None, precision: str = "32"
) -> list[tuple[str, float, float]] | None:
    """Whole ``disparity()`` calls of the case's full weights and their fast tier, and SGBM, in one run: rows of
    (what, WTA map s, with the pipeline s); SGBM's two times are the same call. ``fast_settings``: pipeline
    settings over the fast weights' own, timed as one more row (docs/selection.md rule 6); ``precision``: the
    towers' (``disparity()``'s argument)."""
    import yaml

    from datamodules.formats import read_gray
    from ssdm_lightning.inference import disparity
    from ssdm_lightning.pipeline import load_pipeline_config

    name, left_rel, right_rel, weights, pipeline, max_disp, _ = case
    paths = case_paths(case, root)
    if paths is None:
        return None
    left_path, right_path = paths
    fast = FAST_TIER[weights]
    runs = [(weights, weights, pipeline), (fast, fast, pipeline)]
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        if fast_settings:
            # the fast weights' own settings for the preset with these on top, as a pipeline YAML (taken as written)
            config = load_pipeline_config(pipeline, weights=fast, **fast_settings)
            path = Path(tmp) / "settings.yaml"
            path.write_text(yaml.safe_dump(dataclasses.asdict(config)))
            runs.append((f"{fast} + {json.dumps(fast_settings)}", fast, str(path)))
        for label, w, pipe in runs:
            kwargs = dict(weights=w, max_disparity=max_disp, device="cpu", precision=precision)
            _, t_wta = best(lambda: disparity(str(left_path), str(right_path), pipeline=None, **kwargs), repeat)
            _, t_pipe = best(lambda: disparity(str(left_path), str(right_path), pipeline=pipe, **kwargs), repeat)
            rows.append((label, t_wta, t_pipe))
    t_sgbm = sgbm_seconds(read_gray(left_path), read_gray(right_path), max_disp, repeat)
    rows.append(("OpenCV SGBM 3WAY + fill", t_sgbm, t_sgbm))
    full_wta, full_pipe = rows[0][1], rows[0][2]
    print(
        f"\n## {name}: whole disparity() calls side by side (pipeline {pipeline}, D {max_disp}, towers "
        f"precision {precision}, best of {repeat})"
    )
    print("| weights | WTA map s | pairs/s | x full | with the pipeline s | pairs/s | x full |")
    print("|---|---|---|---|---|---|---|")
    for w, t_wta, t_pipe in rows:
        print(
            f"| {w} | {t_wta:.2f} | {1 / t_wta:.2f} | {full_wta / t_wta:.2f} | {t_pipe:.2f} | {1 / t_pipe:.2f} | "
            f"{full_pipe / t_pipe:.2f} |"
        )
    return rows


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "--data-root",
        default=os.environ.get("SSDM_DATA_ROOT", ""),
        help="folder with kitti2015/ and oakd/ (default: $SSDM_DATA_ROOT)",
    )
    parser.add_argument("--threads", type=int, default=0, help="torch and OpenCV threads (0: their defaults)")
    parser.add_argument("--repeat", type=int, default=2, help="runs per stage; the fastest is reported")
    parser.add_argument("--precision", default="32", choices=["32", "bf16", "auto"], help="the towers' precision")
    parser.add_argument("--cases", nargs="*", default=None, help="kitti, oakd (default: both)")
    parser.add_argument("--tier", default="full", choices=["full", "fast"], help="the stages of which weights")
    parser.add_argument(
        "--tiers",
        action="store_true",
        help="instead of the stages: whole disparity() calls of each case's full weights and their fast tier, and SGBM",
    )
    parser.add_argument(
        "--fast-settings",
        type=json.loads,
        default=None,
        help="with --tiers: pipeline settings over the fast weights' own, one more row (e.g. '{\"median\": false}')",
    )
    args = parser.parse_args()
    if not args.data_root or not Path(args.data_root).is_dir():
        sys.exit("skipped: no data root; give --data-root or set SSDM_DATA_ROOT (e.g. /work/shared/data)")
    import cv2

    from ssdm_lightning.system.hardware import cpu_description, matmul_rate, retain_freed_memory

    if args.threads:
        torch.set_num_threads(args.threads)
    cv2.setNumThreads(args.threads if args.threads else -1)
    retain_freed_memory()  # as the ssdm command does: each pair's volume reuses the last one's pages
    mm32 = matmul_rate(torch.float32)
    print(f"# CPU: {cpu_description()}; torch {torch.__version__}, opencv {cv2.__version__}")
    print(
        f"# float32 matmul {mm32:.0f} GFLOP/s (2048^2)"
        + (f", bf16 matmul {matmul_rate(torch.bfloat16, n=1024, repeats=2):.0f}" if args.precision != "32" else "")
    )
    for case in CASES:
        if args.cases and not any(case[0].startswith(c) for c in args.cases):
            continue
        if args.tiers:
            side_by_side(case, Path(args.data_root), args.repeat, args.fast_settings, args.precision)
        else:
            run_case(case, Path(args.data_root), args.precision, args.repeat, mm32, args.tier)


if __name__ == "__main__":
    main()
