# Supervised MC-CNN fst baseline (needs ground truth): MC-CNN's KITTI offsets 1 / 4 / 10
strategy: supervised
margin: 0.2
positive_offset: 1.0
negative_low: 4.0
negative_high: 10.0
