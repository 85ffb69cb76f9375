"""Logs for machines (one line per N steps when not on a terminal) and shipped configs found by name, from
a checkout and from a wheel installed into a fresh venv."""

from __future__ import annotations

import io
import os
import subprocess
import sys
import zipfile
from pathlib import Path
from types import SimpleNamespace

import pytest
import torch

from ssdm_lightning.cli.command import build_cli, main
from ssdm_lightning.cli.config_files import resolve_config, resolve_config_args, shipped_configs
from ssdm_lightning.training.progress import LineProgress, format_duration, is_terminal

REPO = Path(__file__).resolve().parents[3]


def test_line_progress_prints_one_line_per_n_steps():
    stream = io.StringIO()
    callback = LineProgress(every_n_steps=2, stream=stream)
    trainer = SimpleNamespace(progress_bar_callback=None, global_step=0, max_steps=5, callback_metrics={})
    callback.on_train_start(trainer, None)
    batch = {"rows": torch.arange(32)}
    for step in range(1, 6):
        trainer.global_step = step
        trainer.callback_metrics = {"train/loss": torch.tensor(0.5 / step)}
        callback.on_train_batch_end(trainer, None, None, batch, step - 1)
    lines = stream.getvalue().splitlines()
    assert [line.split()[2] for line in lines] == ["2/5", "4/5", "5/5"]  # every 2 steps, and the last
    assert "\r" not in stream.getvalue()
    assert lines[0].startswith("[ssdm] step 2/5  loss 0.2500  lines/s ") and " ETA 0:00:0" in lines[0]
    trainer.progress_bar_callback = object()  # with a bar, no lines
    callback.on_train_batch_end(trainer, None, None, batch, 5)
    assert len(stream.getvalue().splitlines()) == 3


def test_line_progress_eta_follows_max_time_when_it_ends_the_run_first():
    # --trainer.max_time 00:00:45:00 with the configs' max_steps 1000000 printed "ETA 385:41:58"
    from lightning.pytorch.callbacks import Timer

    stream = io.StringIO()
    callback = LineProgress(every_n_steps=1, stream=stream)
    timer = Timer(duration="00:00:45:00")
    timer.time_remaining = lambda stage: 1500.0
    timer.time_elapsed = lambda stage: 1200.0
    trainer = SimpleNamespace(
        progress_bar_callback=None, global_step=0, max_steps=1_000_000, callback_metrics={}, callbacks=[timer]
    )
    callback.on_train_start(trainer, None)
    callback._start -= 10.0  # 10 s a step: the steps would take 115 days
    trainer.global_step = 1
    callback.on_train_batch_end(trainer, None, None, {"rows": torch.arange(32)}, 0)
    assert stream.getvalue().rstrip().endswith("ETA 0:25:00"), stream.getvalue()


def test_terminal_detection_and_durations():
    assert not is_terminal(io.StringIO())
    assert format_duration(3725.2) == "1:02:05" and format_duration(float("nan")) == "?"
    with pytest.raises(ValueError, match="every_n_steps must be >= 1, got 0"):
        LineProgress(0)


