# The demo: MC-CNN fst (KITTI preset, 4 layers, 9x9) trained by CONTRASTIVE-DP on the lines of the
# Middlebury 2014 Motorcycle pair shipped in scikit-image, without its ground truth; evaluated on the
# whole pair (WTA error over the pixels with finite GT). About 2 minutes on a 2-core CPU.
#   ssdm fit --config configs/demo.yaml
#   ssdm test --config configs/demo.yaml --ckpt_path <run folder>/checkpoints/last.ckpt
seed_everything: 0
trainer:
  max_steps: 150
  val_check_interval: 75
  check_val_every_n_epoch: null
  num_sanity_val_steps: 0
  log_every_n_steps: 10
model:
  net: mccnn_fst
  preset: kitti
  strategy:
    class_path: ssdm_lightning.strategies.ContrastiveDP
    init_args:
      margin: 0.2
      suppression_radius: 2
      occlusion_length: 1
  # the paper's 1e-4 needs GPU-days; 1e-3 learns within the demo's few minutes
  lr: 0.001
similarity_logger:
  every_n_steps: 50
data:
  class_path: datamodules.MotorcycleDataModule
  init_args:
    batches_per_epoch: 150
    max_disparity: 64
    seed: 0
