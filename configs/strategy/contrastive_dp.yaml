# CONTRASTIVE-DP (3.3.4): matches from the maximum-mean monotone path; occlusion runs left out
# --strategy configs/strategy/contrastive_dp.yaml (or --model.strategy configs/strategy/contrastive_dp.yaml)
class_path: ssdm_lightning.strategies.ContrastiveDP
init_args:
  margin: 0.2
  suppression_radius: 2
  occlusion_length: 1
  backend: auto
