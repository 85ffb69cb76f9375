# Synthetic random-texture pairs with exact GT: a data-free smoke test
class_path: datamodules.SyntheticDataModule
init_args:
  height: 48
  width: 96
  num_pairs: 2
  max_disparity: 16
