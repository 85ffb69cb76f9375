# MIL-CONTRASTIVE (3.3.3): both losses, each term once
strategy: mil_contrastive
margin: 0.2
suppression_radius: 2