def test_no_bar_when_piped(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    cli = build_cli(["--data", "datamodules.SyntheticDataModule", "--trainer.logger", "false"], run=False)
    assert cli.trainer.progress_bar_callback is None  # pytest captures stdout: not a terminal
    assert any(isinstance(c, LineProgress) for c in cli.trainer.callbacks)


def test_configs_resolve_by_name(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)  # away from the checkout: names still resolve
    demo = (REPO / "configs" / "demo.yaml").resolve()
    for value in ("demo", "demo.yaml", "configs/demo.yaml"):
        assert Path(resolve_config(value)).resolve() == demo
    assert "experiments/kitti2012_mil" in shipped_configs() and "demo" in shipped_configs()
    assert resolve_config_args(["fit", "--config=demo", "-c", "experiments/kitti2012_mil"])[1].endswith("demo.yaml")
    assert resolve_config("nope") == "nope"
    (tmp_path / "demo.yaml").write_text("seed_everything: 1\n")
    assert resolve_config("demo.yaml") == "demo.yaml"  # a file that exists wins


def test_print_config_by_name(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    with pytest.raises(SystemExit):
        main(["fit", "--config", "demo", "--print_config"])
    assert "MotorcycleDataModule" in capsys.readouterr().out


def test_unknown_config_lists_shipped_ones(capsys):
    with pytest.raises(SystemExit):
        main(["fit", "--config", "nope"])
    err = capsys.readouterr().err.strip()
    assert "config file 'nope'" in err and "demo" in err and len(err.splitlines()) == 1


@pytest.mark.integration
def test_wheel_in_fresh_venv_runs_shipped_config(tmp_path):
    """`pip install .` (a wheel, not editable) carries configs/: `ssdm fit --config demo` resolves from any
    folder. The fresh venv borrows this environment's dependencies through a .pth line (the .pth files of that
    folder, the editable install's among them, are not run), so only ssdm comes from the wheel. About 16 s on
    2 cores (a wheel build without isolation, no dependency downloads)."""
    wheels = tmp_path / "wheels"
    subprocess.run([sys.executable, "-m", "pip", "wheel", str(REPO), "--no-deps", "--no-build-isolation", "-q",
                    "-w", str(wheels)], check=True)  # fmt: skip
    (wheel,) = wheels.glob("ssdm-*.whl")
    names = zipfile.ZipFile(wheel).namelist()
    assert (
        "ssdm_lightning/configs/demo.yaml" in names and "ssdm_lightning/configs/experiments/kitti2012_mil.yaml" in names
    )
    venv = tmp_path / "venv"
    subprocess.run([sys.executable, "-m", "venv", "--without-pip", str(venv)], check=True)
    python = venv / "bin" / "python"
    site = subprocess.run(
        [str(python), "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"],
        check=True,
        capture_output=True,
        text=True,
    ).stdout.strip()
    ours = subprocess.run(
        [sys.executable, "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"],
        check=True,
        capture_output=True,
        text=True,
    ).stdout.strip()
    Path(site, "borrowed.pth").write_text(ours + "\n")
    subprocess.run(
        [sys.executable, "-m", "pip", "install", "--no-deps", "-q", "--target", site, str(wheel)], check=True
    )
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
    run = subprocess.run([str(python), "-m", "ssdm_lightning.cli.command", "fit", "--config", "demo", "--print_config"],
                         cwd=tmp_path, env=env, capture_output=True, text=True)  # fmt: skip
    assert run.returncode == 0, run.stderr
    assert "MotorcycleDataModule" in run.stdout
    where = subprocess.run([str(python), "-c", "import ssdm_lightning; print(ssdm_lightning.__file__)"], cwd=tmp_path,
                           env=env, capture_output=True, text=True).stdout  # fmt: skip
    assert where.startswith(site)  # the wheel's copy, not the checkout


def test_experiment_grid_is_what_its_templates_generate(load_script, tmp_path):
    experiments = load_script(REPO / "benchmarks" / "experiments.py")
    assert experiments.stale() == [], "run python benchmarks/experiments.py --write"
    assert len(experiments.grid()) == 14  # KITTI 2012 / 2015 x 5 strategies, disjoint KITTI x 4
    # an edit by hand is found
    for name, text in experiments.grid().items():
        (tmp_path / name).write_text(text)
    (tmp_path / "kitti2012_mil.yaml").write_text(
        experiments.grid()["kitti2012_mil.yaml"].replace("lr: 0.001", "lr: 0.01")
    )
    assert experiments.stale(tmp_path) == ["kitti2012_mil.yaml"]


def test_default_root_dir_moves_the_runs_and_a_given_save_dir_stays(tmp_path, monkeypatch, quick_args):
    from ssdm_lightning.cli.command import expand_short_forms

    monkeypatch.chdir(tmp_path)
    elsewhere, given = tmp_path / "elsewhere", tmp_path / "given"
    root = ["--trainer.default_root_dir", str(elsewhere)]
    cli = build_cli(expand_short_forms([*quick_args(), *root]), run=False)
    assert Path(cli.trainer.logger.save_dir) == elsewhere  # not ./runs: the folder the user named
    cli = build_cli(expand_short_forms([*quick_args(), *root, "--trainer.logger.save_dir", str(given)]), run=False)
    assert Path(cli.trainer.logger.save_dir) == given  # a logger's own folder stays the user's
    assert build_cli(expand_short_forms(quick_args()), run=False).trainer.logger.save_dir == "runs"
