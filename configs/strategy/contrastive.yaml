# CONTRASTIVE (3.3.2): best match above the second best outside the suppression radius
# --strategy configs/strategy/contrastive.yaml (or --model.strategy configs/strategy/contrastive.yaml)
class_path: ssdm_lightning.strategies.Contrastive
init_args:
  margin: 0.2
  suppression_radius: 2
