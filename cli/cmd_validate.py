"""``kinect-eval validate SESSION_DIR``: load every file of a session and list every problem."""

from __future__ import annotations

from pathlib import Path

import click

__all__ = ["command"]


@click.command("validate")
@click.argument("session_dir", type=click.Path(path_type=Path))
@click.option("-v", "--verbose", is_flag=True,
              help="Also print what the loaders noted (body picked, lines dropped...).")
def command(session_dir: Path, verbose: bool) -> None:
    """Load every file of the session in SESSION_DIR and print a table per trial and sensor.

    Columns: frames, rate, span (last minus first time stamp), overlap in time with the trial's
    C3D (with the manifest's time offset, or on the raw clocks), markers the marker set needs
    that the C3D lacks, and the share of the 15 retained joints' samples by tracking state
    (Kinect 2) or confidence (Azure). Lists every problem found, not only the first, and exits
    non-zero when there is any.
    """
    from kinect_eval.session.manifest_file import load_session
    from kinect_eval.session.validate import validate_session

    session = load_session(session_dir)
    report = validate_session(session)
    click.echo(f"session {session.name!r}: {len(session.trials)} trial(s), "
               f"{len(session.sensors)} sensor(s); protocol {session.protocol_path}; "
               f"marker set {session.marker_set}")
    click.echo(report.table())
    if any(r.clock for r in report.rows):
        click.echo("overlap_s: camera time mapped to mocap time with the manifest's "
                   "time_offsets_s (offset), or raw clocks compared (raw)")
    for w in report.warnings:
        click.echo(f"warning: {w}")
    if verbose:
        for n in report.notes:
            click.echo(f"note: {n}")
    elif report.notes:
        click.echo(f"{len(report.notes)} loader note(s) (-v shows them)")
    report.raise_if_problems()
    click.echo("no problems found")
