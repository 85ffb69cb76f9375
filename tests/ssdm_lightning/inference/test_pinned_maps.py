"""The maps users get, pinned: every shipped weight's disparity and mask through ``ssdm_lightning.disparity``, with
and without a pipeline, on a small generated pair, against a recording (``tests/data/pinned_maps.npz``).

A refactoring must leave them as they are. The recording is float32 on one CPU and another CPU rounds otherwise,
so a few pixels may move; more than that is a change of behaviour. Where it is meant (new shipped weights, a
pipeline fix), record again and say so in the commit::

    python tests/ssdm_lightning/inference/test_pinned_maps.py --record
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest
import torch

import zoo

RECORDING = Path(__file__).resolve().parents[2] / "data" / "pinned_maps.npz"
PRESETS = [None, "kitti2015", "middlebury"]
MAX_DISPARITY = 12
#: share of pixels whose disparity may move by more than half a pixel, or whose mask may flip (another CPU's rounding)
MOVED = 0.01


def _pair():
    from datamodules import make_synthetic_pair

    pair = make_synthetic_pair(32, 72, MAX_DISPARITY, 0)
    return pair.left, pair.right


def _maps() -> dict[str, np.ndarray]:
    from ssdm_lightning import disparity

    torch.manual_seed(0)
    left, right = _pair()
    out = {}
    for weights in sorted(zoo.PRETRAINED):
        for preset in PRESETS:
            disp, mask = disparity(left, right, weights, preset, MAX_DISPARITY, return_mask=True, device="cpu")
            out[f"{weights}/{preset}"] = np.asarray(disp, np.float32)
            out[f"{weights}/{preset}/mask"] = np.asarray(mask, bool)
    return out


@pytest.fixture(scope="module")
def recorded() -> dict[str, np.ndarray]:
    with np.load(RECORDING) as data:
        return {key: data[key] for key in data.files}


@pytest.fixture(scope="module")
def computed() -> dict[str, np.ndarray]:
    return _maps()


def test_every_shipped_weight_and_preset_is_pinned(recorded, computed):
    assert sorted(computed) == sorted(recorded), "record again: shipped weights or presets changed"


@pytest.mark.parametrize("key", sorted(f"{w}/{p}" for w in zoo.PRETRAINED for p in PRESETS))
def test_the_maps_are_the_recorded_ones(recorded, computed, key):
    got, want = computed[key], recorded[key]
    assert got.shape == want.shape
    moved = ~(np.abs(got - want) <= 0.5)  # NaN on either side counts as moved
    assert moved.mean() <= MOVED, f"{key}: {moved.mean():.2%} of the pixels moved by more than 0.5 px"
    flipped = computed[key + "/mask"] != recorded[key + "/mask"]
    assert flipped.mean() <= MOVED, f"{key}: {flipped.mean():.2%} of the mask flipped"


if __name__ == "__main__":
    if sys.argv[1:] != ["--record"]:
        sys.exit(f"usage: python {Path(__file__).name} --record")
    maps = _maps()
    np.savez_compressed(RECORDING, **maps)
    print(f"recorded {len(maps)} arrays in {RECORDING}")
