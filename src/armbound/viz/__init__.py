"""Figures (:mod:`.plots`, matplotlib) and the meshcat replay (:mod:`.viewer`)."""
