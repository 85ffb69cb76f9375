"""benchmarks/dp_labels.py on a generated two-layer pair: its shares add up and the edge rule drops labels."""

from __future__ import annotations

from pathlib import Path

import pytest

import zoo
from datamodules.synthetic import make_synthetic_pair

SCRIPT = Path(__file__).resolve().parents[2] / "benchmarks" / "dp_labels.py"


@pytest.fixture(scope="module")
def dp_labels(load_script):
    return load_script(SCRIPT)


def test_label_rows_on_a_generated_pair(dp_labels):
    pair = make_synthetic_pair(40, 96, 12, seed=3)
    metric = zoo.get_model("ad", preset="kitti")
    plain = dp_labels.label_rows(metric, pair, edge_radius=0, edge_jump=2)
    edged = dp_labels.label_rows(metric, pair, edge_radius=5, edge_jump=2)
    assert set(plain) == {key for key, _ in dp_labels.COLUMNS}
    assert all(0.0 <= value <= 100.0 for value in [*plain.values(), *edged.values()])
    # with no edge rule nothing is dropped; the labels themselves do not depend on the rule
    assert plain["dropped"] == 0.0 and plain["labels_after"] == plain["labels_before"]
    for key in ("band", "labelled", "labels_edges", "labels_rest", "labels_before"):
        assert edged[key] == plain[key]
    # the scene has a nearer rectangle: its left and right edges are depth jumps of the path
    assert plain["band"] > 0 and plain["labelled"] > 50
    assert edged["dropped"] > 0
    text = dp_labels.table({"title": "t", "edge_radius": 5, "edge_jump": 2, "pairs": {"synthetic": edged}})
    assert text.count("| synthetic |") == 1
