# MIL (paper section 3.3.1): best reference-positive match above the best reference-negative one
strategy: mil
margin: 0.2
