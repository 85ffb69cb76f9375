# Issue 42, item 3: the fast indoor tier (`mccnn_fst_mb_fast`): configs/experiments/middlebury_only_disjoint_contrastive_dp.yaml's
# recipe (13 MiddEval3 pairs, contrastive_dp, lr 0.001 x0.1 at 0.8 of the steps, 4535 steps) with a narrower tower:
# MC-CNN fst's 5 layers and 11x11 patch at 24 maps, and an 8-map skip (a 32-value descriptor). Chosen before training, by
# speed alone, from five widths (docs/speed.md, "The fast tier"): 0.15x mccnn_fst_mb's FLOPs, its WTA map 4.2x as fast.
# Run alone: ssdm fit --config configs/experiments/middlebury_only_fast_contrastive_dp.yaml --data.root DIR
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
    init_args: {preset: middlebury, features: 24, skip_features: 8}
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
    strip_height: 11
    drop_shared: true
    lines_per_batch: 32
    block_height: 4
    pairs_per_batch: 8
