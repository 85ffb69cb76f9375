# Disjoint KITTI row (benchmarks/reproduce.py, the "unseen images" tables): MC-CNN fst (KITTI preset) trained by mil on
# every unlabelled driving pair of ../shared/data (configs/data/mixture_driving.yaml: 45 KITTI object frames, 4 libelas
# urban pairs, the KITTI 2012 / 2015 testing pairs) and tested on the four labelled KITTI 2012 / 2015 training pairs,
# which it never sees. Run alone: ssdm fit --config configs/experiments/kitti_disjoint_mil.yaml --data.root DIR
seed_everything: 0
trainer:
  max_time: "00:00:08:00"
  max_steps: 1000000
  val_check_interval: 1.0
  num_sanity_val_steps: 0
  log_every_n_steps: 10
model:
  net: mccnn_fst
  preset: kitti
  strategy: mil
  lr: 0.001
data: ../data/mixture_driving.yaml
