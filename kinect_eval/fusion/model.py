"""Reading a human model table (``protocols/models/<name>.toml``)."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

from kinect_eval.fusion.kinematics import HumanModel, build_model, split_side_lengths
from kinect_eval.io.resources import read_toml, resolve_data_file

__all__ = ["load_model"]


def load_model(name_or_path: str | Path = "colombel2020_human",
               side_lengths: Sequence[str] = ()) -> HumanModel:
    """Read a human model table (shipped name or path) and build the pinocchio model
    (:func:`kinect_eval.fusion.kinematics.build_model`).

    side_lengths : symmetric lengths of the table to estimate per side (each becomes
        ``<name>_r`` and ``<name>_l``, :func:`kinect_eval.fusion.kinematics.split_side_lengths`);
        a fusion run passes its ``[fusion] side_lengths`` (:class:`FusionConfig`).
    """
    path = resolve_data_file("models", name_or_path)
    table = read_toml(path)
    if side_lengths:
        table = split_side_lengths(table, tuple(side_lengths), source=str(path))
    return build_model(table, source=str(path))
