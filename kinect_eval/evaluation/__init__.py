"""Scores against the reference: per-frame errors and the paper's Tables 2-3
(:mod:`.evaluate`), the reproduced cells beside the published ones (:mod:`.comparison`, with
the published numbers' parser :mod:`.published`), the statistics of a cohort
(:mod:`.cohort_stats`, :mod:`.cohort`) and the robustness matrix's tables
(:mod:`.robustness`). Pure functions on arrays and tables: nothing here reads or writes a
file but :mod:`.published`, which reads the shipped published numbers."""
