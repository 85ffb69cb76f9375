# MIL (paper section 3.3.1): best reference-positive match above the best reference-negative one
# --strategy configs/strategy/mil.yaml (or --model.strategy configs/strategy/mil.yaml)
class_path: ssdm_lightning.strategies.MIL
init_args:
  margin: 0.2
