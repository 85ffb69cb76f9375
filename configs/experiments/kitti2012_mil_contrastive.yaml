# One row of the results tables (benchmarks/reproduce.py): MC-CNN fst (KITTI preset) trained by mil_contrastive on
# KITTI 2012 as ../shared/data holds it (its 2 training pairs: the same images for every strategy and the supervised baseline), WTA error on
# the training pairs with GT. Run alone: ssdm fit --config configs/experiments/kitti2012_mil_contrastive.yaml --data.root DIR
seed_everything: 0
trainer:
  max_time: "00:00:04:00"
  max_steps: 100000
  val_check_interval: 1.0
  num_sanity_val_steps: 0
  log_every_n_steps: 10
model:
  net: mccnn_fst
  preset: kitti
  strategy: mil_contrastive
  lr: 0.001
data:
  class_path: datamodules.Kitti2012DataModule
  init_args:
    root: data/kitti2012
    use_test_images: false
    # blocks of 4 consecutive lines from 8 places a batch (benchmarks/learning_curves.py: as much per line as
    # single lines, 6x the lines per second with bf16 on an AMX CPU)
    lines_per_batch: 32
    block_height: 4
    pairs_per_batch: 8
    batches_per_epoch: 1000
    seed: 0
