"""Figures (matplotlib, Agg): fields and contraction maps (``fields``), conditional skills
(``conditional``) and safety regions (``safety``)."""
