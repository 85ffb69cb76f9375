"""OpenCV StereoSGBM vs ssdm's MC-CNN pipeline on real pairs: bad-3 error and seconds per megapixel.

Our pipeline runs on the volume of ``--metric`` (default: zoo's census, rescaled to ``1 - hamming / n`` so that
with ``similarity="cosine01"`` its cost ``1 - 2 s`` spans [-1, 1] like MC-CNN's ``-cos`` and the fst presets'
P1 / P2 keep their scale; ``--metric pretrained:mccnn_fst_kitti`` for the trained network, ``pretrained:auto``
for each dataset's own shipped weights), with the dataset's
MC-CNN fst preset. The untrained ``mccnn_fst`` volume is
timed too (its errors mean nothing before training). SGBM: blockSize 5, P1 = 8 * 25, P2 = 32 * 25,
invalid outputs count as errors (set to 0).

``--steps`` instead times each pipeline step on the first KITTI pair (D = 228) on the ``mccnn_fst`` volume
(seeded, untrained), and the ratio pipeline / volume time measured in the same run, each the best of
``--repeat`` runs (``--backend torch`` for the torch steps; the default takes the numba kernels on CPU).

Usage::

    SSDM_DATA_ROOT=/work/shared/data python benchmarks/bench_pipeline.py [--device cuda] [--pairs N]
    SSDM_DATA_ROOT=/work/shared/data python benchmarks/bench_pipeline.py --steps --threads 1
"""

from __future__ import annotations

import argparse
import math
import os
import platform
import sys
import time
from pathlib import Path

import numpy as np
import torch

from datamodules.pairs import normalize_image
from ssdm_lightning.evaluation.metrics import bad_pixel_rate, wta_disparity
from ssdm_lightning.pipeline import PipelineConfig, PipelineWorkspace, run_pipeline

# the shipped weights for each preset's pairs (the KITTI ones are an 11x11 fst_skip: no longer matched by preset)
AUTO_WEIGHTS = {"kitti": "mccnn_fst_kitti", "middlebury": "mccnn_fst_mb"}


def load_metric(spec: str, preset: str):
    """``census`` / ``ad`` / any zoo name, ``pretrained:NAME``, ``pretrained:auto`` (the shipped weights of the
    pair's preset: ``mccnn_fst_kitti`` on KITTI, ``mccnn_fst_mb`` on Middlebury), or an ``ssdm fit`` checkpoint."""
    import zoo

    if spec == "pretrained:auto":
        return zoo.pretrained(AUTO_WEIGHTS[preset])
    if spec.startswith("pretrained:"):
        return zoo.pretrained(spec.split(":", 1)[1])
    if spec.endswith(".ckpt"):
        from ssdm_lightning.training.module import metric_from_checkpoint

        return metric_from_checkpoint(spec)
    return zoo.get_model(spec, preset=preset).eval()


def similarity_volume(metric, left: torch.Tensor, right: torch.Tensor, max_disparity: int) -> torch.Tensor:
    """The metric's volume on MC-CNN's fst scale: similarities in [0, 1], so that ``cosine01`` (cost = 1 - 2 s,
    MC-CNN's -cos for fst) keeps the presets' P1 / P2 meaningful; census's minus Hamming distance over
    ``n`` bits becomes ``1 - hamming / n``."""
    with torch.inference_mode():
        volume = metric.cost_volume(left, right, max_disparity)
    if type(metric).__name__ == "Census":
        bits = metric.receptive_field**2 - 1
        volume = 1.0 + volume / bits
    return volume


def load_pairs(root: Path) -> list[dict]:
    """The pairs with GT under ``root``, read by the datamodules (their test splits)."""
    import datamodules

    sets = (("kitti2012", "kitti2012", {"root": str(root / "kitti2012")}),
            ("kitti2015", "kitti2015", {"root": str(root / "kitti2015")}),
            ("middlebury", "middlebury", {"root": str(root / "middlebury" / "v2")}),
            ("middlebury", "motorcycle", {}))  # fmt: skip
    pairs = []
    for preset, name, kwargs in sets:
        dm = datamodules.get_datamodule(name, **kwargs)
        dm.setup("test")
        for pair in dm.pairs("test"):
            pair = pair.load()
            pairs.append(dict(name=pair.name, preset=preset, left=pair.left, right=pair.right, gt=pair.disparity,
                              mask=pair.nonocc & pair.valid, max_disparity=pair.max_disparity))  # fmt: skip
    return pairs


def sgbm(left: np.ndarray, right: np.ndarray, max_disparity: int) -> np.ndarray:
    import cv2

    ndisp = int(math.ceil((max_disparity + 1) / 16) * 16)
    matcher = cv2.StereoSGBM_create(minDisparity=0, numDisparities=ndisp, blockSize=5, P1=8 * 25, P2=32 * 25,
                                    uniquenessRatio=10, speckleWindowSize=100, speckleRange=2, disp12MaxDiff=1)  # fmt: skip
    out = matcher.compute(left.astype(np.uint8), right.astype(np.uint8)).astype(np.float32) / 16.0
    return np.where(out < 0, 0.0, out)


