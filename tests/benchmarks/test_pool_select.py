"""benchmarks/pool_select.py: the selection rule, the background fill of SGBM, the settings it stores, a whole run."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

REPO = Path(__file__).resolve().parents[2]
SCRIPT = REPO / "benchmarks" / "pool_select.py"


@pytest.fixture(scope="module")
def pool_select(load_script):
    return load_script(SCRIPT)


def _rows(values: dict[str, tuple[float, float]]) -> dict:
    return {name: {"wta_all": w, "pipeline_all": p} for name, (w, p) in values.items()}


def test_the_rule_needs_a_better_mean_in_both_and_no_pair_worse_by_half_a_point(pool_select):
    shipped = _rows({"a": (10.0, 8.0), "b": (20.0, 12.0), "c": (30.0, 16.0)})
    better = _rows({"a": (8.0, 6.0), "b": (17.0, 10.0), "c": (28.0, 14.0)})
    assert pool_select.verdict(better, shipped) == (True, "passes")
    # better on the mean, but pair c worse by 0.6 after the pipeline
    one_pair_worse = _rows({"a": (8.0, 4.0), "b": (17.0, 9.0), "c": (28.0, 16.6)})
    keep, why = pool_select.verdict(one_pair_worse, shipped)
    assert not keep and "pipeline_all: 1 pair(s) worse by more than 0.5 (most: c, +0.60)" in why
    # a better WTA alone is not enough
    keep, why = pool_select.verdict(_rows({"a": (8.0, 8.0), "b": (17.0, 12.0), "c": (28.0, 16.0)}), shipped)
    assert not keep and "pipeline_all mean 12.00 is not below 12.00" in why
    # within a point on a mean: one run decides nothing
    close = _rows({"a": (9.8, 7.8), "b": (19.8, 11.8), "c": (29.8, 15.8)})
    keep, why = pool_select.verdict(close, shipped)
    assert keep and "3 seeds decide" in why
    # settings of the same weights have no seeds: a gain within a point keeps what they are compared with
    keep, why = pool_select.verdict(close, shipped, columns=("pipeline_all",), settings=True)
    assert not keep and "settings of fixed weights have no seeds" in why
    assert pool_select.verdict(better, shipped, columns=("pipeline_all",), settings=True) == (True, "passes")


def test_sgbm_fill_takes_the_background_of_each_hole(pool_select, monkeypatch):
    import cv2

    raw = np.array([[-1, 5, 5, -1, -1, 2, 2, -1], [-1, -1, -1, -1, -1, -1, -1, -1]], dtype=np.float32)

    class Fake:
        def compute(self, left, right):
            return (raw * 16).astype(np.int16)

    monkeypatch.setattr(cv2, "StereoSGBM_create", lambda **kwargs: Fake())
    out = pool_select.sgbm_filled(np.zeros((2, 8)), np.zeros((2, 8)), 15)
    # a hole takes the smaller of its nearest valid neighbours on the row; a row without any stays 0
    np.testing.assert_array_equal(out, [[5, 5, 5, 2, 2, 2, 2, 2], [0] * 8])


def test_tuned_settings_are_stored_as_each_presets_own_fields(pool_select):
    stored = pool_select.stored_settings({"penalty_scale": 0.5, "lr_check": True}, ["kitti2012", "kitti2015"])
    assert stored == {
        "kitti2012": {"lr_check": True, "pi1": 2.0, "pi2": 27.86},
        "kitti2015": {"lr_check": True, "pi1": 1.15, "pi2": 9.19},
    }
    assert pool_select.stored_settings({"sgm": False}, ["middlebury"]) == {"middlebury": {"sgm": False}}
    # a search from a weight's own penalties scales those, not the preset's
    own = pool_select.stored_settings({"pi1": 1.15, "pi2": 12.15, "penalty_scale": 2.0}, ["middlebury"])
    assert own == {"middlebury": {"pi1": 2.3, "pi2": 24.3}}


@pytest.mark.integration
def test_a_run_on_a_fake_driving_pool_writes_its_table(fake_root, tmp_path):
    # the whole script as a user runs it: AD against itself on the fake KITTI frames, the rule applied
    out = tmp_path / "out"
    run = subprocess.run(
        [
            sys.executable,
            str(SCRIPT),
            "--pool",
            "driving",
            "--candidate",
            "ad=ad",
            "--candidate",
            "census=census",
            "--against",
            "ad",
            "--data-root",
            str(fake_root),
            "--out",
            str(out),
            "--max-disparity",
            "8",
        ],
        capture_output=True,
        text=True,
        cwd=REPO,
        timeout=300,
    )
    assert run.returncode == 0, run.stderr
    (folder,) = out.iterdir()
    record = json.loads((folder / "pool.json").read_text())
    assert sorted(record["results"]) == ["ad", "census"] and len(record["baselines"]) == 5
    text = (folder / "pool.md").read_text()
    assert "| **mean** |" in text and "| **worst** |" in text and "The rule (docs/selection.md) against ad:" in text


def test_three_seeds_are_judged_by_their_mean_pair_by_pair(pool_select):
    shipped = _rows({"a": (10.0, 8.0), "b": (20.0, 12.0)})
    results = {
        "s0": _rows({"a": (9.0, 7.0), "b": (19.5, 11.0)}),
        "s1": _rows({"a": (9.6, 7.6), "b": (19.5, 11.6)}),
        "s2": _rows({"a": (9.9, 8.8), "b": (19.8, 11.9)}),
    }
    mean = pool_select.seed_mean(results, ["s0", "s1", "s2"])
    assert mean["a"]["pipeline_all"] == pytest.approx(7.8) and mean["b"]["wta_all"] == pytest.approx(19.6)
    # within a point, so one seed decides nothing; their mean does
    assert "3 seeds decide" in pool_select.verdict(results["s0"], shipped)[1]
    keep, why = pool_select.verdict(mean, shipped, seeds=3)
    assert keep and "mean of 3 seeds" in why
    # a seed's bad pair counts through the mean: pair a is worse by 0.6 on the mean of the seeds
    results["s2"] = _rows({"a": (9.9, 11.2), "b": (19.8, 11.0)})
    keep, why = pool_select.verdict(pool_select.seed_mean(results, ["s0", "s1", "s2"]), shipped, seeds=3)
    assert not keep and "(most: a, +0.60)" in why


def test_a_candidates_towers_in_bf16_give_float32_volumes_near_the_float32_ones(pool_select):
    # what --precision LABEL=bf16 scores: the same weights, the towers under bf16 autocast as disparity() runs them
    import types

    import torch

    import zoo

    torch.manual_seed(0)
    metric = zoo.get_model("mccnn_fst", preset="middlebury").eval()
    left, right = torch.randn(1, 1, 24, 40), torch.randn(1, 1, 24, 40)
    pool = types.SimpleNamespace(pairs=[{"left": left, "right": right, "d": 6}])
    (full,) = pool_select.volumes(metric, pool, "32")
    (reduced,) = pool_select.volumes(metric, pool, "bf16")
    assert full.dtype == reduced.dtype == torch.float32 and full.shape == reduced.shape == (1, 7, 24, 40)
    finite = torch.isfinite(full)
    assert torch.equal(finite, torch.isfinite(reduced))
    difference = (full[finite] - reduced[finite]).abs().max().item()
    assert 0 < difference < 0.05  # bf16 towers round the descriptors (8 bits of mantissa), not the similarities
    with pytest.raises(ValueError, match="unknown precision 'half'"):
        pool_select.volumes(metric, pool, "half")


def test_a_precision_for_no_candidate_is_refused_in_one_line(tmp_path):
    run = subprocess.run(
        [sys.executable, str(SCRIPT), "--pool", "indoor", "--candidate", "ad=ad", "--precision", "mine=bf16",
         "--data-root", str(tmp_path)],
        capture_output=True, text=True, cwd=REPO, timeout=120,
    )  # fmt: skip
    assert run.returncode == 2 and "--precision names 'mine', not a candidate (ad)" in run.stderr
