"""Fault injection: kill `ssdm fit` with SIGKILL at several random steps in a row, resume each time with
``--ckpt_path last``, and compare the final weights with an uninterrupted run of the same seed.

    PYTHONPATH=. python benchmarks/fault_resume.py --kills 3 --steps 24

Prints: kills survived, steps lost beyond the checkpoint interval (should be 0), final-weight difference.
Runs on the synthetic datamodule, so it needs no data.
"""

from __future__ import annotations

import argparse
import os
import platform
import random
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import torch

REPO = Path(__file__).resolve().parents[1]


def fit_args(steps: int, interval: int) -> list[str]:
    return [
        "fit",
        "--model",
        "mccnn_fst",
        "--strategy",
        "contrastive_dp",
        "--data",
        "synthetic",
        "--data.lines_per_batch",
        "4",
        "--data.batches_per_epoch",
        "5",
        "--trainer.max_steps",
        str(steps),
        "--trainer.accelerator",
        "cpu",
        "--trainer.enable_progress_bar",
        "false",
        "--trainer.limit_val_batches",
        "0",
        "--trainer.num_sanity_val_steps",
        "0",
        "--model.lr",
        "0.01",
        "--checkpoint.every_n_train_steps",
        str(interval),
        "--checkpoint.save_top_k",
        "-1",
    ]


def launch(cwd: Path, args: list[str]) -> subprocess.Popen:
    env = dict(os.environ, PYTHONPATH=str(REPO))
    return subprocess.Popen(
        [sys.executable, "-m", "ssdm_lightning.cli.command", *args],
        cwd=cwd,
        env=env,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.STDOUT,
    )


def newest_step(cwd: Path) -> int:
    steps = [int(p.stem[4:]) for p in cwd.glob("runs/ssdm/version_*/checkpoints/step*.ckpt")]
    return max(steps, default=0)


def last_weights(cwd: Path) -> tuple[int, dict[str, torch.Tensor]]:
    last = max(cwd.glob("runs/ssdm/version_*/checkpoints/last.ckpt"), key=lambda p: p.stat().st_mtime)
    state = torch.load(last, map_location="cpu", weights_only=True)
    return state["global_step"], {k: v for k, v in state["state_dict"].items() if k.startswith("metric.")}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--kills", type=int, default=3)
    parser.add_argument("--steps", type=int, default=24)
    parser.add_argument("--interval", type=int, default=2, help="checkpoint every N steps")
    parser.add_argument("--seed", type=int, default=0)
    opts = parser.parse_args()
    rng = random.Random(opts.seed)
    with tempfile.TemporaryDirectory() as tmp:
        straight, faulty = Path(tmp, "straight"), Path(tmp, "faulty")
        straight.mkdir()
        faulty.mkdir()
        t0 = time.time()
        launch(straight, fit_args(opts.steps, opts.interval)).wait()
        straight_seconds = time.time() - t0
        _, reference = last_weights(straight)

        targets = sorted(rng.sample(range(2, opts.steps - 1), opts.kills))
        survived, lost = 0, []
        resume: list[str] = []
        t0 = time.time()
        for target in targets:
            proc = launch(faulty, fit_args(opts.steps, opts.interval) + resume)
            while newest_step(faulty) < target and proc.poll() is None:
                time.sleep(0.02)
            if proc.poll() is not None:
                break
            proc.send_signal(signal.SIGKILL)
            proc.wait()
            reached = newest_step(faulty)
            saved, _ = last_weights(faulty)
            # steps done before the kill but not in last.ckpt, beyond one checkpoint interval
            lost.append(max(0, reached - saved - opts.interval))
            survived += 1
            resume = ["--ckpt_path", "last"]
        proc = launch(faulty, fit_args(opts.steps, opts.interval) + resume)
        proc.wait()
        faulty_seconds = time.time() - t0
        final_step, weights = last_weights(faulty)
        diff = max((weights[k] - reference[k]).abs().max().item() for k in reference)

    print(
        f"machine: {platform.machine()} {os.cpu_count()} cores, python {platform.python_version()}, "
        f"torch {torch.__version__}"
    )
    print(
        "| kills at steps | kills survived | steps lost beyond interval | final step | max |w - w_ref| "
        "| time faulty / straight |"
    )
    print(
        f"| {targets} | {survived} / {opts.kills} | {sum(lost)} | {final_step} / {opts.steps} | {diff:.3g} "
        f"| {faulty_seconds / straight_seconds:.2f} |"
    )


if __name__ == "__main__":
    main()
