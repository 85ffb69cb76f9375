"""Training: the LightningModule (:mod:`.module`), checkpoints that survive a full disk or a kill
(:mod:`.checkpoint`, :mod:`.interrupts`), the learning-rate schedule (:mod:`.schedule`), progress lines
(:mod:`.progress`), the end-of-fit comparison table (:mod:`.comparison`) and the similarity logger
(:mod:`.callbacks`)."""
