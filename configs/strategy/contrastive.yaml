# CONTRASTIVE (3.3.2): best match above the second best outside the suppression radius
strategy: contrastive
margin: 0.2
suppression_radius: 2
