"""An exploding learning rate with the real strategies: training stops at once, in one line naming the step and
the quantity, the last good checkpoint stays, and no non-finite network is ever saved or called trained.

The strategies mask non-finite band cells like the -inf outside the band, so a NaN network trained on with a
loss of 0 before these checks; the select path (bands without autograd, cells re-read from the descriptors) is
the one checked here.
"""

from __future__ import annotations

import math

import pytest
import torch

from ssdm_lightning.cli.command import main
from ssdm_lightning.training.checkpoint import load_checkpoint


@pytest.mark.parametrize("strategy", ["contrastive_dp", "mil"])
def test_exploding_lr_stops_with_one_line_and_keeps_last_good_checkpoint(strategy, tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    monkeypatch.delenv("SSDM_DEBUG", raising=False)
    with pytest.raises(SystemExit) as exit_info:
        main(
            [
                "fit",
                "--data",
                "synthetic",
                "--strategy",
                strategy,
                "--model.lr",
                "1e9",
                "--trainer.max_steps",
                "6",
                "--trainer.limit_val_batches",
                "0",
                "--trainer.accelerator",
                "cpu",
                "--trainer.enable_progress_bar",
                "false",
                "--data.lines_per_batch",
                "4",
                "--checkpoint.every_n_train_steps",
                "1",
            ]
        )
    err = capsys.readouterr().err.strip()
    assert exit_info.value.code == 1 and len(err.splitlines()) == 1, err[-3000:]
    assert err.startswith("ssdm: error: non-finite ") and "at global step " in err
    step = int(err.split("at global step ")[1].split()[0])
    assert 1 <= step < 6  # it did explode, and the run stopped there
    (run,) = (tmp_path / "runs" / "ssdm").glob("version_*")
    saved = sorted((run / "checkpoints").glob("*.ckpt"))
    assert saved  # the checkpoints before the explosion stay
    for path in saved:
        state = load_checkpoint(path)
        assert state["global_step"] <= step
        for name, value in state["state_dict"].items():
            assert torch.isfinite(value).all(), f"{path.name}: {name} holds non-finite values"
    # nothing is labelled trained: the comparison of a failed fit is never written
    assert not (run / "comparison.json").exists()


def test_message_names_descriptors_or_similarities():
    """The first quantity named is the earliest one in the step (the descriptors, before their bands)."""
    from ssdm_lightning.training.module import SSDMModule

    module = SSDMModule()
    named = {"descriptors (ref)": torch.tensor([1.0, math.nan]), "similarities (ref_pos)": torch.tensor([-math.inf])}
    flags = module._non_finite(named)
    assert bool(flags["descriptors (ref)"]) and not bool(flags["similarities (ref_pos)"])
