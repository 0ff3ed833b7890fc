"""``kinect-eval markerset suggest FILE``: propose a marker-set file from a recording's labels."""

from __future__ import annotations

from pathlib import Path

import click

from kinect_eval.io.atomic import write_text
from kinect_eval.io.detect import load_markers
from kinect_eval.reference.markersets import known_marker_sets, load_marker_set
from kinect_eval.reference.suggest import suggest_marker_set

__all__ = ["command"]


@click.group("markerset")
def command() -> None:
    """Marker sets: which label is which anatomical landmark."""


@command.command("suggest")
@click.argument("markers", type=click.Path(path_type=Path))
@click.option("-o", "--out", type=click.Path(path_type=Path), default=None,
              help="Write the proposed marker-set TOML here (default: print it).")
@click.option("--rate-hz", type=float, default=None,
              help="Capture rate of a marker table without one (plain CSV).")
def suggest(markers: Path, out: Path | None, rate_hz: float | None) -> None:
    """Propose a marker set for MARKERS (C3D, TRC, Vicon CSV) from its labels, marked EDIT
    where it guessed."""
    rec = load_markers(markers, rate_hz=rate_hz)
    templates = [load_marker_set(n) for n in known_marker_sets()]
    s = suggest_marker_set(rec.labels, templates, source=markers.name)
    if out is None:
        click.echo(s.text, nl=False)
    else:
        write_text(out, s.text)
    click.echo(f"template {s.template} ({100 * s.score:.0f} % of its labels found): "
               f"{len(s.found)} landmarks found, {len(s.guessed)} guessed, {len(s.absent)} "
               f"absent (marked EDIT)" + (f"; wrote {out}" if out else ""), err=True)
