"""Fault injection: kills at random points (during saves too, on the run folder's filesystem and on another),
corrupt and truncated checkpoints, a crafted pickle, and what ``--ckpt_path last`` does with them.

``KILLS`` is the count docs/reliability.md reports.
"""

from __future__ import annotations

import multiprocessing
import os
import random
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import torch

from ssdm_lightning.cli.command import find_loadable_checkpoint, main
from ssdm_lightning.training.checkpoint import (
    TEMP_SUFFIX,
    AtomicCheckpointIO,
    CheckpointError,
    atomic_save,
    load_checkpoint,
)
from ssdm_lightning.training.comparison import starting_point
from ssdm_lightning.training.module import metric_from_checkpoint

KILLS = 24  # per filesystem
TRAINING_KILLS = 2


@pytest.fixture
def syn(quick_args) -> list[str]:
    return quick_args(batches_per_epoch=3)


def _saver(folder: str, step: int) -> None:
    """Overwrite ``last.ckpt`` with ever newer checkpoints of ~8 MB, after ``step``, until killed."""
    while True:
        step += 1
        atomic_save(
            {"state_dict": {"w": torch.full((2_000_000,), float(step))}, "global_step": step},
            Path(folder) / "last.ckpt",
        )


def _filesystems(tmp_path: Path) -> list[Path]:
    folders = [tmp_path / "same"]
    shm = Path("/dev/shm")
    if shm.is_dir() and os.access(shm, os.W_OK):
        folders.append(Path(__import__("tempfile").mkdtemp(dir=shm, prefix="ssdm-kill-")))
    return folders


def test_sigkill_during_saves_never_loses_or_corrupts_last_checkpoint(tmp_path):
    """A process that does nothing but save is SIGKILLed at seeded random moments: every kill falls during a
    save or between two, and ``last.ckpt`` afterwards always loads whole (the old or the new one)."""
    context = multiprocessing.get_context("fork")
    rng = random.Random(0)
    survived = 0
    for folder in _filesystems(tmp_path):
        folder.mkdir(parents=True, exist_ok=True)
        atomic_save({"state_dict": {"w": torch.zeros(1)}, "global_step": 0}, folder / "last.ckpt")
        seen = 0
        for _ in range(KILLS):
            # each saver goes on from the last step kept, so the steps only grow (a busy machine's saver that
            # started at 1 again wrote fewer than the one before it: a false failure)
            child = context.Process(target=_saver, args=(str(folder), seen))
            child.start()
            time.sleep(rng.uniform(0.02, 0.4))
            os.kill(child.pid, signal.SIGKILL)
            child.join()
            state = load_checkpoint(folder / "last.ckpt")
            step = state["global_step"]
            assert step >= seen and bool((state["state_dict"]["w"] == float(step)).all())
            seen = step
            survived += 1
            # a killed write leaves at most its own hidden temp file, never a partial last.ckpt
            for temp in folder.glob(f".last.ckpt.*{TEMP_SUFFIX}"):
                temp.unlink()
        if folder.parent == Path("/dev/shm"):
            import shutil

            shutil.rmtree(folder)
    assert survived >= KILLS


def test_atomic_save_leaves_old_file_and_no_temp_on_failure(tmp_path, monkeypatch):
    path = tmp_path / "last.ckpt"
    atomic_save({"state_dict": {}, "global_step": 1}, path)

    def fail(*args, **kwargs):
        raise OSError("disk full")

    monkeypatch.setattr(os, "replace", fail)
    with pytest.raises(OSError, match="disk full"):
        atomic_save({"state_dict": {}, "global_step": 2}, path)
    assert load_checkpoint(path)["global_step"] == 1
    assert sorted(p.name for p in tmp_path.iterdir()) == ["last.ckpt"]


def _crafted(path: Path) -> Path:
    class Payload:
        def __reduce__(self):
            return (os.system, (f"touch {path.parent / 'pwned'}",))

    torch.save({"state_dict": {}, "hyper_parameters": {}, "payload": Payload()}, path)
    return path


def test_crafted_pickle_is_refused_by_every_loader(tmp_path):
    path = _crafted(tmp_path / "evil.ckpt")
    from ssdm_lightning.inference import load_weights  # ssdm export and ssdm_lightning.disparity()

    for load in (load_checkpoint, metric_from_checkpoint, AtomicCheckpointIO().load_checkpoint, load_weights):
        with pytest.raises(CheckpointError, match="evil.ckpt.*refused"):
            load(str(path))
    assert not (tmp_path / "pwned").exists()


