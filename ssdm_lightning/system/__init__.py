"""The machine: CPU model and flags, the precision that pays on it, freed-memory behaviour
(:mod:`.hardware`) and the compiled backends' threads (:mod:`.accelerator`)."""
