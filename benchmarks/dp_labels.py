"""How right are CONTRASTIVE-DP's training labels? The kept matches of the maximum-mean path, found with a
trained metric on whole test pairs, against their ground truth, near depth edges and elsewhere.

    SSDM_DATA_ROOT=../shared/data python benchmarks/dp_labels.py \\
        --config configs/experiments/middlebury_disjoint_contrastive_dp.yaml --weights pretrained:mccnn_fst_mb

For every test pair of ``--config`` (a mixture with ``evaluate`` members, as in ``disjoint.py``) each image
row is one line: the metric's banded similarity, its max-mean path, the path's kept matches (occluded
segments dropped, ``t_occ`` 1). A label is wrong when it is off the ground truth by more than 3 px, on the
non-occluded GT pixels. The table gives the labels' error within 5 px of a GT depth edge
(:func:`~ssdm_lightning.evaluation.metrics.discontinuity_band`) and elsewhere, beside the metric's own WTA error on the
same pixels, and what ``ContrastiveDP(edge_radius, edge_jump)`` would drop
(:func:`~ssdm_lightning.strategies.contrastive_dp.foreground_edge_rows`): its share of the kept labels, their
error, the share of all wrong labels it removes and the error of the labels left. Writes ``dp_labels.json``
and ``dp_labels.md`` into a new folder of ``--out``.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
from disjoint import add_experiment_arguments, experiment_datamodule, load_metric, pair_inputs, write_result  # noqa: E402


def label_rows(metric, pair, edge_radius: int, edge_jump: int) -> dict:
    """Per-pixel path labels of one loaded pair and the counts of the table (percentages)."""
    from ssdm_lightning.evaluation.metrics import wta_disparity
    from ssdm_lightning.strategies.contrastive_dp import foreground_edge_rows, occluded_cells
    from ssdm_lightning.strategies.dp import max_mean_path, path_rows

    gt, mask, band, left, right = pair_inputs(pair)
    with torch.inference_mode():
        volume = metric.cost_volume(left, right, pair.max_disparity)
    wta = wta_disparity(volume)[0].numpy()
    lines = volume[0].permute(1, 2, 0).contiguous().float()  # (H, W, D+1): every image row is a line
    path = max_mean_path(lines)
    kept = path & ~occluded_cells(path, 1)
    labelled = kept.any(dim=2)
    label = kept.float().argmax(dim=2).numpy().astype(np.float32)
    dropped = (foreground_edge_rows(path_rows(path)[0], edge_radius, edge_jump) & labelled).numpy()
    labelled = labelled.numpy() & mask
    wrong = labelled & (np.abs(label - gt) > 3.0)
    wta_wrong = mask & (np.abs(wta - gt) > 3.0)

    def share(part, whole) -> float:
        return 100.0 * float(part.sum()) / max(int(whole.sum()), 1)

    return {
        "band": share(band & mask, mask),
        "labelled": share(labelled, mask),
        "labels_edges": share(wrong & band, labelled & band),
        "wta_edges": share(wta_wrong & labelled & band, labelled & band),
        "labels_rest": share(wrong & ~band, labelled & ~band),
        "wta_rest": share(wta_wrong & labelled & ~band, labelled & ~band),
        "dropped": share(dropped & labelled, labelled),
        "dropped_error": share(wrong & dropped, labelled & dropped),
        "wrong_removed": share(wrong & dropped, wrong),
        "labels_before": share(wrong, labelled),
        "labels_after": share(wrong & ~dropped, labelled & ~dropped),
    }


COLUMNS = [
    ("band", "GT edge band, % of the mask"),
    ("labelled", "pixels with a kept label, %"),
    ("labels_edges", "label error: edges"),
    ("wta_edges", "WTA error there"),
    ("labels_rest", "label error: rest"),
    ("wta_rest", "WTA error there"),
    ("dropped", "edge rule: % of labels dropped"),
    ("dropped_error", "their error"),
    ("wrong_removed", "% of wrong labels removed"),
    ("labels_before", "label error before"),
    ("labels_after", "after"),
]


def table(result: dict) -> str:
    lines = [
        f"**{result['title']}**",
        "",
        f"Edge rule: edge_radius {result['edge_radius']}, edge_jump {result['edge_jump']}. "
        "Errors are bad-3 % of the labelled non-occluded GT pixels.",
        "",
        "| pair | " + " | ".join(head for _, head in COLUMNS) + " |",
        "|---" * (len(COLUMNS) + 1) + "|",
    ]
    for name, row in result["pairs"].items():
        lines.append(f"| {name} | " + " | ".join(f"{row[key]:.1f}" for key, _ in COLUMNS) + " |")
    return "\n".join(lines) + "\n"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    add_experiment_arguments(parser)
    parser.add_argument("--edge-radius", type=int, default=5)
    parser.add_argument("--edge-jump", type=int, default=2)
    parser.add_argument("--out", type=Path, default=Path("runs/dp_labels"))
    args = parser.parse_args()
    datamodule = experiment_datamodule(args.config, args.data_root, "dp_labels.py", ("test",))
    metric = load_metric(args.weights)
    pairs = {}
    for pair in datamodule.pairs("test"):
        pair = pair.load()
        pairs[pair.name] = label_rows(metric, pair, args.edge_radius, args.edge_jump)
        print(f"  {pair.name}: " + ", ".join(f"{k} {v:.1f}" for k, v in pairs[pair.name].items()), flush=True)
    result = {
        "title": f"CONTRASTIVE-DP labels of {args.weights} on the test pairs of {Path(args.config).stem}",
        "config": args.config,
        "weights": args.weights,
        "edge_radius": args.edge_radius,
        "edge_jump": args.edge_jump,
        "pairs": pairs,
    }
    write_result(result, table(result), args.out, "dp_labels")


if __name__ == "__main__":
    main()