# a module in the user's folder that leaves a file behind when it is imported
MARKER = "import pathlib\npathlib.Path(__file__).with_name('imported').write_text('ran')\nclass Anything:\n    pass\n"


def _naming(path: Path, key: str, class_path: str) -> Path:
    """A real checkpoint of ``mccnn_fst`` whose saved ``key`` (net / strategy) names ``class_path``."""
    from ssdm_lightning.training.module import SSDMModule

    module = SSDMModule(net="mccnn_fst")
    hp = dict(module.hparams)
    hp[key] = {"class_path": class_path, "init_args": {}}
    torch.save({"state_dict": module.state_dict(), "hyper_parameters": hp, "global_step": 1}, path)
    return path


@pytest.mark.parametrize("key", ["net", "strategy"])
def test_a_saved_class_outside_the_registries_is_refused_before_any_import(tmp_path, monkeypatch, key):
    """``disparity(..., weights="x.ckpt")`` and every loader, from a folder holding the module a crafted
    checkpoint names: refused in one line, the module never imported."""
    from ssdm_lightning import disparity
    from ssdm_lightning.inference import load_weights

    monkeypatch.chdir(tmp_path)
    monkeypatch.syspath_prepend(str(tmp_path))
    (tmp_path / "markermod.py").write_text(MARKER)
    path = _naming(tmp_path / "that.ckpt", key, "markermod.Anything")
    image = np.random.default_rng(0).random((24, 40), dtype=np.float32)
    for load in (
        load_checkpoint,
        metric_from_checkpoint,
        AtomicCheckpointIO().load_checkpoint,
        load_weights,
        lambda p: disparity(image, image, weights=p, pipeline=None, max_disparity=4, device="cpu"),
    ):
        with pytest.raises(
            CheckpointError, match=f"that.ckpt.*refused.*{key}.class_path.*'markermod.Anything'"
        ) as error:
            load(str(path))
        assert len(str(error.value).splitlines()) == 1
    assert not (tmp_path / "imported").exists() and "markermod" not in sys.modules


@pytest.mark.integration
def test_a_saved_class_outside_the_registries_is_refused_by_the_command(tmp_path, ssdm, syn):
    """``ssdm predict`` / ``ssdm test --ckpt_path`` (the installed command) with the named module importable."""
    (tmp_path / "markermod.py").write_text(MARKER)
    path = _naming(tmp_path / "that.ckpt", "net", "markermod.Anything")
    env = {**os.environ, "PYTHONPATH": str(tmp_path)}
    env.pop("SSDM_DEBUG", None)
    for command in ("predict", "test"):
        done = subprocess.run(
            [ssdm, command, *syn, "--trainer.logger", "false", "--ckpt_path", str(path)],
            cwd=tmp_path,
            capture_output=True,
            text=True,
            env=env,
            timeout=300,
        )
        err = done.stderr.strip()
        assert done.returncode == 1 and err.startswith("ssdm: error: ") and len(err.splitlines()) == 1, err[-2000:]
        assert "that.ckpt" in err and "refused" in err and "markermod.Anything" in err
        assert not (tmp_path / "imported").exists()


@pytest.mark.parametrize("net", ["zoo.MCCNNFst", "zoo.mccnn.MCCNNFst", "MCCNNFst"])
def test_the_registries_own_classes_still_load(tmp_path, net):
    from ssdm_lightning.training.checkpoint import known_class_paths

    path = tmp_path / "own.ckpt"
    _naming(path, "net", net)
    state = torch.load(path, weights_only=True)
    state["hyper_parameters"]["net"]["init_args"] = {"preset": "kitti"}
    state["hyper_parameters"]["strategy"] = {"class_path": "ssdm_lightning.strategies.ContrastiveDP", "init_args": {}}
    torch.save(state, path)
    assert metric_from_checkpoint(path).receptive_field == 9
    assert {"ssdm_lightning.strategies.ContrastiveDP", "datamodules.SyntheticDataModule", "zoo.MCCNNFstSkip"} <= set(
        known_class_paths()
    )


def test_a_saved_preset_that_is_not_a_name_is_one_line(tmp_path):
    from ssdm_lightning import disparity

    path = _naming(tmp_path / "dict.ckpt", "net", "zoo.MCCNNFst")
    state = torch.load(path, weights_only=True)
    state["hyper_parameters"].update(net="mccnn_fst", preset={"name": "kitti"})
    torch.save(state, path)
    image = np.zeros((24, 40), np.float32)
    with pytest.raises(CheckpointError, match="dict.ckpt.*preset is dict"):
        disparity(image, image, weights=str(path), pipeline=None, max_disparity=4, device="cpu")


