# Cross-dataset row (benchmarks/reproduce.py, Table 4): MC-CNN fst (Middlebury preset, 5 layers, 11x11) trained
# by contrastive_dp on the 27 ETH3D two-view training pairs (gray, no GT in ../shared/data), tested on
# Middlebury and KITTI, none of whose images it has seen. Run alone:
# ssdm fit --config configs/experiments/eth3d_contrastive_dp.yaml --data.root DIR/eth3d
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
  class_path: datamodules.StereoFolderDataModule
  init_args:
    root: data/eth3d
    left: two_view_training/*/im0.png
    right: two_view_training/*/im1.png
    # ETH3D two-view disparities stay below 64 at these sizes (the benchmark's own range)
    max_disparity: 64
    # blocks of 4 consecutive lines from 8 places a batch (benchmarks/learning_curves.py)
    lines_per_batch: 32
    block_height: 4
    pairs_per_batch: 8
    batches_per_epoch: 1000
    seed: 0
