"""benchmarks/reproduce.py --from-run: an earlier run folder's checkpoint and facts, or an error naming it."""

from __future__ import annotations

import importlib.util
import json
import os
import time
from pathlib import Path

import pytest

REPRODUCE = Path(__file__).resolve().parents[2] / "benchmarks" / "reproduce.py"


@pytest.fixture(scope="module")
def reproduce():
    spec = importlib.util.spec_from_file_location("reproduce", REPRODUCE)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def _run_folder(root: Path, minutes) -> Path:
    for version in ("version_0", "version_1"):
        ckpt = root / "runs" / "kitti2012_contrastive_dp" / version / "checkpoints" / "last.ckpt"
        ckpt.parent.mkdir(parents=True)
        ckpt.write_bytes(b"")
        os.utime(ckpt, (time.time() - (100 if version == "version_1" else 200),) * 2)
    facts = {"steps": 186, "seconds": 480.0, "hparams": {"preset": "kitti2012"}, "trained_on": ["2 pair(s)"],
             "label": "CONTRASTIVE-DP", "wta": {"kitti2012": 17.5}}
    (root / "results.json").write_text(json.dumps({"machine": "x86_64, 2 cores", "minutes_per_row": minutes,
                                                   "rows": {"kitti2012_contrastive_dp": facts}}))
    return root


def test_earlier_run_gives_newest_checkpoint_and_its_facts(reproduce, tmp_path):
    run = _run_folder(tmp_path, 8.0)
    ckpt, facts, machine = reproduce.earlier_run("kitti2012_contrastive_dp", run)
    assert ckpt.parts[-3] == "version_1"  # the newest of the row's versions
    assert facts == {"steps": 186, "seconds": 480.0, "hparams": {"preset": "kitti2012"}, "trained_on": ["2 pair(s)"],
                     "minutes": 8.0, "from_run": str(run)}
    assert machine == "x86_64, 2 cores"


def test_earlier_run_names_the_folder_without_the_row(reproduce, tmp_path):
    run = _run_folder(tmp_path, 8.0)
    with pytest.raises(FileNotFoundError, match="no kitti2015_mil checkpoint"):
        reproduce.earlier_run("kitti2015_mil", run)
    (run / "runs" / "kitti2015_mil" / "version_0" / "checkpoints").mkdir(parents=True)
    (run / "runs" / "kitti2015_mil" / "version_0" / "checkpoints" / "last.ckpt").write_bytes(b"")
    with pytest.raises(FileNotFoundError, match="results.json: has no row kitti2015_mil"):
        reproduce.earlier_run("kitti2015_mil", run)
