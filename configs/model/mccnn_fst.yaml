# --model configs/model/mccnn_fst.yaml (a fragment of the model group)
net: mccnn_fst
preset: kitti
