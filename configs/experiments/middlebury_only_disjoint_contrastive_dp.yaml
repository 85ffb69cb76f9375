# Issue 38, step 3: the disjoint Middlebury row trained on Middlebury pairs alone (MiddEval3 trainingQ, 13 pairs
# once Motorcycle and MotorcycleE, pool images, are left out), against configs/experiments/
# middlebury_disjoint_contrastive_dp.yaml's 52-pair mixture with ETH3D and the OAK-D camera: same network, strategy,
# learning rate and drop, same number of steps (equal CPU time).
# Run alone: ssdm fit --config configs/experiments/middlebury_only_disjoint_contrastive_dp.yaml --data.root DIR
seed_everything: 0
trainer:
  max_time: "00:00:08:00"
  max_steps: 1000000
  val_check_interval: 1.0
  num_sanity_val_steps: 0
  log_every_n_steps: 10
model:
  net: mccnn_fst_skip
  preset: middlebury
  strategy: contrastive_dp
  lr: 0.001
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
