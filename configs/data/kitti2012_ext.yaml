# --data configs/data/kitti2012_ext.yaml --data.root <your kitti2012 download> (the folder holding training/ and testing/)
class_path: datamodules.Kitti2012ExtDataModule
init_args:
  root: data/kitti2012
  use_test_images: false
  batches_per_epoch: 100
