"""``kinect-eval validate SESSION_DIR``: load every file of a session and list every problem."""

from __future__ import annotations

from pathlib import Path

import click


@click.command("validate")
@click.argument("session_dir", type=click.Path(path_type=Path))
def command(session_dir: Path) -> None:
    """Load every file of the session in SESSION_DIR and print a table per trial and sensor.

    Lists every problem found (not only the first) and exits non-zero when there is any.
    """
    from kinect_eval.io.session import load_session
    from kinect_eval.validate import validate_session

    session = load_session(session_dir)
    report = validate_session(session)
    click.echo(f"session {session.name!r}: {len(session.trials)} trial(s), "
               f"{len(session.sensors)} sensor(s), protocol {session.protocol_path.stem}, "
               f"marker set {session.marker_set}")
    click.echo(report.table())
    clocks = {r.clock for r in report.rows if r.clock}
    if clocks:
        click.echo("overlap: camera time mapped to mocap time with the manifest's time_offsets_s "
                   "(offset) or on the raw clocks (raw)")
    for w in report.warnings:
        click.echo(f"warning: {w}")
    if report.problems:
        click.echo("")
    report.raise_if_problems()
    click.echo("no problems found")
