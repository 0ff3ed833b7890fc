"""A protocol as the run sees it: one frozen :class:`Protocol`, checked once.

A protocol file (``protocols/<name>.toml``, ``docs/session.md``) says what a session holds
(its ``[[tasks]]``), how the cameras are fused (``[fusion]``, with ``[fusion.tuning]`` the
record of what was tuned on which seeds) and how clocks are aligned (``[alignment]``). The
file is read by :func:`kinect_eval.session.protocol_file.load_protocol`, which hands the parsed
table
to :func:`protocol_from_table` here (pure: no file access). ``run``, ``validate``, ``fuse``
and ``robustness`` all take this one object; the simulator reads its own sections of the same
table (:mod:`kinect_eval.simulate.protocol`).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from kinect_eval.alignment.clocks import ON_UNTRUSTED
from kinect_eval.errors import InputFileError, KinectEvalError
from kinect_eval.fusion.engine import FusionConfig

__all__ = ["ALIGNMENT_KEYS", "DEFAULT_MAX_OFFSET_S", "Protocol", "protocol_from_table"]

#: ``[alignment] max_offset_s`` when the protocol gives none (s)
DEFAULT_MAX_OFFSET_S = 1.0
#: the keys ``[alignment]`` may hold
ALIGNMENT_KEYS = ("max_offset_s", "on_untrusted")


@dataclass(frozen=True)
class Protocol:
    """What a run takes from a protocol file.

    ``name`` (the file's ``name``, else its stem), ``path``, ``tasks`` (the ``[[tasks]]``
    names, in order), ``fusion`` (the ``[fusion]`` table as a :class:`FusionConfig`),
    ``tuning`` (``[fusion.tuning]``: ``parameters``, ``seeds``, ``best_variant``, ``how``;
    empty when the file has none), ``max_offset_s`` (s) and ``on_untrusted`` from
    ``[alignment]``, and ``table`` (the whole parsed file, for the simulator's sections).
    """

    name: str
    path: Path
    tasks: tuple[str, ...]
    fusion: FusionConfig
    max_offset_s: float = DEFAULT_MAX_OFFSET_S
    on_untrusted: str = "use"
    tuning: Mapping[str, Any] = field(default_factory=dict)
    table: Mapping[str, Any] = field(default_factory=dict, repr=False, compare=False)

    @property
    def tuning_seeds(self) -> tuple[int, ...]:
        """The simulated seeds fusion settings were chosen on (``[fusion.tuning] seeds``)."""
        return tuple(int(s) for s in self.tuning.get("seeds", ()))

    @property
    def best_variant(self) -> str | None:
        """"The best of ours" (``[fusion.tuning] best_variant``), or None."""
        v = self.tuning.get("best_variant")
        return None if v is None else str(v)


def _tasks(path: Path, d: Mapping[str, Any]) -> tuple[str, ...]:
    arr = d.get("tasks")
    if arr is None:
        raise InputFileError(path, "the protocol defines no tasks (a [[tasks]] table with a "
                                   "name per task)")
    if not isinstance(arr, list) or not all(isinstance(t, dict) for t in arr):
        raise InputFileError(path, "'tasks' must be an array of tables ([[tasks]])")
    names = [t.get("name") for t in arr]
    bad = [i for i, n in enumerate(names) if not isinstance(n, str) or not n.strip()]
    if bad:
        raise InputFileError(path, f"tasks[{bad[0]}].name: missing or not a string")
    if not names:
        raise InputFileError(path, "the protocol defines no tasks ('tasks' is empty)")
    return tuple(str(n) for n in names)


def _alignment(path: Path, d: Mapping[str, Any]) -> tuple[float, str]:
    align = d.get("alignment", {})
    if not isinstance(align, dict) or set(align) - set(ALIGNMENT_KEYS):
        raise InputFileError(path, "[alignment] may only hold max_offset_s and on_untrusted")
    max_off = align.get("max_offset_s", DEFAULT_MAX_OFFSET_S)
    if isinstance(max_off, bool) or not isinstance(max_off, int | float) or not max_off > 0:
        raise InputFileError(path, f"[alignment] max_offset_s must be a positive number of "
                                   f"seconds, got {max_off!r}")
    on_untrusted = align.get("on_untrusted", "use")
    if on_untrusted not in ON_UNTRUSTED:
        raise InputFileError(path, f"[alignment] on_untrusted must be one of "
                                   f"{', '.join(ON_UNTRUSTED)}, not {on_untrusted!r}")
    return float(max_off), str(on_untrusted)


def _tuning(path: Path, fusion: Mapping[str, Any]) -> dict[str, Any]:
    tuning = fusion.get("tuning", {})
    if not isinstance(tuning, dict):
        raise InputFileError(path, "[fusion.tuning] must be a table")
    seeds = tuning.get("seeds", [])
    if not isinstance(seeds, list) or not all(
            isinstance(s, int) and not isinstance(s, bool) for s in seeds):
        raise InputFileError(path, f"[fusion.tuning] seeds must be a list of integers, got "
                                   f"{seeds!r}")
    return dict(tuning)


def protocol_from_table(path: Path, d: Mapping[str, Any]) -> Protocol:
    """The :class:`Protocol` of a parsed protocol file ``d`` (``path`` names it in errors).

    Raises :class:`~kinect_eval.errors.InputFileError` naming the file and the key: no tasks,
    a bad ``[alignment]``, an unknown or invalid ``[fusion]`` key, a malformed tuning record.
    """
    fusion_table = d.get("fusion", {})
    if not isinstance(fusion_table, dict):
        raise InputFileError(path, "[fusion] must be a table")
    tasks = _tasks(path, d)
    max_off, on_untrusted = _alignment(path, d)
    tuning = _tuning(path, fusion_table)
    try:
        config = FusionConfig.from_mapping(fusion_table)
    except InputFileError:
        raise
    except KinectEvalError as exc:
        raise InputFileError(path, str(exc)) from None
    return Protocol(name=str(d.get("name", path.stem)), path=path, tasks=tasks, fusion=config,
                    max_offset_s=max_off, on_untrusted=on_untrusted, tuning=tuning, table=d)
