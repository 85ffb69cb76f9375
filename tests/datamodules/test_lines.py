"""Training batches as blocks of consecutive lines: what a block holds, and that k = 1 is the old batch."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from datamodules import LineTripletDataset, StereoPair, SyntheticDataModule, make_synthetic_pair, normalize_image
from datamodules.lines import batch_lines, check_blocks, line_groups


def _pairs(count: int = 3, height: int = 40, widths: tuple[int, ...] = (48, 56, 64)) -> list[StereoPair]:
    return [
        make_synthetic_pair(height, widths[k % len(widths)], 6, seed=k, name=f"synthetic/{k:03d}") for k in range(count)
    ]


def _single_line_batch(pairs, strip_height, lines, seed, epoch, key) -> dict:
    """The batch of the sampler before line blocks (one pair, one strip per line), written out again."""
    rng = np.random.default_rng([seed, epoch, key])
    index = int(rng.integers(len(pairs)))
    pair = pairs[index]
    left, right = normalize_image(pair.left), normalize_image(pair.right)
    height = left.shape[0]
    half = strip_height // 2
    rows = rng.integers(half, height - half, size=lines)
    span = height - 2 * half
    offsets = rng.integers(half + 1, span - half, size=lines)
    neg_rows = half + (rows - half + offsets) % span
    window = np.arange(-half, half + 1)
    return {
        "reference": left[rows[:, None] + window][:, None],
        "positive": right[rows[:, None] + window][:, None],
        "negative": right[neg_rows[:, None] + window][:, None],
        "rows": rows,
        "pair_index": index,
        "disparity": pair.disparity[rows],
        "valid": pair.valid[rows],
    }


def test_block_height_one_gives_the_single_line_batches():
    pairs = _pairs()
    dataset = LineTripletDataset(pairs, 9, 7, 5, seed=3)
    for key in range(5):
        (group,) = dataset[(2, key)]
        old = _single_line_batch(pairs, 9, 7, 3, 2, key)
        assert int(group["pair_index"]) == old["pair_index"]
        for name in ("reference", "positive", "negative", "rows", "disparity", "valid"):
            np.testing.assert_array_equal(group[name].numpy(), old[name], err_msg=name)


@pytest.mark.parametrize("block_height, pairs_per_batch", [(4, 1), (4, 3), (6, 2), (12, 1)])
def test_blocks_hold_consecutive_rows_with_far_negatives(block_height, pairs_per_batch):
    pairs = _pairs()
    strip, lines = 9, 12
    half = strip // 2
    dataset = LineTripletDataset(
        pairs, strip, lines, 6, seed=1, block_height=block_height, pairs_per_batch=pairs_per_batch
    )
    for key in range(6):
        groups = dataset[key]
        # draws of the same pair are merged: at most one group per pair
        assert len(groups) <= pairs_per_batch and batch_lines(groups) == lines
        assert len({int(g["pair_index"]) for g in groups}) == len(groups)
        for group in groups:
            pair = pairs[int(group["pair_index"])]
            left, right = normalize_image(pair.left), normalize_image(pair.right)
            blocks = group["reference"].shape[0]
            assert group["reference"].shape == (blocks, 1, block_height + strip - 1, pair.shape[1])
            rows = group["rows"].numpy().reshape(blocks, block_height)
            np.testing.assert_array_equal(np.diff(rows, axis=1), 1)  # consecutive within a block
            assert rows.min() >= half and rows.max() < pair.shape[0] - half
            for g in range(blocks):
                top = rows[g, 0] - half
                np.testing.assert_array_equal(
                    group["reference"][g, 0].numpy(), left[top : top + block_height + strip - 1]
                )
                np.testing.assert_array_equal(
                    group["positive"][g, 0].numpy(), right[top : top + block_height + strip - 1]
                )
                # the negative block is a block of the right image, every row more than h // 2 away
                neg = group["negative"][g, 0].numpy()
                matches = [
                    t
                    for t in range(half, pair.shape[0] - half - block_height + 1)
                    if np.array_equal(right[t - half : t - half + neg.shape[0]], neg)
                ]
                assert matches and all(abs(t - rows[g, 0]) > half for t in matches)
            np.testing.assert_array_equal(group["disparity"].numpy(), pair.disparity[group["rows"].numpy()])


def test_blocks_are_a_function_of_seed_epoch_and_index():
    pairs = _pairs()
    one = LineTripletDataset(pairs, 9, 8, 4, seed=5, block_height=4, pairs_per_batch=2)
    two = LineTripletDataset(pairs, 9, 8, 4, seed=5, block_height=4, pairs_per_batch=2)
    two.set_epoch(1)
    for a, b in zip(one[(1, 3)], two[3]):
        for name in a:
            torch.testing.assert_close(a[name], b[name], rtol=0, atol=0)
    assert not torch.equal(one[(0, 3)][0]["rows"], one[(1, 3)][0]["rows"]) or int(one[(0, 3)][0]["pair_index"]) != int(
        one[(1, 3)][0]["pair_index"]
    )


def test_pair_weights_steer_the_draws():
    pairs = _pairs()
    dataset = LineTripletDataset(pairs, 9, 4, 40, seed=0, block_height=2, pairs_per_batch=2, pair_weights=[0, 1, 3])
    drawn = [int(g["pair_index"]) for k in range(40) for g in dataset[k]]
    assert 0 not in drawn and drawn.count(2) > drawn.count(1) > 0
    with pytest.raises(ValueError, match="all zero"):
        LineTripletDataset(pairs, 9, 4, 4, pair_weights=[0, 0, 0])
    with pytest.raises(ValueError, match=r"finite and >= 0"):
        LineTripletDataset(pairs, 9, 4, 4, pair_weights=[1, -1, 1])
    with pytest.raises(ValueError, match="expected 3 weights"):
        LineTripletDataset(pairs, 9, 4, 4, pair_weights=[1, 1])


def test_bad_block_settings_name_the_value_and_the_pair():
    pairs = _pairs(height=30)
    with pytest.raises(ValueError, match=r"block_height must be an int >= 1.*got 0"):
        LineTripletDataset(pairs, 9, 4, 4, block_height=0)
    # 2 h + k - 1 = 18 + 13 - 1 = 30 rows fit, 31 do not
    LineTripletDataset(pairs, 9, 13, 4, block_height=13)
    with pytest.raises(
        ValueError, match=r"synthetic/000: height 30 is too small for blocks of 14 lines .*need at least 31"
    ):
        LineTripletDataset(pairs, 9, 14, 4, block_height=14)
    with pytest.raises(ValueError, match=r"lines_per_batch 10 is not a multiple of block_height 4"):
        LineTripletDataset(pairs, 9, 10, 4, block_height=4)
    with pytest.raises(ValueError, match=r"pairs_per_batch must be an int in \[1, 2\].*got 3"):
        LineTripletDataset(pairs, 9, 8, 4, block_height=4, pairs_per_batch=3)
    with pytest.raises(ValueError, match="too small for single lines"):
        check_blocks(_pairs(height=17), 9, 1)


def test_datamodule_setup_checks_blocks_before_training():
    module = SyntheticDataModule(height=24, width=40, block_height=8, lines_per_batch=8)
    with pytest.raises(ValueError, match=r"synthetic/000: height 24 is too small for blocks of 8 lines"):
        module.setup("fit")
    module = SyntheticDataModule(height=40, width=40, block_height=4, lines_per_batch=8, pairs_per_batch=2)
    module.setup("fit")
    groups = next(iter(module.train_dataloader()))
    assert [g["reference"].shape for g in groups] == [(1, 1, 12, 40)] * 2


def test_draws_of_one_pair_merge_into_one_group():
    pairs = _pairs(count=1)
    dataset = LineTripletDataset(pairs, 9, 12, 3, seed=2, block_height=2, pairs_per_batch=None)
    for key in range(3):
        (group,) = dataset[key]  # 6 draws (one per block), all of the only pair
        assert group["reference"].shape == (6, 1, 10, 48) and group["rows"].shape == (12,)
        rows = group["rows"].numpy().reshape(6, 2)
        for g in range(6):
            np.testing.assert_array_equal(
                group["reference"][g, 0].numpy(), normalize_image(pairs[0].left)[rows[g, 0] - 4 : rows[g, 0] + 6]
            )
    assert LineTripletDataset(_pairs(), 9, 40, 1, block_height=2, pairs_per_batch=None).pairs_per_batch == 8


def test_line_groups_accepts_one_hand_made_group():
    group = {"rows": torch.arange(3)}
    assert line_groups(group) == [group] and batch_lines([group, group]) == 6
