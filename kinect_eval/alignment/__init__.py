"""Putting recordings in one time and space: resampling and clock-offset estimation
(:mod:`.timealign`), the offsets' trust rule (:mod:`.clocks`), camera-to-camera calibration by
weighted Procrustes (:mod:`.calibration`, the paper's eq. 14-17) and multi-camera groups
(:mod:`.multicam`)."""
