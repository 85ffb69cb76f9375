# Cross-dataset row (benchmarks/reproduce.py, Table 4): MC-CNN fst (Middlebury preset, 5 layers, 11x11) trained
# by contrastive_dp on every Middlebury pair under root (2001 v2 with GT, MiddEval3 trainingQ without), tested
# on KITTI. Run alone: ssdm fit --config configs/experiments/middlebury_contrastive_dp.yaml --data.root DIR
seed_everything: 0
trainer:
  max_time: "00:00:04:00"
  max_steps: 100000
  val_check_interval: 1.0
  num_sanity_val_steps: 0
  log_every_n_steps: 10
model:
  net: mccnn_fst
  preset: middlebury
  strategy: contrastive_dp
  lr: 0.001
data:
  class_path: datamodules.MiddleburyDataModule
  init_args:
    root: data/middlebury
    resolution: Q
    # one range for every pair: this copy of MiddEval3 trainingQ has no calib.txt. The quarter-size ndisp of
    # Playroom (82) and Pipes (75) exceed 64; 96 beat 64 on every test set in a 10-minute A/B and in the
    # 60-minute run behind mccnn_fst_mb (Jadeplant 160 and Vintage 190 stay above it).
    max_disparity: 96
    # blocks of 4 consecutive lines from 8 places a batch (benchmarks/learning_curves.py)
    lines_per_batch: 32
    block_height: 4
    pairs_per_batch: 8
    batches_per_epoch: 1000
    seed: 0
