# Issue 38, the per-pair SGBM target on tsukuba and venus: mccnn_fst_mb's recipe (configs/experiments/
# middlebury_only_disjoint_contrastive_dp.yaml: 13 MiddEval3 pairs, contrastive_dp, lr 0.001 x0.1 at 0.8 of the steps,
# 4535 steps, seed 0) with a 9x9 patch: MC-CNN fst's 4 conv layers of 64 maps and the same 32-map 5x5 skip. The
# question, written 2026-12-25 before it trained: does a smaller patch close the gap to OpenCV SGBM at the depth edges
# of tsukuba and venus without costing the other pool pairs? Judged by docs/selection.md rules 1-3 against mccnn_fst_mb.
# Outcome (2026-12-25, seed 0): not kept; WTA worse on every pool pair, tsukuba nearer SGBM, venus further
# (docs/results.md, "A 9x9 indoor network for tsukuba and venus").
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
    init_args: {preset: middlebury, num_layers: 4}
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
