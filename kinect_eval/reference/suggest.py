"""``kinect-eval markerset suggest``: a marker-set file proposed from a recording's labels.

Each shipped template (``protocols/markersets/*.toml``: Plug-in Gait, Plug-in Gait with medial
markers or a sacrum, CGM 2.x, ISB / Qualisys-style names) is scored by the share of its labels
the file holds (case and a subject prefix such as ``Derrick:`` ignored); the best one is
written out with the file's own spelling of each label. A label the file lacks but spells
closely (``L.ASI`` for ``LASI``) is proposed and marked ``EDIT``; a landmark the file has no
label for is left commented out, marked ``EDIT``. Pure: labels and templates in, text out.
"""

from __future__ import annotations

import difflib
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

from kinect_eval.io.toml_out import toml_key, toml_value
from kinect_eval.reference.centres import LANDMARKS, MarkerSet

__all__ = ["Suggestion", "suggest_marker_set"]

#: spelling closeness (difflib ratio) from which a label is proposed as a guess
GUESS_CUTOFF = 0.8


@dataclass(frozen=True)
class Suggestion:
    """The proposed set: ``template`` it follows, ``score`` (share of the template's labels
    found exactly), ``found`` / ``guessed`` / ``absent`` landmark keys, and ``text`` (TOML)."""

    template: str
    score: float
    found: tuple[str, ...]
    guessed: tuple[str, ...]
    absent: tuple[str, ...]
    text: str


def _bare(label: str) -> str:
    """A label without its subject prefix (``Derrick:LASI`` -> ``lasi``), lower case."""
    return label.rsplit(":", 1)[-1].strip().lower()


def _match(wanted: str, have: Mapping[str, str], taken: set[str]) -> tuple[str | None, bool]:
    """The file's label for ``wanted``: ``(label, exact)``; ``(None, False)`` if none. A
    guess never takes a label another landmark has (``taken``: the template's exact labels
    and the guesses so far), so one marker is never two landmarks."""
    key = _bare(wanted)
    if key in have:
        return have[key], True
    free = [k for k in have if k not in taken]
    close = difflib.get_close_matches(key, free, n=1, cutoff=GUESS_CUTOFF)
    if not close:
        return None, False
    taken.add(close[0])
    return have[close[0]], False


def _score(template: MarkerSet, have: Mapping[str, str]) -> float:
    wanted = [lab for k in template.labels for lab in template.labels_of(k)]
    wanted += [lab for k in template.virtual for lab in template.labels_of(k)]
    return sum(_bare(w) in have for w in wanted) / max(len(wanted), 1)


def suggest_marker_set(labels: Sequence[str], templates: Sequence[MarkerSet], *,
                       source: str = "the recording") -> Suggestion:
    """Propose a marker set for a recording with ``labels`` from the best of ``templates``."""
    have = {_bare(lab): lab for lab in labels}
    best = max(templates, key=lambda t: (_score(t, have), -len(t.labels)))
    taken = {_bare(lab) for k in (*best.labels, *best.virtual) for lab in best.labels_of(k)}
    found: list[str] = []
    guessed: list[str] = []
    absent: list[str] = []
    lines = [f"# Proposed by `kinect-eval markerset suggest` from {source}, after the shipped",
             f"# template {best.name!r} ({100 * _score(best, have):.0f} % of its labels found).",
             "# Lines marked EDIT need a look: a guessed label, or a landmark the file has no",
             "# label for (commented out). Landmark keys: docs/reference.md.",
             f"name = {toml_value(best.name + '_suggested')}",
             f"description = {toml_value('suggested from ' + source + ' (' + best.name + ')')}",
             "", "[landmarks]"]
    for key in (k for k in LANDMARKS if k in best.labels):
        got, exact = _match(best.labels[key], have, taken)
        if got is None:
            absent.append(key)
            lines.append(f"# {toml_key(key)} = {toml_value(best.labels[key])}  "
                         "# EDIT: not in the file")
        elif exact:
            found.append(key)
            lines.append(f"{toml_key(key)} = {toml_value(got)}")
        else:
            guessed.append(key)
            lines.append(f"{toml_key(key)} = {toml_value(got)}  "
                         f"# EDIT: guessed for {best.labels[key]!r}")
    if best.virtual:
        lines += ["", "[virtual]"]
        for key, labs in best.virtual.items():
            got_all = [_match(lab, have, taken) for lab in labs]
            if all(g is not None for g, _ in got_all):
                exact = all(e for _, e in got_all)
                (found if exact else guessed).append(key)
                lines.append(f"{toml_key(key)} = {toml_value([g for g, _ in got_all])}"
                             + ("" if exact else "  # EDIT: guessed"))
            else:
                absent.append(key)
                lines.append(f"# {toml_key(key)} = {toml_value(list(labs))}  "
                             "# EDIT: not in the file")
    return Suggestion(template=best.name, score=_score(best, have), found=tuple(found),
                      guessed=tuple(guessed), absent=tuple(absent), text="\n".join(lines) + "\n")
