# --data configs/data/middlebury.yaml --data.root <your Middlebury folder> (MiddEval3, 2014, 2005/2006 or 2001 scenes)
class_path: datamodules.MiddleburyDataModule
init_args:
  root: data/middlebury
  resolution: H
  batches_per_epoch: 100