def timed(fn, device: torch.device):
    if device.type == "cuda":
        torch.cuda.synchronize()
    t = time.perf_counter()
    out = fn()
    if device.type == "cuda":
        torch.cuda.synchronize()
    return out, time.perf_counter() - t


def best_of(fn, device: torch.device, repeat: int):
    """``fn()``'s result and its fastest time over ``repeat`` runs (the first also warms caches, numba's
    compiled kernels and this VM's memory: its guest pages cost about 1 s per 400 MB when first touched)."""
    times = []
    for _ in range(repeat):
        out, t = timed(fn, device)
        times.append(t)
    return out, min(times), times[0]


def step_timings(pair: dict, max_disparity: int, device: torch.device, backend: str, repeat: int) -> None:
    """Seconds of each step of ``run_pipeline`` (kitti2012 preset) on ``mccnn_fst``'s volume of ``pair``, and
    the ratio whole pipeline / volume, each the best of ``repeat`` runs in this process."""
    import dataclasses

    import zoo
    from ssdm_lightning.pipeline import (
        bilateral_filter,
        cost_from_similarity,
        fill_mismatches,
        fill_occlusions,
        lr_check,
        median_filter,
        right_volume_from_left,
        sgm,
        subpixel,
    )  # fmt: skip
    from ssdm_lightning.pipeline.sgm import aggregate_similarity, use_numba

    left = torch.from_numpy(normalize_image(pair["left"]))[None, None].to(device)
    right = torch.from_numpy(normalize_image(pair["right"]))[None, None].to(device)
    torch.manual_seed(0)
    fst = zoo.get_model("mccnn_fst").to(device).eval()
    with torch.inference_mode():
        vol, t_vol, t_vol_first = best_of(lambda: fst.cost_volume(left, right, max_disparity), device, repeat)
    cfg = dataclasses.replace(PipelineConfig.preset("kitti2012"), backend=backend)
    times: dict[str, float] = {}

    def step(name, fn):
        out, times[name], _ = best_of(fn, device, repeat)
        return out

    with torch.no_grad():
        if use_numba(vol.device, backend):
            params = (cfg.pi1, cfg.pi2, cfg.q1, cfg.q2, cfg.alpha1, cfg.tau_so)
            _, disp_r = step("sgm right view (+cost, shift, argmin)",
                             lambda: aggregate_similarity(vol, right, left, params, cfg.similarity, 1, True, backend))  # fmt: skip
            agg_l, disp_l = step("sgm left view (+cost, argmin)",
                                 lambda: aggregate_similarity(vol, left, right, params, cfg.similarity, -1, False, backend))  # fmt: skip
            disp = (disp_l.float(), disp_r.float())
        else:
            sgm_args = (cfg.pi1, cfg.pi2, cfg.q1, cfg.q2, cfg.alpha1, cfg.tau_so)
            cost_l = step("cost_from_similarity (left)", lambda: cost_from_similarity(vol, cfg.similarity))
            agg_l = step("sgm (left)", lambda: sgm(cost_l, left, right, *sgm_args, sign=-1, backend=backend))
            del cost_l
            sim_r = step("right_volume_from_left", lambda: right_volume_from_left(vol))
            cost_r = step("cost_from_similarity (right)", lambda: cost_from_similarity(sim_r, cfg.similarity))
            del sim_r
            agg_r = step("sgm (right)", lambda: sgm(cost_r, right, left, *sgm_args, sign=1, backend=backend))
            del cost_r
            disp = step("argmin (both)", lambda: (agg_l.argmin(1).float(), agg_r.argmin(1).float()))
            del agg_r
        labels = step("lr_check", lambda: lr_check(disp[0], disp[1], max_disparity + 1, cfg.lr_threshold))
        d = step("fill_occlusions", lambda: fill_occlusions(disp[0], labels))
        d = step("fill_mismatches", lambda: fill_mismatches(d, labels, backend=backend))
        d = step("subpixel", lambda: subpixel(d, agg_l))
        agg_l = None  # freed (a del would leave the timed closures above unbound)
        d = step("median", lambda: median_filter(d, cfg.median_size, backend=backend))
        step("bilateral", lambda: bilateral_filter(d, cfg.blur_sigma, cfg.blur_t, backend=backend))
        workspace = PipelineWorkspace()  # as ssdm test / predict keep over their images
        _, t_all, t_all_first = best_of(lambda: run_pipeline(vol, None, left, right, cfg, workspace), device, repeat)
    h, w = pair["left"].shape
    print(f"# {pair['name']} {h}x{w}, D={max_disparity}; {torch.get_num_threads()} threads; backend {backend}; "
          f"best of {repeat} runs, seconds")  # fmt: skip
    for name, t in times.items():
        print(f"{name:38s} {t:8.2f}")
    print(f"{'sum of steps':38s} {sum(times.values()):8.2f}")
    print(f"{'run_pipeline (whole)':38s} {t_all:8.2f}   (first run {t_all_first:.2f})")
    print(f"{'mccnn_fst cost_volume':38s} {t_vol:8.2f}   (first run {t_vol_first:.2f})")
    print(f"{'pipeline / volume':38s} {t_all / t_vol:8.2f}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--root", default=os.environ.get("SSDM_DATA_ROOT", ""))
    parser.add_argument("--device", default="cpu")
    parser.add_argument("--pairs", type=int, default=0, help="first N pairs only (0: all)")
    parser.add_argument("--threads", type=int, default=0,
                        help="torch CPU threads (0: torch's default; 1 is much faster on a shared, busy CPU)")  # fmt: skip
    parser.add_argument("--steps", action="store_true", help="per-step timings on the first KITTI pair, D = 228")
    parser.add_argument(
        "--backend",
        default="auto",
        choices=["auto", "torch", "numba"],
        help="pipeline kernels: numba (compiled, CPU), torch, or auto (numba on CPU when installed)",
    )
    parser.add_argument("--repeat", type=int, default=3, help="runs per timing; the fastest is reported")
    parser.add_argument(
        "--metric",
        default="census",
        help="census, ad or any zoo name, pretrained:mccnn_fst_kitti, pretrained:auto (each preset's "
        "shipped weights), or an ssdm checkpoint (.ckpt)",
    )
    args = parser.parse_args()
    if args.threads:
        torch.set_num_threads(args.threads)
        cv2_threads = args.threads
    else:
        cv2_threads = -1
    if not args.root or not Path(args.root).is_dir():
        sys.exit("set SSDM_DATA_ROOT (or --root) to the folder of real pairs, e.g. /work/shared/data")
    device = torch.device(args.device)
    import cv2

    import zoo

    cv2.setNumThreads(cv2_threads)

    fst = zoo.get_model("mccnn_fst").to(device).eval()
    pairs = load_pairs(Path(args.root))
    if args.steps:
        step_timings(pairs[0], 228, device, args.backend, args.repeat)
        return
    pairs = pairs[: args.pairs] if args.pairs else pairs
    dev_name = torch.cuda.get_device_name(device) if device.type == "cuda" else platform.processor() or "cpu"
    print(f"# machine: {platform.node()} {dev_name}, {torch.get_num_threads()} threads; torch {torch.__version__}, "
          f"opencv {cv2.__version__}, python {platform.python_version()}")  # fmt: skip
    print(
        "# bad-3 (%) over GT pixels (non-occluded: Middlebury v2 by its mask, Motorcycle by its GT); s/MP = seconds per megapixel"
    )
    print(f"# metric: {args.metric}; pipeline backend: {args.backend}; times: best of {args.repeat} runs")
    head = (f"{'pair':34s} {'HxW':>9s} {'D':>4s} | {'SGBM bad3':>9s} {'s/MP':>6s} | {'WTA bad3':>10s} "
            f"{'pipe bad3':>9s} {'vol s/MP':>8s} {'pipe s/MP':>9s} {'pipe/vol':>8s} | {'fst vol s/MP':>12s}")  # fmt: skip
    print(head)
    print("-" * len(head))
    workspace = PipelineWorkspace()  # as ssdm test / predict keep over their images
    for p in pairs:
        h, w = p["left"].shape
        mp = h * w / 1e6
        gt = torch.from_numpy(p["gt"])[None]
        mask = torch.from_numpy(p["mask"])[None]
        sg, t_sg, _ = best_of(lambda: sgbm(p["left"], p["right"], p["max_disparity"]), torch.device("cpu"), args.repeat)
        sg_err = float(bad_pixel_rate(torch.from_numpy(sg)[None], gt, mask))
        left = torch.from_numpy(normalize_image(p["left"]))[None, None].to(device)
        right = torch.from_numpy(normalize_image(p["right"]))[None, None].to(device)
        metric = load_metric(args.metric, "kitti" if p["preset"].startswith("kitti") else "middlebury").to(device)
        vol, t_vol, _ = best_of(lambda: similarity_volume(metric, left, right, p["max_disparity"]), device, args.repeat)
        wta_err = float(bad_pixel_rate(wta_disparity(vol).cpu(), gt, mask))
        cfg = PipelineConfig.preset(p["preset"], backend=args.backend)
        disp, t_pipe, _ = best_of(lambda: run_pipeline(vol, None, left, right, cfg, workspace), device, args.repeat)
        pipe_err = float(bad_pixel_rate(disp.cpu(), gt, mask))
        vol = None  # freed (a del would leave the timed closures above unbound)
        with torch.no_grad():
            _, t_fst, _ = best_of(lambda: fst.cost_volume(left, right, p["max_disparity"]), device, args.repeat)
        print(f"{p['name']:34s} {h:4d}x{w:<4d} {p['max_disparity']:4d} | {100 * sg_err:9.2f} {t_sg / mp:6.2f} | "
              f"{100 * wta_err:10.2f} {100 * pipe_err:9.2f} {t_vol / mp:8.2f} {t_pipe / mp:9.2f} "
              f"{t_pipe / t_vol:8.1f} | {t_fst / mp:12.2f}", flush=True)  # fmt: skip


if __name__ == "__main__":
    main()
