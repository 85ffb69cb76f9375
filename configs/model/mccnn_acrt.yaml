# --model configs/model/mccnn_acrt.yaml (a fragment of the model group)
net: mccnn_acrt
preset: kitti
