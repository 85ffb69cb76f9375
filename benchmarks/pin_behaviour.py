"""Record what ssdm computes, to show that a refactoring left it unchanged (issue 39).

    python benchmarks/pin_behaviour.py record OUT.npz [--data-root DIR] [--demo]
    python benchmarks/pin_behaviour.py compare BEFORE.npz AFTER.npz

``record`` stores, with fixed seeds and on two threads:

* the disparity map and mask of ``ssdm_lightning.disparity`` for every shipped weight, without a pipeline and
  with every pipeline preset, on three real pairs (Middlebury 2001 tsukuba, KITTI 2015 000000 and an OAK-D
  corridor pair (the KITTI pair's first 640 columns), read from ``--data-root`` or ``SSDM_DATA_ROOT``; left out, and said, where absent);
* the losses of 5 training steps of every strategy with MC-CNN fst on the synthetic datamodule;
* with ``--demo``, the numbers the demo (``ssdm fit --config demo``) ends with, trained on one thread: on two, its
  training is not bit-reproducible from run to run (40 steps' weights differ in the fourth digit, before issue 39's
  move as after it), on one it is.

``compare`` says, key by key, whether the two recordings are identical (bit for bit), and exits 1 where one is
not. Run both recordings on the same machine: float32 results are not bit-identical across CPUs.
It imports only public paths (``ssdm_lightning.disparity``, ``zoo``, ``datamodules``, ``ssdm_lightning.strategies``
and the module path of ``SSDMModule`` that checkpoints hold), so it runs on the code before and after a move.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np
import torch

# name: (left, right, max disparity, columns kept: the KITTI pair's first 640, so that a recording takes minutes)
PAIRS = {
    "tsukuba": ("middlebury/v2/tsukuba/imL.png", "middlebury/v2/tsukuba/imR.png", 16, None),
    "kitti2015_000000": (
        "kitti2015/training/image_2/000000_10.png",
        "kitti2015/training/image_3/000000_10.png",
        228,
        640,
    ),
    "oakd_corridor": ("oakd/corridor_left.png", "oakd/corridor_right.png", 96, None),
}
PRESETS = [None, "kitti2012", "kitti2015", "middlebury", "middlebury_asw", "middlebury_shift_asw"]


def record_maps(root: Path, out: dict[str, np.ndarray]) -> None:
    import cv2

    import zoo
    from ssdm_lightning import disparity

    for pair, (left, right, max_disp, columns) in PAIRS.items():
        if not (root / left).exists():
            print(f"{pair}: {root / left} is absent, left out")
            continue
        images = [cv2.imread(str(root / name), cv2.IMREAD_GRAYSCALE)[:, :columns] for name in (left, right)]
        for weights in sorted(zoo.PRETRAINED):
            for preset in PRESETS:
                disp, mask = disparity(*images, weights, preset, max_disp, return_mask=True, device="cpu")
                key = f"map/{pair}/{weights}/{preset}"
                out[key] = np.asarray(disp, np.float32)
                out[key + "/mask"] = np.asarray(mask, bool)
                print(key, f"mean {float(np.nanmean(out[key])):.4f}", flush=True)


def record_losses(out: dict[str, np.ndarray]) -> None:
    import lightning as L

    import datamodules
    from ssdm_lightning.module import SSDMModule  # the path checkpoints hold

    class Losses(L.Callback):
        def __init__(self) -> None:
            self.values: list[float] = []

        def on_train_batch_end(self, trainer, pl_module, outputs, batch, batch_idx) -> None:
            self.values.append(float(outputs["loss"]))

    for strategy in ("mil", "contrastive", "mil_contrastive", "contrastive_dp", "supervised"):
        L.seed_everything(0, verbose=False)
        data = datamodules.get_datamodule("synthetic", lines_per_batch=8, batches_per_epoch=5, seed=0)
        model = SSDMModule(net="mccnn_fst", strategy=strategy, lr=1e-3)
        losses = Losses()
        trainer = L.Trainer(
            max_steps=5, logger=False, enable_checkpointing=False, enable_progress_bar=False,
            enable_model_summary=False, accelerator="cpu", limit_val_batches=0, callbacks=[losses],
        )  # fmt: skip
        trainer.fit(model, datamodule=data)
        out[f"losses/{strategy}"] = np.asarray(losses.values, np.float64)
        print(f"losses/{strategy}", [round(v, 6) for v in losses.values], flush=True)


def record_demo(out: dict[str, np.ndarray]) -> None:
    with tempfile.TemporaryDirectory() as folder:
        # the command's entry point as a script calls it, from the code on sys.path (the console script of an
        # environment may point at another checkout)
        command = "import sys; from ssdm_lightning.cli import console_main; sys.exit(console_main())"
        done = subprocess.run(
            [sys.executable, "-c", command, "fit", "--config", "demo", "--trainer.default_root_dir", folder],
            capture_output=True, text=True, cwd=folder, env={**os.environ, "OMP_NUM_THREADS": "1"},
        )  # fmt: skip
        if done.returncode != 0:
            raise SystemExit(f"the demo failed ({done.returncode}):\n{done.stderr[-3000:]}")
        table = [line for line in done.stdout.splitlines() if re.match(r"\[ssdm\] .*\d+\.\d\d", line)]
        numbers = [float(x) for line in table for x in re.findall(r"\s(\d+\.\d\d)(?=\s|$)", line)]
        out["demo/table"] = np.asarray(numbers, np.float64)
        print("\n".join(table))


def compare(before: Path, after: Path) -> int:
    a, b = np.load(before), np.load(after)
    keys = sorted(set(a.files) | set(b.files))
    bad = 0
    for key in keys:
        if key not in a.files or key not in b.files:
            print(f"{key}: only in {'after' if key in b.files else 'before'}")
            bad += 1
            continue
        x, y = a[key], b[key]
        same = x.shape == y.shape and np.array_equal(x, y, equal_nan=x.dtype.kind == "f")
        if not same:
            bad += 1
            detail = "shapes differ" if x.shape != y.shape else f"{np.mean(x != y) * 100:.4f}% of values differ"
            print(f"{key}: DIFFERS ({detail})")
    print(f"{len(keys) - bad} of {len(keys)} recordings identical")
    return 1 if bad else 0


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    sub = parser.add_subparsers(dest="command", required=True)
    rec = sub.add_parser("record")
    rec.add_argument("out", type=Path)
    rec.add_argument("--data-root", type=Path, default=Path(os.environ.get("SSDM_DATA_ROOT", "../shared/data")))
    rec.add_argument("--demo", action="store_true")
    rec.add_argument("--skip-maps", action="store_true")
    cmp = sub.add_parser("compare")
    cmp.add_argument("before", type=Path)
    cmp.add_argument("after", type=Path)
    args = parser.parse_args(argv)
    if args.command == "compare":
        return compare(args.before, args.after)
    torch.set_num_threads(2)  # the same in both recordings: a reduction's order follows the threads
    out: dict[str, np.ndarray] = {}
    parts = [lambda: record_losses(out)]
    if not args.skip_maps:
        parts.insert(0, lambda: record_maps(args.data_root, out))
    if args.demo:
        parts.append(lambda: record_demo(out))
    for part in parts:
        part()
        np.savez_compressed(args.out, **out)  # after each part: a failure later keeps what was recorded
    print(json.dumps({"written": str(args.out), "keys": len(out)}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
