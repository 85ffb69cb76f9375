# --model configs/model/l2_embedding.yaml (a fragment of the model group)
net: l2_embedding
preset: kitti
