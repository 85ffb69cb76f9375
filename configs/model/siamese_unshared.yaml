# --model configs/model/siamese_unshared.yaml (a fragment of the model group)
net: siamese_unshared
preset: kitti
