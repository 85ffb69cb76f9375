# Middlebury 2014 Motorcycle (quarter size) from scikit-image: no download needed
class_path: datamodules.MotorcycleDataModule
init_args:
  max_disparity: 64
  batches_per_epoch: 100
