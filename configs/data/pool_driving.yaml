# The driving validation pool (datamodules/pools.py): the 4 labelled KITTI 2012 / 2015 training frames, scored on
# non-occluded (where a mask exists) and on every GT pixel. What ssdm's driving weights and settings are chosen on.
#   ssdm test --model.pretrained mccnn_fst_kitti --data pool_driving --data.root <folder of the datasets>
class_path: datamodules.PoolDataModule
init_args:
  pool: driving
  root: data
  strip_height: 9
