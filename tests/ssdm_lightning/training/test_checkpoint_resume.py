"""Training that survives: SIGKILL mid-epoch and resume gives the weights of an uninterrupted run."""

from __future__ import annotations

import signal
import subprocess
import time
from pathlib import Path

import pytest
import torch

STEPS = 24


@pytest.fixture
def fit_args(quick_args) -> list[str]:
    return [
        "--model",
        "mccnn_fst",
        "--strategy",
        "contrastive_dp",
        *quick_args(batches_per_epoch=4, lines_per_batch=4),  # the kill at step 5 lands mid-epoch 2
        "--trainer.max_steps",
        str(STEPS),
        "--trainer.num_sanity_val_steps",
        "0",
        "--trainer.limit_val_batches",
        "0",
        "--model.lr",
        "0.01",
        "--checkpoint.every_n_train_steps",
        "1",
        "--checkpoint.save_top_k",
        "-1",
    ]


@pytest.fixture
def start_fit(start_checkout_command, fit_args):
    """``start_fit(cwd, *args)``: ``fit`` with the arguments above and ``args`` started in ``cwd``, its stdout
    and stderr together as text."""
    return lambda cwd, *args: start_checkout_command(
        cwd, "fit", *fit_args, *args, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True
    )


def _weights(ckpt: Path) -> dict[str, torch.Tensor]:
    state = torch.load(ckpt, map_location="cpu", weights_only=False)
    return {k: v for k, v in state["state_dict"].items() if k.startswith("metric.")}


def _last(root: Path) -> Path:
    return max(root.glob("runs/ssdm/version_*/checkpoints/last.ckpt"), key=lambda p: p.stat().st_mtime)


@pytest.mark.integration
def test_kill_and_resume_matches_uninterrupted_run(tmp_path, start_fit):
    straight, killed = tmp_path / "straight", tmp_path / "killed"
    straight.mkdir()
    killed.mkdir()
    proc = start_fit(straight)
    out, _ = proc.communicate(timeout=300)
    assert proc.returncode == 0, out
    reference = _weights(_last(straight))

    proc = start_fit(killed)
    ckpt_dir = killed / "runs" / "ssdm" / "version_0" / "checkpoints"
    deadline = time.time() + 240
    # kill once step 5 (mid-epoch 2) has been checkpointed
    while not (ckpt_dir / "step000005.ckpt").exists() and proc.poll() is None and time.time() < deadline:
        time.sleep(0.05)
    assert proc.poll() is None, "training ended before it could be killed"
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    # no checkpoint left half-written: every file there loads
    for ckpt in ckpt_dir.glob("*.ckpt"):
        torch.load(ckpt, map_location="cpu", weights_only=False)
    resumed_from = torch.load(ckpt_dir / "last.ckpt", map_location="cpu", weights_only=False)["global_step"]
    assert 0 < resumed_from < STEPS

    proc = start_fit(killed, "--ckpt_path", "last")
    out, _ = proc.communicate(timeout=300)
    assert proc.returncode == 0, out
    assert "--ckpt_path last: " in out
    final = torch.load(_last(killed), map_location="cpu", weights_only=False)
    assert final["global_step"] == STEPS
    # same seed, same batches, same optimizer state: equal to float32 round-off (CPU kernels are deterministic)
    for name, value in _weights(_last(killed)).items():
        torch.testing.assert_close(value, reference[name], rtol=0, atol=1e-6)


@pytest.mark.integration
@pytest.mark.parametrize("stop_at", [4, 6])
def test_resume_from_an_epoch_end_and_mid_epoch_matches_uninterrupted_run(
    tmp_path, run_checkout_command, fit_args, stop_at
):
    """A checkpoint of an epoch's last batch (step 4 of 4-batch epochs) resumes at the next epoch's first
    batch; it once replayed the finished epoch's batches (the kill test above hit it when its kill landed
    before last.ckpt reached step 5)."""
    straight, stopped = tmp_path / "straight", tmp_path / "stopped"
    straight.mkdir()
    stopped.mkdir()
    short = [*fit_args, "--trainer.max_steps", "12"]
    for cwd, extra in (
        (straight, []),
        (stopped, ["--trainer.max_steps", str(stop_at)]),
        (stopped, ["--ckpt_path", "last"]),
    ):
        proc = run_checkout_command(cwd, "fit", *short, *extra, timeout=300)
        assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-2000:]
    reference = _weights(_last(straight))
    for name, value in _weights(_last(stopped)).items():
        torch.testing.assert_close(value, reference[name], rtol=0, atol=1e-6)
