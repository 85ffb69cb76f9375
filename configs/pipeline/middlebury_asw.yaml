# DEPRECATED (2026-12-25): the preset `middlebury_asw` fails on the indoor validation pool with the shipped weights' own
# settings (docs/results.md, "Adaptive support weights and shiftable windows on the indoor pool"); this file stays a
# user's YAML like any other and loads without a warning.
# middlebury with adaptive support weights first (ssdm_lightning.pipeline.adaptive_support; not MC-CNN's):
# radius 8 (17x17), colour 0.2 in the normalised images' units, distance 17.5 px. docs/pipeline.md, "Adaptive support weights".
# MC-CNN fst post-processing for Middlebury (jzbontar/mc-cnn main.lua; aggregation off for fst;
# MC-CNN ran no left-right check on Middlebury).
# pi1 / pi2 are in MC-CNN's cost units: similarity: cosine01 maps the zoo's (cos+1)/2 to cost = -cos.
# Load with ssdm_lightning.pipeline.load_pipeline_config(path) -> PipelineConfig.
similarity: cosine01
asw: true
asw_radius: 8
asw_gamma_color: 0.2
asw_gamma_distance: 17.5
aggregation: false
cbca_l1: 0
cbca_tau1: 0.0
cbca_i1: 0
cbca_i2: 0
sgm: true
pi1: 2.3
pi2: 24.3
q1: 4.0
q2: 2.0
alpha1: 1.5
tau_so: 0.08
lr_check: false
lr_threshold: 1.1
fill_occlusions: true
fill_mismatches: true
subpixel: true
median: true
median_size: 5
bilateral: true
blur_sigma: 6.0
blur_t: 2.0
stop_after: bilateral
disparity_chunk: 16
