# Disjoint Middlebury row (benchmarks/reproduce.py): MC-CNN fst with a 5x5 skip descriptor (mccnn_fst_skip;
# Middlebury preset, 5 layers, 11x11; 2026-12-18 it beat plain mccnn_fst at equal time, 60 min) trained by
# contrastive_dp on unlabelled indoor pairs (configs/data/mixture_indoor.yaml: MiddEval3 trainingQ, ETH3D two-view,
# the OAK-D camera) and tested on tsukuba, venus and Motorcycle, which it never sees.
# Run alone: ssdm fit --config configs/experiments/middlebury_disjoint_contrastive_dp.yaml --data.root DIR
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
data: ../data/mixture_indoor.yaml
