# Supervised MC-CNN fst baseline (needs ground truth): MC-CNN's KITTI offsets 1 / 4 / 10
# --strategy configs/strategy/supervised.yaml (or --model.strategy configs/strategy/supervised.yaml)
class_path: ssdm_lightning.strategies.Supervised
init_args:
  positive_offset: 1.0
  negative_low: 4.0
  negative_high: 10.0
  margin: 0.2
