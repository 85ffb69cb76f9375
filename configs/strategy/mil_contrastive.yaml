# MIL-CONTRASTIVE (3.3.3): both losses, each term once
# --strategy configs/strategy/mil_contrastive.yaml (or --model.strategy configs/strategy/mil_contrastive.yaml)
class_path: ssdm_lightning.strategies.MILContrastive
init_args:
  margin: 0.2
  suppression_radius: 2