@pytest.mark.parametrize("content", [b"", b"garbage" * 100, None], ids=["empty", "garbage", "truncated"])
def test_unreadable_checkpoint_is_one_line_naming_the_file(tmp_path, content):
    path = tmp_path / "bad.ckpt"
    if content is None:
        torch.save({"state_dict": {"w": torch.zeros(5000)}}, path)
        path.write_bytes(path.read_bytes()[:3000])
    else:
        path.write_bytes(content)
    with pytest.raises(CheckpointError) as error:
        load_checkpoint(path)
    assert "bad.ckpt" in str(error.value) and len(str(error.value).splitlines()) == 1


def _fake_run(root: Path, version: int, names: dict[str, int | None], mtime: float) -> None:
    folder = root / f"version_{version}" / "checkpoints"
    folder.mkdir(parents=True)
    for name, step in names.items():
        if step is None:
            (folder / name).write_bytes(b"")  # what a kill during a cross-filesystem copy left
        else:
            torch.save({"state_dict": {}, "global_step": step, "hyper_parameters": {}}, folder / name)
        os.utime(folder / name, (mtime + step if step else mtime, mtime + step if step else mtime))
    os.utime(folder.parent, (mtime, mtime))


def test_ckpt_path_last_falls_back_to_newest_checkpoint_that_loads(tmp_path):
    root = tmp_path / "runs" / "ssdm"
    _fake_run(root, 0, {"last.ckpt": 9, "step000009.ckpt": 9}, mtime=1_000)
    _fake_run(root, 1, {"last.ckpt": None, "step000100.ckpt": 100, "step000200.ckpt": 200}, mtime=2_000)
    path, state, skipped = find_loadable_checkpoint(root)
    assert path.name == "step000200.ckpt" and state["global_step"] == 200
    assert [p.name for p, _ in skipped] == ["last.ckpt"] and "empty" in skipped[0][1]


def test_fit_resume_and_labels(tmp_path, monkeypatch, capsys, syn):
    """A fit with checkpointing off runs; a resumed fit is labelled "at resume", not "untrained"; and
    ``--ckpt_path last`` says in one line which checkpoint it skipped."""
    monkeypatch.chdir(tmp_path)
    main(
        [
            "fit",
            *syn,
            "--trainer.max_steps",
            "2",
            "--trainer.enable_checkpointing",
            "false",
            "--trainer.logger",
            "false",
        ]
    )
    main(["fit", *syn, "--trainer.max_steps", "2", "--checkpoint.every_n_train_steps", "1"])
    (run,) = (tmp_path / "runs" / "ssdm").glob("version_*")
    (run / "checkpoints" / "last.ckpt").write_bytes(b"")  # a kill during a copy; step000002.ckpt stays good
    capsys.readouterr()
    cli = main(["fit", *syn, "--trainer.max_steps", "3", "--ckpt_path", "last"])
    out = capsys.readouterr().out
    assert "last.ckpt does not load; using" in out and "step000002.ckpt" in out
    assert cli.trainer.global_step == 3
    labels = list(
        cli.trainer.callbacks[[type(c).__name__ for c in cli.trainer.callbacks].index("WTAComparison")].results
    )
    assert labels[0].startswith("mccnn_fst at resume") and not any("untrained" in k for k in labels)


def test_a_checkpoint_save_on_a_full_disk_is_one_line(tmp_path, monkeypatch, capsys, syn):
    """torch's zip writer turns the full disk's OSError into "unexpected pos ..." (a traceback before)."""
    monkeypatch.chdir(tmp_path)
    save = torch.save

    def full(obj, f, *args, **kwargs):
        if not isinstance(f, (str, os.PathLike)) and "global_step" in obj:
            try:
                raise OSError(28, "No space left on device")
            except OSError:  # torch raises it this way, chained to the OSError
                raise RuntimeError(  # noqa: B904
                    "[enforce fail at inline_container.cc:672] . unexpected pos 609664 vs 609552"
                )
        return save(obj, f, *args, **kwargs)

    monkeypatch.setattr(torch, "save", full)
    with pytest.raises(SystemExit) as exit_info:
        main(["fit", *syn, "--trainer.max_steps", "2", "--trainer.logger", "false"])
    err = capsys.readouterr().err.strip()
    assert exit_info.value.code == 1 and err.startswith("ssdm: error: ") and len(err.splitlines()) == 1, err
    assert "could not save checkpoint" in err and "last.ckpt" in err and "No space left on device" in err
    assert not list(tmp_path.rglob(f"*{TEMP_SUFFIX}"))


