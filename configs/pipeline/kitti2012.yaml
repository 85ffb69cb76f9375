# MC-CNN fst post-processing for KITTI 2012 (jzbontar/mc-cnn main.lua; aggregation off for fst).
# pi1 / pi2 are in MC-CNN's cost units: similarity: cosine01 maps the zoo's (cos+1)/2 to cost = -cos.
# Load with ssdm_lightning.pipeline.load_pipeline_config(path) -> PipelineConfig.
similarity: cosine01
aggregation: false
cbca_l1: 0
cbca_tau1: 0.0
cbca_i1: 0
cbca_i2: 0
sgm: true
pi1: 4.0
pi2: 55.72
q1: 3.0
q2: 2.5
alpha1: 1.5
tau_so: 0.02
lr_check: true
lr_threshold: 1.1
fill_occlusions: true
fill_mismatches: true
subpixel: true
median: true
median_size: 5
bilateral: true
blur_sigma: 7.74
blur_t: 5.0
stop_after: bilateral
disparity_chunk: 16
