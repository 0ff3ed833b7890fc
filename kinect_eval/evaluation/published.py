"""Published numbers of a paper (``protocols/published/<name>.toml``), for comparison.

The file holds, per sensor model (``kinect2``, ``azure_kinect``):

- ``table2.<model>.<column>``: joint -> ``[mean_mm, sd_mm]`` of the joint-centre error, columns
  ``raw_0``, ``raw_m80``, ``raw_p80``, ``fusion_H``, ``fusion_noH``; joints are the canonical
  :data:`~kinect_eval.joints.RETAINED_JOINTS` plus ``total``;
- ``table3.<model>.<column>``: segment -> ``[mean_mm, sd_mm]`` of the absolute segment-length
  error, columns ``raw`` (pooled over placements), ``fusion_H``, ``fusion_noH``;
- ``improvements.<model>.<variant>``: ``m80`` / ``p80`` -> percent improvement of the fused
  total over the raw side camera at -80° / +80°.

A cell the paper lost is simply absent: lookups return ``None`` for it, never a guess.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from types import MappingProxyType
from typing import Any

from kinect_eval.errors import InputFileError
from kinect_eval.io.resources import read_toml, resolve_data_file
from kinect_eval.joints import RETAINED_JOINTS, SEGMENTS, SENSOR_MODELS

__all__ = ["Cell", "Published", "SIDES", "TABLE2_COLUMNS", "TABLE2_ROWS", "TABLE3_COLUMNS",
    "TABLE3_ROWS", "load_published", "parse_published", "placement_column", "side_key"]

Cell = tuple[float, float]

TABLE2_COLUMNS: tuple[str, ...] = ("raw_0", "raw_m80", "raw_p80", "fusion_H", "fusion_noH")
TABLE3_COLUMNS: tuple[str, ...] = ("raw", "fusion_H", "fusion_noH")
TABLE2_ROWS: tuple[str, ...] = (*RETAINED_JOINTS, "total")
TABLE3_ROWS: tuple[str, ...] = (*SEGMENTS, "total")
SIDES: tuple[str, ...] = ("m80", "p80")


def placement_column(placement_deg: float) -> str:
    """Column of a raw placement: ``0 -> "raw_0"``, ``-80 -> "raw_m80"``, ``80 -> "raw_p80"``."""
    p = round(float(placement_deg))
    if p == 0:
        return "raw_0"
    return f"raw_{'m' if p < 0 else 'p'}{abs(p)}"


def side_key(placement_deg: float) -> str:
    """Improvement key of a side placement: ``-80 -> "m80"``, ``80 -> "p80"``."""
    return placement_column(placement_deg).removeprefix("raw_")


@dataclass(frozen=True)
class Published:
    """One paper's published Tables 2 and 3 and improvements (millimetres, percent).

    ``t2[model][column][joint] = (mean_mm, sd_mm)``; ``t3`` likewise by segment;
    ``impr[model][variant][side] = percent``.
    """

    name: str
    citation: str
    t2: Mapping[str, Mapping[str, Mapping[str, Cell]]]
    t3: Mapping[str, Mapping[str, Mapping[str, Cell]]]
    impr: Mapping[str, Mapping[str, Mapping[str, float]]]
    notes: Mapping[str, Any] = field(default_factory=dict)

    def table2(self, model: str, column: str, joint: str) -> Cell | None:
        """Published joint error ``(mean_mm, sd_mm)``, or None when the paper lost the cell."""
        return self.t2.get(model, {}).get(column, {}).get(joint)

    def table3(self, model: str, column: str, segment: str) -> Cell | None:
        """Published segment-length error ``(mean_mm, sd_mm)``, or None when absent."""
        return self.t3.get(model, {}).get(column, {}).get(segment)

    def improvement(self, model: str, variant: str, side: str) -> float | None:
        """Published improvement in percent (``side`` = ``"m80"`` or ``"p80"``), or None."""
        return self.impr.get(model, {}).get(variant, {}).get(side)

    def table2_columns(self, model: str) -> tuple[str, ...]:
        return tuple(self.t2.get(model, {}))

    def table3_columns(self, model: str) -> tuple[str, ...]:
        return tuple(self.t3.get(model, {}))

    @property
    def sensor_models(self) -> tuple[str, ...]:
        return tuple(m for m in SENSOR_MODELS if m in self.t2 or m in self.t3)


def _cells(
    path: Path, where: str, raw: Any, rows: tuple[str, ...]
) -> MappingProxyType[str, Cell]:
    if not isinstance(raw, dict):
        raise InputFileError(path, f"[{where}] is not a table")
    out: dict[str, Cell] = {}
    for key, value in raw.items():
        if key not in rows:
            raise InputFileError(path, f"[{where}] unknown row {key!r}")
        if (
            not isinstance(value, list)
            or len(value) != 2
            or not all(isinstance(v, int | float) and not isinstance(v, bool) for v in value)
            or value[0] < 0
            or value[1] < 0
        ):
            raise InputFileError(path, f"[{where}] {key} must be [mean_mm, sd_mm] >= 0")
        out[key] = (float(value[0]), float(value[1]))
    return MappingProxyType(out)


def _table(
    path: Path, d: dict[str, Any], key: str, columns: tuple[str, ...], rows: tuple[str, ...]
) -> MappingProxyType[str, Mapping[str, Mapping[str, Cell]]]:
    tab = d.get(key, {})
    if not isinstance(tab, dict):
        raise InputFileError(path, f"[{key}] is not a table")
    out: dict[str, Mapping[str, Mapping[str, Cell]]] = {}
    for model, cols in tab.items():
        if model not in SENSOR_MODELS:
            raise InputFileError(path, f"[{key}] unknown sensor model {model!r}")
        if not isinstance(cols, dict):
            raise InputFileError(path, f"[{key}.{model}] is not a table")
        per: dict[str, Mapping[str, Cell]] = {}
        for col, cells in cols.items():
            if col not in columns:
                raise InputFileError(
                    path, f"[{key}.{model}] unknown column {col!r} (expected {', '.join(columns)})"
                )
            per[col] = _cells(path, f"{key}.{model}.{col}", cells, rows)
        out[model] = MappingProxyType(per)
    return MappingProxyType(out)


def parse_published(path: str | Path, d: dict[str, Any]) -> Published:
    """Validate the parsed TOML ``d`` of ``path`` into :class:`Published`."""
    p = Path(path)
    t2 = _table(p, d, "table2", TABLE2_COLUMNS, TABLE2_ROWS)
    t3 = _table(p, d, "table3", TABLE3_COLUMNS, TABLE3_ROWS)
    impr: dict[str, Mapping[str, Mapping[str, float]]] = {}
    for model, variants in d.get("improvements", {}).items():
        if model not in SENSOR_MODELS or not isinstance(variants, dict):
            raise InputFileError(p, f"[improvements] bad sensor model entry {model!r}")
        per: dict[str, Mapping[str, float]] = {}
        for variant, sides in variants.items():
            if not isinstance(sides, dict) or not set(sides) <= set(SIDES):
                raise InputFileError(p, f"[improvements.{model}.{variant}] keys must be m80, p80")
            vals: dict[str, float] = {}
            for s, v in sides.items():
                if not isinstance(v, int | float) or isinstance(v, bool):
                    raise InputFileError(p, f"[improvements.{model}.{variant}] {s} not a number")
                vals[s] = float(v)
            per[variant] = MappingProxyType(vals)
        impr[model] = MappingProxyType(per)
    meta = d.get("meta", {})
    return Published(
        name=str(meta.get("name", p.stem)),
        citation=str(meta.get("citation", "")),
        t2=t2,
        t3=t3,
        impr=MappingProxyType(impr),
        notes=MappingProxyType(dict(meta)),
    )


def load_published(name: str | Path = "colombel2020") -> Published:
    """The shipped published numbers ``protocols/published/<name>.toml`` (or a path to such a file).

    Raises :class:`~kinect_eval.errors.InputFileError` naming the file on a malformed entry.
    """
    path = resolve_data_file("published", name)
    return parse_published(path, read_toml(path))
