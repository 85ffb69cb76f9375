# --model configs/model/census.yaml (a fragment of the model group)
net: census
preset: kitti
