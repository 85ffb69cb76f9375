"""Evaluation: error rates (:mod:`.metrics`: WTA error, bad-pixel rates, left-right consistency) and the
results tables ``ssdm test`` writes (:mod:`.report`)."""
