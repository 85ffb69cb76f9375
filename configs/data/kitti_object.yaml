# --data configs/data/kitti_object.yaml --data.root <kitti_object>: KITTI object-benchmark stereo frames (left image_2,
# right image_3, JPEG as shipped in ../shared/data), unlabelled; KITTI's disparity range.
class_path: datamodules.StereoFolderDataModule
init_args:
  root: data/kitti_object
  left: image_2/*.jpg
  right: image_3/*.jpg
  max_disparity: 228
