# Every unlabelled driving pair of ../shared/data except the four labelled KITTI training pairs (45 KITTI object
# frames, 4 libelas urban pairs, the KITTI 2012 and 2015 testing pairs), each set by its weight; validated and
# tested on the labelled KITTI 2012 and 2015 training pairs, which training never sees.
#   --data configs/data/mixture_driving.yaml --data.root <folder of the datasets>
class_path: datamodules.MixtureDataModule
init_args:
  root: data
  train:
    - class_path: datamodules.StereoFolderDataModule
      init_args: {root: kitti_object, left: image_2/*.jpg, right: image_3/*.jpg, max_disparity: 228}
    - class_path: datamodules.StereoFolderDataModule
      init_args: {root: libelas_urban, left: "*_left.pgm", right: "*_right.pgm", max_disparity: 228}
    - class_path: datamodules.StereoFolderDataModule
      init_args: {root: kitti2012/testing, left: colored_0/*_10.png, right: colored_1/*_10.png, max_disparity: 228}
    - class_path: datamodules.StereoFolderDataModule
      init_args: {root: kitti2015/testing, left: image_2/*_10.png, right: image_3/*_10.png, max_disparity: 228}
  # by pairs: 45, 4, 2, 2
  weights: [45, 4, 2, 2]
  # the driving validation pool (configs/data/pool_driving.yaml): the 4 labelled KITTI training frames
  evaluate:
    - class_path: datamodules.PoolDataModule
      init_args: {pool: driving, root: ., strip_height: 9}
  drop_shared: true
