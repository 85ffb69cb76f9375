# --data configs/data/middlebury.yaml --data.root <your Middlebury folder> (MiddEval3, 2014, 2005/2006 or 2001 scenes)
class_path: datamodules.MiddleburyDataModule
init_args:
  root: data/middlebury
  resolution: H
  # blocks of 4 consecutive lines from 8 places a batch: as much learned per line as single lines, several
  # times the lines per second (benchmarks/learning_curves.py); block_height 1 gives single-line strips
  lines_per_batch: 32
  block_height: 4
  pairs_per_batch: 8
  batches_per_epoch: 100
