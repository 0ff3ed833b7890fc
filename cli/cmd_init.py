"""``kinect-eval init DIR``: write a starter ``session.toml`` from the files found in DIR."""

from __future__ import annotations

from pathlib import Path

import click

__all__ = ["command"]


@click.command("init")
@click.argument("folder", metavar="DIR", type=click.Path(path_type=Path))
@click.option("--force", is_flag=True, help="Overwrite an existing session.toml.")
@click.option("--protocol", default="colombel2020", show_default=True,
              help="Protocol to name in the manifest (shipped name or path).")
@click.option("--marker-set", "marker_set", default="plugin_gait_medial", show_default=True,
              help="Marker set to name in the manifest (shipped name or path).")
def command(folder: Path, force: bool, protocol: str, marker_set: str) -> None:
    """Scan DIR for .c3d, .csv and .json files and write DIR/session.toml to edit.

    Each C3D file is a trial; recordings are matched to trials by file name and grouped into
    sensors by folder and name prefix (rule in docs/session.md). Refuses to overwrite an
    existing manifest without --force.
    """
    from kinect_eval.session.manifest_file import init_session

    protocol = _as_manifest_path(protocol, folder)
    marker_set = _as_manifest_path(marker_set, folder)
    path, proposed, notes = init_session(folder, force=force, protocol=protocol,
                                         marker_set=marker_set)
    click.echo(f"wrote {path}: {len(proposed.trials)} trial(s), {len(proposed.sensors)} "
               f"sensor(s)")
    for s in proposed.sensors:
        n = sum(s.id in t.recordings for t in proposed.trials)
        click.echo(f"  sensor {s.id} ({s.model}): {n} recording(s)")
    groups: dict[str, list[str]] = {}
    for s in proposed.sensors:
        if s.sync_group:
            groups.setdefault(s.sync_group, []).append(s.id)
    for g, members in groups.items():
        click.echo(f"  sync group {g}: {', '.join(members)} (their frames coincide in every "
                   "trial: one clock; check it)")
    for n_ in list(notes) + list(proposed.notes):
        click.echo(f"  note: {n_}")
    click.echo("edit placement_deg, protocol, marker_set, the tasks and the sync groups (lines "
               "marked EDIT), "
               f"then run `kinect-eval validate {folder}`")


def _as_manifest_path(value: str, folder: Path) -> str:
    """A path given on the command line made usable from the session folder (absolute)."""
    p = Path(value)
    if p.suffix and p.is_file():
        return p.resolve().as_posix()
    return value
