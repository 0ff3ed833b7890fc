"""``kinect-eval reference TRIAL --marker-set NAME -o OUT.{csv,trc,c3d}``: reference joint centres
of a marker file (C3D, TRC, Vicon Nexus CSV, or a ``LABEL (x)`` marker table with
``--rate-hz``), written in the format of ``-o``'s suffix or ``--format``."""

from __future__ import annotations

from pathlib import Path

import click
import numpy as np

from kinect_eval.reference.centres import DEFAULT_MEASUREMENTS_MM, HIP_METHODS

__all__ = ["command"]


def _parse_measures(values: tuple[str, ...]) -> dict[str, float]:
    out: dict[str, float] = {}
    for item in values:
        key, sep, val = item.partition("=")
        key = key.strip()
        if not sep or key not in DEFAULT_MEASUREMENTS_MM:
            raise click.BadParameter(
                f"{item!r}: expected NAME=MM with NAME one of {', '.join(DEFAULT_MEASUREMENTS_MM)}",
                param_hint="--measure",
            )
        try:
            out[key] = float(val)
        except ValueError:
            raise click.BadParameter(f"{item!r}: {val!r} is not a number",
                                     param_hint="--measure") from None
    return out


@click.command("reference")
@click.argument("trial", type=click.Path(path_type=Path))
@click.option("--marker-set", "marker_set", required=True,
              help="Shipped marker set (plugin_gait_medial, plugin_gait, plugin_gait_sacr) or a "
                   "marker-set TOML file.")
@click.option("-o", "--output", "output", required=True, type=click.Path(path_type=Path),
              help="Joint centres to write: .csv (time_s, <joint>_x/_y/_z in metres), .trc "
                   "(OpenSim, mm) or .c3d (mm), in the marker file's frame.")
@click.option("--format", "fmt", type=click.Choice(["csv", "trc", "c3d"]), default=None,
              help="Output format (default: from the suffix of -o; another suffix is an error).")
@click.option("--y-up", "y_up", is_flag=True, default=False,
              help="TRC/C3D output rotated from the Z-up lab frame to OpenSim's Y-up "
                   "(x, y, z) -> (x, z, -y).")
@click.option("--rate-hz", "rate_hz", type=float, default=None,
              help="Capture rate of a marker CSV that has none (e.g. a 'LABEL (x)' table).")
@click.option("--segments", "segments", type=click.Path(path_type=Path), default=None,
              help="Also write the per-frame segment lengths (metres) to this CSV.")
@click.option("--subject", default=None, help="C3D subject prefix to select (e.g. Derrick).")
@click.option("--hip", "hip", type=click.Choice(HIP_METHODS), default="bell", show_default=True,
              help="Hip joint-centre regression: Bell 1990 (the paper's) or Harrington 2007.")
@click.option("--fill-gaps-s", "fill_gaps_s", type=float, default=0.0, show_default=True,
              help="Fill marker gaps up to this long (seconds) by a cubic spline first; "
                   "0 keeps NaN (the evaluation default).")
@click.option("--measure", "measures", multiple=True, metavar="NAME=MM",
              help="Subject measurement in mm for the no-medial fallback (repeatable): "
                   + ", ".join(f"{k} (default {v:g})" for k, v in DEFAULT_MEASUREMENTS_MM.items()))
def command(trial: Path, marker_set: str, output: Path, fmt: str | None, y_up: bool,
            rate_hz: float | None, segments: Path | None, subject: str | None, hip: str,
            fill_gaps_s: float, measures: tuple[str, ...]) -> None:
    """Reference joint centres of a marker trial (paper §2.1) and, optionally, segment lengths.

    Hips by Bell (or Harrington), shoulders by Rab, elbows/wrists/knees/ankles as midpoints of
    lateral and medial markers (Plug-in Gait offsets from the lateral marker when the set has
    no medial markers, with a warning), neck, head, spine base and foot where the Kinect puts
    them. A joint centre is empty in the frames where a marker it needs is missing.
    """
    from kinect_eval.io.detect import load_markers
    from kinect_eval.io.joint_output import output_format, write_joint_centres
    from kinect_eval.io.tables import write_segment_lengths_csv
    from kinect_eval.reference.centres import reference_joint_centres
    from kinect_eval.reference.markersets import load_marker_set
    from kinect_eval.segments import segment_lengths

    if not (np.isfinite(fill_gaps_s) and fill_gaps_s >= 0):
        raise click.BadParameter("must be a number of seconds >= 0", param_hint="--fill-gaps-s")
    measurements = _parse_measures(measures)
    out_fmt = output_format(output, fmt)  # an unknown suffix fails before any reading
    if y_up and out_fmt == "csv":
        raise click.UsageError("--y-up applies to .trc and .c3d output only")
    ms = load_marker_set(marker_set)
    markers = load_markers(trial, subject=subject, rate_hz=rate_hz)
    centres = reference_joint_centres(
        markers, ms, hip_method=hip, measurements=measurements, fill_gaps_max_s=fill_gaps_s
    )
    for note in centres.notes:
        click.echo(f"warning: {note}", err=True)
    write_joint_centres(output, centres, fmt=out_fmt, y_up=y_up)
    complete = np.isfinite(centres.positions_m).all(axis=(1, 2))
    click.echo(
        f"wrote {output} ({out_fmt}): {len(centres.names)} joint centres, "
        f"{centres.n_frames} frames ({int(complete.sum())} complete), marker set {ms.name}, "
        f"hips {hip}"
    )
    if segments is not None:
        lengths = segment_lengths(centres.positions_m, centres.names)
        write_segment_lengths_csv(segments, centres.time_s, lengths)
        med = ", ".join(
            f"{k} {1000 * np.nanmedian(v):.0f}" for k, v in lengths.items()
            if np.isfinite(v).any()
        )
        click.echo(f"wrote {segments}: {len(lengths)} segments; medians (mm): {med}")
