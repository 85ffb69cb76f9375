# Issue 38, the per-pair SGBM target on tsukuba and venus: mccnn_fst_mb's recipe (configs/experiments/
# middlebury_only_disjoint_contrastive_dp.yaml: 13 MiddEval3 pairs, contrastive_dp, lr 0.001 x0.1 at 0.8 of the steps,
# 4535 steps, seed 0) with the skip read after the first conv (a 3x3 patch) instead of the second (5x5): the same
# 11x11 tower and 32 skip maps, the same FLOPs. The question, written 2026-12-25 before it trained: the errors left
# against OpenCV SGBM are at depth edges, and a census cost of a 3x3 or 5x5 window added to the network's sharpens them
# (docs/results.md, "Depth edges on tsukuba and venus"); does a smaller patch inside the descriptor do the same, and
# keep the other pool pairs? Judged by docs/selection.md rules 1-3 against mccnn_fst_mb.
# Outcome (2026-12-25, seed 0): not kept; WTA 14.09 against 13.98, after the pipeline 6.22 against 6.15 (its tuned
# settings), tsukuba and venus no nearer SGBM (docs/results.md, "A 3x3 skip for the depth edges").
# Run alone: ssdm fit --config configs/experiments/middlebury_only_skip3x3_contrastive_dp.yaml --data.root DIR
# Run alone: ssdm fit --config configs/experiments/middlebury_only_9x9_contrastive_dp.yaml --data.root DIR
seed_everything: 0
trainer:
  max_time: "00:12:00:00"
  max_steps: 4535
  val_check_interval: 1.0
  num_sanity_val_steps: 0
  log_every_n_steps: 10
model:
  net:
    class_path: zoo.MCCNNFstSkip
    init_args: {preset: middlebury, skip_layer: 1}
  preset: middlebury
  strategy: contrastive_dp
  lr: 0.001
  lr_drop_at: 0.8
data:
  class_path: datamodules.MixtureDataModule
  init_args:
    root: data
    train:
      - class_path: datamodules.MiddleburyDataModule
        init_args: {root: middlebury, resolution: Q, families: [middeval3], max_disparity: 96}
    evaluate:
      - class_path: datamodules.MiddleburyDataModule
        init_args: {root: middlebury/v2, families: ["2001"]}
      - class_path: datamodules.MotorcycleDataModule
    strip_height: 9
    drop_shared: true
    lines_per_batch: 32
    block_height: 4
    pairs_per_batch: 8
