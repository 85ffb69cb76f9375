# Middlebury 2014 Motorcycle (quarter size) from scikit-image: no download needed
class_path: datamodules.MotorcycleDataModule
init_args:
  max_disparity: 64
  # blocks of 4 consecutive lines from 8 places a batch: as much learned per line as single lines, several
  # times the lines per second (benchmarks/learning_curves.py); block_height 1 gives single-line strips
  lines_per_batch: 32
  block_height: 4
  pairs_per_batch: 8
  batches_per_epoch: 100
