# --data configs/data/kitti2015.yaml --data.root <your kitti2015 download> (the folder holding training/ and testing/)
class_path: datamodules.Kitti2015DataModule
init_args:
  root: data/kitti2015
  use_test_images: false
  # blocks of 4 consecutive lines from 8 places a batch: as much learned per line as single lines, several
  # times the lines per second (benchmarks/learning_curves.py); block_height 1 gives single-line strips
  lines_per_batch: 32
  block_height: 4
  pairs_per_batch: 8
  batches_per_epoch: 100
