"""Fixtures for every test folder: the fake datasets of tests/data/make_fake_datasets.py, made once per session,
scripts (benchmarks, generators) loaded as modules, and the command lines of short runs (their arguments, the
installed ``ssdm`` command, ``python -m`` on this checkout)."""

from __future__ import annotations

import importlib.util
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

_TESTS = Path(__file__).resolve().parent
REPO = _TESTS.parent


def _load_script(path: Path):
    """A script outside the packages (no ``__init__`` beside it) as a module named after its file."""
    spec = importlib.util.spec_from_file_location(path.stem, path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@pytest.fixture(scope="session")
def load_script():
    return _load_script


@pytest.fixture(scope="session")
def fake_module():
    return _load_script(_TESTS / "data" / "make_fake_datasets.py")


@pytest.fixture(scope="session")
def fake_root(tmp_path_factory, fake_module) -> Path:
    """A read-only-by-convention tree shared by the tests that only read it."""
    return fake_module.make_all(tmp_path_factory.mktemp("fake_data"))


@pytest.fixture
def fresh_root(tmp_path, fake_module) -> Path:
    """A private copy for the tests that break files."""
    return fake_module.make_all(tmp_path / "data")


@pytest.fixture(scope="session")
def cpu_trainer():
    """``cpu_trainer(**settings)``: a Lightning ``Trainer`` on the CPU with ``settings``, writing and printing
    nothing of its own (no logger, checkpoints, progress bar or model summary) and no sanity validation."""
    import lightning as L

    def trainer(**settings) -> L.Trainer:
        return L.Trainer(
            accelerator="cpu",
            logger=False,
            enable_checkpointing=False,
            enable_progress_bar=False,
            enable_model_summary=False,
            num_sanity_val_steps=0,
            **settings,
        )

    return trainer


def _quick_args(batches_per_epoch: int = 4, lines_per_batch: int = 2) -> list[str]:
    """The arguments of a short, quiet run on the CPU: the synthetic lines, ``lines_per_batch`` a batch,
    ``batches_per_epoch`` batches an epoch, no progress bar, no model summary."""
    return [
        "--data",
        "synthetic",
        "--data.lines_per_batch",
        str(lines_per_batch),
        "--data.batches_per_epoch",
        str(batches_per_epoch),
        "--trainer.accelerator",
        "cpu",
        "--trainer.enable_progress_bar",
        "false",
        "--trainer.enable_model_summary",
        "false",
    ]


@pytest.fixture(scope="session")
def quick_args():
    """``quick_args(batches_per_epoch=4, lines_per_batch=2)``: the arguments of a short, quiet run on the CPU
    (synthetic lines)."""
    return _quick_args


@pytest.fixture(scope="session")
def until_stopped_args():
    """``until_stopped_args(every_n_train_steps)``: ``fit`` with the quick arguments, training until a signal
    stops it (no validation), a checkpoint every ``every_n_train_steps`` steps."""
    return lambda every_n_train_steps: [
        "fit",
        *_quick_args(batches_per_epoch=100_000),
        "--trainer.max_steps",
        "100000",
        "--trainer.limit_val_batches",
        "0",
        "--checkpoint.every_n_train_steps",
        str(every_n_train_steps),
    ]


@pytest.fixture(scope="session")
def ssdm() -> str:
    """The console script of the environment running the tests (the entry point itself, not ``python -m``)."""
    found = shutil.which("ssdm", path=str(Path(sys.executable).parent))
    if found is None:
        pytest.skip("the ssdm console script is not installed in this environment (pip install -e .)")
    return found


def _checkout_command(*args: str) -> dict:
    """``python -m ssdm_lightning.cli.command ARGS`` with this checkout first on the path (subprocess's keywords)."""
    return {
        "args": [sys.executable, "-m", "ssdm_lightning.cli.command", *args],
        "env": dict(os.environ, PYTHONPATH=str(REPO)),
    }


@pytest.fixture(scope="session")
def start_checkout_command():
    """``start_checkout_command(cwd, *args, **popen)``: ``python -m ssdm_lightning.cli.command ARGS`` started in
    ``cwd`` with this checkout first on the path (a ``subprocess.Popen``)."""
    return lambda cwd, *args, **popen: subprocess.Popen(**_checkout_command(*args), cwd=cwd, **popen)


@pytest.fixture(scope="session")
def run_checkout_command():
    """``run_checkout_command(cwd, *args, timeout=...)``: the same run to its end, its output captured as text
    (``subprocess.run``'s result)."""
    return lambda cwd, *args, timeout: subprocess.run(
        **_checkout_command(*args), cwd=cwd, capture_output=True, text=True, timeout=timeout
    )
