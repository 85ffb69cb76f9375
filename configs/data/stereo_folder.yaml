# Your own rig: any folder of rectified pairs. Globs are relative to root; GT is optional.
class_path: datamodules.StereoFolderDataModule
init_args:
  root: data/my_rig
  left: "*/im0.png"
  right: "*/im1.png"
  disparity: null
  nonocc_mask: null
  max_disparity: 128
