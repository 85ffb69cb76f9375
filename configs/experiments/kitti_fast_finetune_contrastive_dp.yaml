# Issue 42, item 3: the fast driving tier (`mccnn_fst_kitti_fast`): `mccnn_fst_mb_fast` fine-tuned on the 53 unlabelled
# driving pairs (configs/data/mixture_driving.yaml) as `mccnn_fst_kitti` was fine-tuned from `mccnn_fst_mb`: contrastive_dp,
# lr 0.0001 x0.1 at 0.8 of the steps, 1904 steps (mccnn_fst_kitti's count), D 228.
# Run alone: ssdm fit --config configs/experiments/kitti_fast_finetune_contrastive_dp.yaml --data.root DIR
seed_everything: 0
trainer:
  max_time: "00:12:00:00"
  max_steps: 1904
  val_check_interval: 1.0
  num_sanity_val_steps: 0
  log_every_n_steps: 10
model:
  net:
    class_path: zoo.MCCNNFstSkip
    init_args: {preset: middlebury, features: 24, skip_features: 8}
  preset: middlebury
  pretrained: mccnn_fst_mb_fast
  strategy: contrastive_dp
  lr: 0.0001
  lr_drop_at: 0.8
data: ../data/mixture_driving.yaml
