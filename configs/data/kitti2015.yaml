# --data configs/data/kitti2015.yaml --data.root <your kitti2015 download> (the folder holding training/ and testing/)
class_path: datamodules.Kitti2015DataModule
init_args:
  root: data/kitti2015
  use_test_images: false
  batches_per_epoch: 100
