# Unlabelled indoor pairs of ../shared/data: MiddEval3 trainingQ (15), ETH3D two-view (27) and the OAK-D camera (12);
# validated and tested on the indoor validation pool (11 labelled Middlebury pairs), which training never sees.
#   --data configs/data/mixture_indoor.yaml --data.root <folder of the datasets>
class_path: datamodules.MixtureDataModule
init_args:
  root: data
  train:
    - class_path: datamodules.MiddleburyDataModule
      init_args: {root: middlebury, resolution: Q, families: [middeval3], max_disparity: 96}
    - class_path: datamodules.StereoFolderDataModule
      init_args: {root: eth3d, left: two_view_training/*/im0.png, right: two_view_training/*/im1.png, max_disparity: 64}
    - class_path: datamodules.StereoFolderDataModule
      init_args: {root: oakd, left: "*_left.png", right: "*_right.png", max_disparity: 96}
  weights: [15, 27, 12]
  # the indoor validation pool (configs/data/pool_indoor.yaml): 11 labelled Middlebury pairs
  evaluate:
    - class_path: datamodules.PoolDataModule
      init_args: {pool: indoor, root: .}
  strip_height: 11
  # MiddEval3 trainingQ holds Motorcycle, a pool image: training leaves it out (and says so)
  drop_shared: true
