# --model configs/model/mccnn_fst_skip.yaml (a fragment of the model group): MC-CNN fst whose descriptor
# also holds 32 maps of a 5x5 patch (read after the second conv), Middlebury preset (5 layers, 11x11)
net: mccnn_fst_skip
preset: middlebury
