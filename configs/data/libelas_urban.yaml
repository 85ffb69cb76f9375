# --data configs/data/libelas_urban.yaml --data.root <libelas_urban>: the 4 gray urban driving pairs shipped with
# libelas (1344x391 PGM), unlabelled; a KITTI-like disparity range.
class_path: datamodules.StereoFolderDataModule
init_args:
  root: data/libelas_urban
  left: "*_left.pgm"
  right: "*_right.pgm"
  max_disparity: 228
