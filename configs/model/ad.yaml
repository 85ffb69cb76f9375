# --model configs/model/ad.yaml (a fragment of the model group)
net: ad
preset: kitti
