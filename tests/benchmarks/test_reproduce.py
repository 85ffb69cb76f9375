"""benchmarks/reproduce.py --from-run: an earlier run folder's checkpoint and facts, or an error naming it."""

from __future__ import annotations

import json
import os
import time
from pathlib import Path

import pytest

REPRODUCE = Path(__file__).resolve().parents[2] / "benchmarks" / "reproduce.py"
FACTS = {
    "steps": 186,
    "seconds": 480.0,
    "hparams": {"preset": "kitti", "strategy": "contrastive_dp", "lr": 0.001},
    "trained_on": ["2 pair(s)"],
}


@pytest.fixture(scope="module")
def reproduce(load_script):
    return load_script(REPRODUCE)


def _run_folder(root: Path, minutes) -> Path:
    for version in ("version_0", "version_1"):
        ckpt = root / "runs" / "kitti2012_contrastive_dp" / version / "checkpoints" / "last.ckpt"
        ckpt.parent.mkdir(parents=True)
        ckpt.write_bytes(b"")
        os.utime(ckpt, (time.time() - (100 if version == "version_1" else 200),) * 2)
    facts = {**FACTS, "label": "CONTRASTIVE-DP", "wta": {"kitti2012": 17.5}}
    (root / "results.json").write_text(
        json.dumps(
            {"machine": "x86_64, 2 cores", "minutes_per_row": minutes, "rows": {"kitti2012_contrastive_dp": facts}}
        )
    )
    return root


def test_earlier_run_gives_newest_checkpoint_and_its_facts(reproduce, tmp_path):
    run = _run_folder(tmp_path, 8.0)
    ckpt, facts, machine = reproduce.earlier_run("kitti2012_contrastive_dp", run)
    assert ckpt.parts[-3] == "version_1"  # the newest of the row's versions
    assert facts == {**FACTS, "minutes": 8.0, "from_run": str(run)}
    assert machine == "x86_64, 2 cores"


def test_earlier_run_names_the_folder_without_the_row(reproduce, tmp_path):
    run = _run_folder(tmp_path, 8.0)
    with pytest.raises(FileNotFoundError, match="no kitti2015_mil checkpoint"):
        reproduce.earlier_run("kitti2015_mil", run)
    (run / "runs" / "kitti2015_mil" / "version_0" / "checkpoints").mkdir(parents=True)
    (run / "runs" / "kitti2015_mil" / "version_0" / "checkpoints" / "last.ckpt").write_bytes(b"")
    with pytest.raises(FileNotFoundError, match="results.json: has no row kitti2015_mil"):
        reproduce.earlier_run("kitti2015_mil", run)


def test_from_run_rescores_and_exports_without_training(reproduce, tmp_path, monkeypatch):
    """The whole --from-run path on stand-ins for the networks and the test sets: tables, results.json and
    the model card come from the earlier folder's facts, and each baseline is measured once per window."""
    import types

    import zoo

    run = _run_folder(tmp_path / "earlier", 8.0)
    calls = []

    def wta_row(metric, sets):
        calls.append((type(metric).__name__, getattr(metric, "window", None), tuple(sets)))
        return {name: float(len(calls)) for name in sets}

    pairs = lambda name: types.SimpleNamespace(pairs=lambda split: [types.SimpleNamespace(name=f"{name}/p0")])  # noqa: E731
    monkeypatch.setattr(reproduce, "test_set", lambda name, root, strip: pairs(name))
    monkeypatch.setattr(reproduce, "wta_row", wta_row)
    monkeypatch.setattr(reproduce, "figure", lambda *args: "no figure")
    monkeypatch.setattr(reproduce, "training_images", lambda row, root: ["kitti2012/training/000000_10"])
    monkeypatch.setattr(reproduce, "metric_from_checkpoint", lambda ckpt: zoo.get_model("mccnn_fst", preset="kitti"))
    (tmp_path / "repo" / "zoo" / "weights").mkdir(parents=True)
    monkeypatch.setattr(reproduce, "REPO", tmp_path / "repo")
    (tmp_path / "data").mkdir()
    monkeypatch.setattr(
        "sys.argv",
        [
            "reproduce.py",
            "--data-root",
            str(tmp_path / "data"),
            "--rows",
            "kitti2012_contrastive_dp",
            "--from-run",
            str(run),
            "--out",
            str(tmp_path / "out"),
            "--export-weights",
        ],
    )
    reproduce.main()
    (out,) = (tmp_path / "out").iterdir()
    assert not (out / "runs").exists()  # nothing trained
    tables = (out / "tables.md").read_text()
    assert "budget 8 min" in tables and "| CONTRASTIVE-DP | 186 |" in tables
    assert "| test set | trained | untrained | AD 9x9 | Census 9x9 | images |" in tables
    results = json.loads((out / "results.json").read_text())
    assert results["rows"]["kitti2012_contrastive_dp"]["from_run"] == str(run)
    # trained, untrained, AD and Census on 4 test sets: the 9x9 baselines of the KITTI preset are not measured twice
    assert len(calls) == 1 + 3 * 4
    card = (tmp_path / "repo" / "zoo" / "weights" / "mccnn_fst_kitti_9x9.md").read_text()
    assert "186 steps (8 min on x86_64, 2 cores)" in card and "--minutes 8 --export-weights" in card
    assert "kitti2012/training/000000_10" in card  # every training image named
