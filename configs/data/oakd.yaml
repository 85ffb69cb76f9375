# --data configs/data/oakd.yaml --data.root <oakd>: 12 indoor pairs of a consumer OAK-D camera (640x480 gray,
# rectified; fx 451 px, baseline 7.5 cm: 1 m is 34 px of disparity, 0.35 m is 96 px), unlabelled.
class_path: datamodules.StereoFolderDataModule
init_args:
  root: data/oakd
  left: "*_left.png"
  right: "*_right.png"
  max_disparity: 96
