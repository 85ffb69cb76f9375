"""The installed ``ssdm`` console script, run as a user's shell runs it: exit statuses and stderr.

0 on success with nothing beyond the run's own lines, 1 for a user error, 2 for a bad argument, 130 after
Ctrl-C and 143 after SIGTERM, each interrupted fit leaving a ``last.ckpt`` that loads.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from ssdm_lightning.training.checkpoint import TEMP_SUFFIX, load_checkpoint


@pytest.fixture
def quick(quick_args) -> list[str]:
    return quick_args(batches_per_epoch=2)


def _run(ssdm: str, args: list[str], cwd: Path, timeout: float = 300) -> subprocess.CompletedProcess:
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    env.pop("SSDM_DEBUG", None)
    return subprocess.run([ssdm, *args], cwd=cwd, capture_output=True, text=True, timeout=timeout, env=env)


@pytest.mark.integration
def test_success_exits_0_and_prints_no_object(ssdm, tmp_path, quick):
    done = _run(ssdm, ["test", "--model", "ad", *quick, "--trainer.logger", "false"], tmp_path)
    assert done.returncode == 0, done.stderr[-2000:]
    assert "SSDMCLI object" not in done.stderr + done.stdout
    assert "Traceback" not in done.stderr
    # Lightning's litlogger advert and its own _pytree deprecation under newer torch are not the user's to act on
    assert "Tip" not in done.stderr and "LeafSpec" not in done.stderr, done.stderr[-2000:]


@pytest.mark.integration
@pytest.mark.parametrize(
    "args, code, needle",  # ... in args: the quick arguments
    [
        (["fit", ..., "--model.strategy", "mill"], 1, "unknown strategy 'mill'; valid: contrastive"),
        (["fit", ..., "--model.lr", "-1"], 1, "model.lr must be a finite number > 0, got -1"),
        (["fit", "--strategy", "mill"], 2, "unknown strategy 'mill'"),
        (["fit", ..., "--output_format", "png"], 2, "unknown --output_format 'png'"),
    ],
)
def test_errors_exit_1_or_2_with_one_line(ssdm, tmp_path, quick, args, code, needle):
    done = _run(ssdm, [part for arg in args for part in (quick if arg is ... else [arg])], tmp_path)
    assert done.returncode == code, done.stderr[-2000:]
    # Lightning's own info lines ("Seed set to 0") may come first; the error is the one line of ssdm's, last
    lines = done.stderr.strip().splitlines()
    assert lines[-1].startswith("ssdm: error: ") and needle in lines[-1], done.stderr[-2000:]
    assert sum(line.startswith("ssdm:") for line in lines) == 1 and "Traceback" not in done.stderr
    assert not (tmp_path / "runs").exists()  # refused before a run folder was made


@pytest.mark.integration
@pytest.mark.parametrize(
    "args, needle",
    [
        (["--trainer.accelerator", "gpu"], "--trainer: No supported gpu backend found! (no CUDA GPU is visible here"),
        (["--trainer.devices", "0"], "--trainer: `Trainer(devices='0')` value is not a valid input"),
        (["--trainer.max_steps", "-5"], "--trainer: `max_steps` must be a non-negative integer or -1"),
        (
            ["--trainer.val_check_interval", "50"],
            "--trainer.val_check_interval: `val_check_interval` (50) must be less",
        ),
    ],
    ids=["gpu-without-gpu", "devices-0", "max-steps-negative", "val-check-beyond-an-epoch"],
)
def test_a_trainer_setting_lightning_refuses_is_one_line(ssdm, tmp_path, quick, args, needle):
    """Each was a Lightning traceback (MisconfigurationException, or ValueError at the fit's start)."""
    if "gpu" in args and __import__("torch").cuda.is_available():
        pytest.skip("this machine has a GPU")
    done = _run(ssdm, ["fit", *quick, "--trainer.max_steps", "3", "--trainer.logger", "false", *args], tmp_path)
    lines = done.stderr.strip().splitlines()
    assert done.returncode == 1 and lines[-1].startswith("ssdm: error: ") and needle in lines[-1], done.stderr[-2000:]
    assert "Traceback" not in done.stderr


@pytest.mark.integration
def test_a_pair_too_large_for_memory_exits_1_with_one_line_and_bands_then_fit(ssdm, tmp_path, monkeypatch, quick):
    monkeypatch.setenv("SSDM_MEMORY_LIMIT", "2M")  # the volumes' share of memory, as on a small machine
    args = ["predict", "--model", "ad", *quick, "--data.height", "400", "--trainer.logger", "false",
            "--output_dir", "out"]  # fmt: skip
    done = _run(ssdm, args, tmp_path)
    assert done.returncode == 1, done.stderr[-2000:]
    line = done.stderr.strip().splitlines()[-1]
    assert line.startswith("ssdm: error: pair synthetic/000: a 400x96 image") and "Traceback" not in done.stderr
    rows = line.partition("band_rows ")[2].split()[0]
    done = _run(ssdm, [*args, "--band_rows", rows], tmp_path)
    assert done.returncode == 0, done.stderr[-2000:]
    assert (tmp_path / "out" / "synthetic" / "000.pfm").is_file()


@pytest.mark.integration
def test_jsonargparse_bad_argument_exits_2(ssdm, tmp_path, quick):
    done = _run(ssdm, ["fit", *quick, "--model.no_such_key", "1"], tmp_path)
    assert done.returncode == 2 and "no_such_key" in done.stderr and "Traceback" not in done.stderr


def _checkpoints(root: Path) -> list[Path]:
    return sorted(root.glob("runs/ssdm/version_*/checkpoints/*"))


@pytest.mark.integration
@pytest.mark.parametrize("signum, code", [(signal.SIGINT, 130), (signal.SIGTERM, 143)], ids=["ctrl-c", "sigterm"])
def test_signal_saves_last_checkpoint_and_exits_128_plus_signal(ssdm, tmp_path, until_stopped_args, signum, code):
    """The step in progress finishes, last.ckpt is written at it (atomically, no temp file left), and the
    status says which signal ended the run."""
    args = [*until_stopped_args(every_n_train_steps=2), "--similarity_logger.every_n_steps", "100000"]
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    process = subprocess.Popen(
        [ssdm, *args], cwd=tmp_path, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env
    )
    try:
        # training runs once a periodic checkpoint is there (step 2 or later: each replaces the one before,
        # so waiting for step000002.ckpt itself could miss its tenth of a second and wait out the deadline)
        deadline = time.monotonic() + 240
        while not list(tmp_path.glob("runs/ssdm/version_*/checkpoints/step*.ckpt")) and time.monotonic() < deadline:
            if process.poll() is not None:
                break
            time.sleep(0.2)
        time.sleep(0.5)
        process.send_signal(signum)
        out, err = process.communicate(timeout=120)
    finally:
        if process.poll() is None:
            process.kill()
    assert process.returncode == code, err[-3000:]
    assert "Traceback" not in err
    last = tmp_path / "runs" / "ssdm" / "version_0" / "checkpoints" / "last.ckpt"
    state = load_checkpoint(last)
    assert state["global_step"] >= 1
    assert f"at step {state['global_step']}; checkpoint saved: " in err and "version_0/checkpoints/last.ckpt" in err
    assert not [p for p in _checkpoints(tmp_path) if p.name.endswith(TEMP_SUFFIX)]


def test_sigterm_after_the_step_check_is_reported_with_step_and_checkpoint(tmp_path, monkeypatch, capsys, quick):
    """A SIGTERM landing after the checkpoint callback's check of a step (in the logger flush, say) is stopped
    by Lightning's own SIGTERMException one hook later: the command still says the step and the path (CI once
    met this window and printed only "interrupted")."""
    from ssdm_lightning import cli
    from ssdm_lightning.training import interrupts
    from ssdm_lightning.training.checkpoint import SSDMCheckpoint

    original = SSDMCheckpoint.on_train_batch_end

    def then_signal(self, trainer, *args):
        original(self, trainer, *args)  # the check of this step has passed: the signal comes after it
        if trainer.global_step == 3:
            os.kill(os.getpid(), signal.SIGTERM)

    monkeypatch.setattr(SSDMCheckpoint, "on_train_batch_end", then_signal)
    monkeypatch.chdir(tmp_path)
    monkeypatch.setattr(
        sys,
        "argv",
        [
            "ssdm",
            "fit",
            *quick,
            "--trainer.max_steps",
            "100",
            "--data.batches_per_epoch",
            "100",
            "--trainer.limit_val_batches",
            "0",
        ],
    )
    handlers = {signum: signal.getsignal(signum) for signum in interrupts.EXIT_STATUS}
    try:
        code = cli.console_main()
    finally:
        for signum, handler in handlers.items():
            signal.signal(signum, handler)
        interrupts.reset()
    err = capsys.readouterr().err
    assert code == 143, err[-2000:]
    assert "ssdm: interrupted by SIGTERM at step 3; checkpoint saved: " in err and "last.ckpt" in err, err[-2000:]
    assert load_checkpoint(tmp_path / "runs" / "ssdm" / "version_0" / "checkpoints" / "last.ckpt")["global_step"] == 3


@pytest.mark.integration
@pytest.mark.parametrize("flag", ["--version", "-V"])
def test_version_flag_prints_the_installed_version_and_exits_0(ssdm, tmp_path, flag):
    from importlib import metadata

    done = _run(ssdm, [flag], tmp_path)
    assert done.returncode == 0, done.stderr[-2000:]
    assert done.stdout.startswith(f"ssdm {metadata.version('ssdm')} (torch "), done.stdout
    assert done.stderr == ""