def test_ckpt_path_last_is_the_newest_run_by_version_says_its_step_and_refuses_another_experiment(
    tmp_path, monkeypatch, capsys, syn
):
    """After ``cp -r`` every file time is the copy's: the run is chosen by its version, and the line names the
    run and step. A run with another ``--model.lr`` is refused, naming it; stale temp files of killed saves
    go when the run resumes; ``--trainer.logger false`` finds the default logger's runs."""
    monkeypatch.chdir(tmp_path)
    main(["fit", *syn, "--trainer.max_steps", "2", "--checkpoint.every_n_train_steps", "1"])
    main(["fit", *syn, "--trainer.max_steps", "1"])
    runs = tmp_path / "runs" / "ssdm"
    for path in (runs / "version_0").rglob("*"):  # as a later copy of version_0 (cp -r) would leave it
        os.utime(path, (time.time() + 100, time.time() + 100))
    stale = runs / "version_1" / "checkpoints" / f".step000001.ckpt.x1y2{TEMP_SUFFIX}"
    stale.write_bytes(b"half a checkpoint")
    os.utime(stale, (time.time() - 3600, time.time() - 3600))
    capsys.readouterr()
    with pytest.raises(SystemExit):
        main(["fit", *syn, "--trainer.max_steps", "3", "--ckpt_path", "last", "--model.lr", "0.001"])
    captured = capsys.readouterr()
    assert "(run version_1, step 1)" in captured.out
    assert "version_1/checkpoints/last.ckpt is lr=0.0001, this run has lr=0.001; pass its path" in captured.err
    cli = main(["fit", *syn, "--trainer.max_steps", "3", "--ckpt_path", "last"])
    out = capsys.readouterr().out
    assert "version_1/checkpoints/last.ckpt (run version_1, step 1)" in out and cli.trainer.global_step == 3
    assert "removed 1 temp file(s)" in out and not stale.exists()
    main(["test", *syn, "--trainer.logger", "false", "--ckpt_path", "last"])  # was "no run under runs has a checkpoint"
    assert "version_2/checkpoints/last.ckpt (run version_2, step 3)" in capsys.readouterr().out


def test_starting_point_labels():
    class HP(dict):
        __getattr__ = dict.__getitem__

    assert starting_point(HP(net="mccnn_fst", pretrained=None), None) == "mccnn_fst untrained"
    assert (
        starting_point(HP(net="mccnn_fst_skip", pretrained="mccnn_fst_mb"), None)
        == "mccnn_fst_skip pretrained (mccnn_fst_mb)"
    )
    assert starting_point(HP(net="mccnn_fst", pretrained=None), "/r/last.ckpt") == "mccnn_fst at resume (last.ckpt)"


@pytest.mark.integration
def test_sigkill_of_training_runs_then_resume_from_what_is_left(tmp_path, ssdm, until_stopped_args):
    """The installed command trains with a checkpoint every step and is SIGKILLed at a seeded random moment,
    twice (the second run resuming the first); what is left always loads and resumes."""
    rng = random.Random(1)
    args = until_stopped_args(every_n_train_steps=1)
    steps = []
    for kill in range(TRAINING_KILLS):
        extra = ["--ckpt_path", "last"] if kill else []
        process = subprocess.Popen(
            [ssdm, *args, *extra], cwd=tmp_path, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True
        )
        try:
            deadline = time.monotonic() + 240
            # any periodic checkpoint (each replaces the one before, so step000001.ckpt alone can be gone between
            # two looks, and the wait ran out its 240 s), or the resumed run's own last.ckpt
            target = f"version_{kill}/checkpoints/" + ("step*.ckpt" if not kill else "last.ckpt")
            while not list((tmp_path / "runs" / "ssdm").glob(target)) and time.monotonic() < deadline:
                assert process.poll() is None, process.stderr.read()[-3000:]
                time.sleep(0.05)
            time.sleep(rng.uniform(0.0, 1.0))
        finally:
            process.kill()
            process.wait()
        path, state, skipped = find_loadable_checkpoint(tmp_path / "runs" / "ssdm")
        steps.append(state["global_step"])
    assert steps[0] >= 1 and steps[1] > steps[0]
