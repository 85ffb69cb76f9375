"""The dataset x strategy grid of ``configs/experiments/``, generated from two templates.

    python benchmarks/experiments.py            # says which files differ from the grid (exit 1 if any)
    python benchmarks/experiments.py --write    # writes them

The rows of the paper's tables differ only in their dataset and their strategy; writing each out by hand let
them drift apart. The one-off rows (``middlebury_*``, ``eth3d_*``) stay hand-written beside them, and
``tests/cli/test_cli_logs_and_configs.py`` fails when a generated file no longer matches its template.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

EXPERIMENTS = Path(__file__).resolve().parents[1] / "configs" / "experiments"

STRATEGIES = ("mil", "contrastive", "mil_contrastive", "contrastive_dp")

# what every row shares: the budget (reproduce.py's --minutes overrides max_time), the network and the lr
RUN = """\
seed_everything: 0
trainer:
  max_time: "00:00:{minutes:02d}:00"
  max_steps: {max_steps}
  val_check_interval: 1.0
  num_sanity_val_steps: 0
  log_every_n_steps: 10
model:
  net: mccnn_fst
  preset: kitti
  strategy: {strategy}
  lr: 0.001
"""

TRANSDUCTIVE = """\
# One row of the results tables (benchmarks/reproduce.py): MC-CNN fst (KITTI preset) trained by {strategy} on
# {title} as ../shared/data holds it (its 2 training pairs: the same images for every strategy and the supervised baseline), WTA error on
# the training pairs with GT. Run alone: ssdm fit --config configs/experiments/{row}.yaml --data.root DIR
{run}data:
  class_path: datamodules.{datamodule}
  init_args:
    root: data/{dataset}
    use_test_images: false
    # blocks of 4 consecutive lines from 8 places a batch (benchmarks/learning_curves.py: as much per line as
    # single lines, 6x the lines per second with bf16 on an AMX CPU)
    lines_per_batch: 32
    block_height: 4
    pairs_per_batch: 8
    batches_per_epoch: 1000
    seed: 0
"""

DISJOINT = """\
# Disjoint KITTI row (benchmarks/reproduce.py, the "unseen images" tables): MC-CNN fst (KITTI preset) trained by {strategy} on
# every unlabelled driving pair of ../shared/data (configs/data/mixture_driving.yaml: 45 KITTI object frames, 4 libelas
# urban pairs, the KITTI 2012 / 2015 testing pairs) and tested on the four labelled KITTI 2012 / 2015 training pairs,
# which it never sees. Run alone: ssdm fit --config configs/experiments/{row}.yaml --data.root DIR
{run}data: ../data/mixture_driving.yaml
"""

KITTI = {"kitti2012": ("KITTI 2012", "Kitti2012DataModule"), "kitti2015": ("KITTI 2015", "Kitti2015DataModule")}


def grid() -> dict[str, str]:
    """File name -> content of every generated experiment."""
    files = {}
    for dataset, (title, datamodule) in KITTI.items():
        for strategy in STRATEGIES + ("supervised",):
            row = f"{dataset}_{strategy}"
            run = RUN.format(minutes=4, max_steps=100000, strategy=strategy)
            files[f"{row}.yaml"] = TRANSDUCTIVE.format(
                strategy=strategy, title=title, row=row, dataset=dataset, datamodule=datamodule, run=run
            )
    for strategy in STRATEGIES:
        row = f"kitti_disjoint_{strategy}"
        run = RUN.format(minutes=8, max_steps=1000000, strategy=strategy)
        files[f"{row}.yaml"] = DISJOINT.format(strategy=strategy, row=row, run=run)
    return files


def stale(folder: Path = EXPERIMENTS) -> list[str]:
    """The generated files that are missing from ``folder`` or differ from their template."""
    return [
        name for name, text in grid().items() if not (folder / name).is_file() or (folder / name).read_text() != text
    ]


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--write", action="store_true", help="write the generated files into configs/experiments")
    args = parser.parse_args(argv)
    if args.write:
        for name, text in grid().items():
            (EXPERIMENTS / name).write_text(text)
        print(f"experiments.py: wrote {len(grid())} files into {EXPERIMENTS}")
        return 0
    differ = stale()
    for name in differ:
        print(f"experiments.py: {EXPERIMENTS / name} differs from its template (--write regenerates it)")
    return 1 if differ else 0


if __name__ == "__main__":
    sys.exit(main())
