"""What ssdm writes: disparity maps, masks and colour maps in the benchmarks' layouts (:mod:`.writers`),
depth and point clouds from a calibration (:mod:`.geometry`), and ``ssdm export`` of a metric's tower to ONNX
or TorchScript (:mod:`.export`)."""
