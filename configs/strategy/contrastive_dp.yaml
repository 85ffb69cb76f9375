# CONTRASTIVE-DP (3.3.4): matches from the maximum-mean monotone path; occlusion runs left out
strategy: contrastive_dp
margin: 0.2
suppression_radius: 2
occlusion_length: 1
