# The indoor validation pool (datamodules/pools.py): 11 labelled Middlebury pairs (2001 tsukuba, venus; 2014
# Motorcycle at quarter size; 2006 Baby1-3, Bowling1-2, Flowerpots, Monopoly at third size; 2005 Dolls at half
# size), scored on non-occluded and on every GT pixel. What ssdm's indoor weights and settings are chosen on.
#   ssdm test --model.pretrained mccnn_fst_mb --data pool_indoor --data.root <folder of the datasets>
class_path: datamodules.PoolDataModule
init_args:
  pool: indoor
  root: data
