# MC-CNN fst, Middlebury preset: 5 layers, 11x11 patches
net: mccnn_fst
preset: middlebury
