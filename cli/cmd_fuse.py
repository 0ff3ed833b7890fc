"""``kinect-eval fuse REC1 REC2 ... -o OUT.csv [--calibration B.json ...]``: fuse skeleton
recordings with the EKF of :mod:`kinect_eval.fusion.engine`.

Every recording after the first is brought into the first one's frame and clock by a
calibration JSON (``kinect-eval calibrate REC1 RECk --json RECk.json``: ``rotation``,
``translation_m`` with ``p_1 = R p_k + t``, and ``time_offset_s`` when present, RECk's clock
minus REC1's). Without calibrations several recordings are refused (they come from different
cameras, each in its own frame) unless ``--assume-same-frame`` says they already share one
frame and clock. After calibration, the median joint distance between each camera and the
first is measured on the data; above ``--max-residual-mm`` it is a warning with the number.

Writes the fused joint centres (first camera's frame) in the format of ``-o``'s suffix or
``--format``, and, with ``--lengths``, the segment lengths over time.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import click

from kinect_eval.alignment.multicam import RESIDUAL_WARN_MM
from kinect_eval.errors import KinectEvalError

__all__ = ["command"]


@click.command(name="fuse")
@click.argument("recordings", nargs=-1, required=True,
                type=click.Path(exists=True, dir_okay=False, path_type=Path))
@click.option("-o", "--out", "out", required=True, type=click.Path(path_type=Path),
              help="Fused joint centres to write (.csv joint-centre CSV, .trc, .c3d).")
@click.option("--format", "fmt", type=click.Choice(["csv", "trc", "c3d"]), default=None,
              help="Output format (default: from the suffix of -o).")
@click.option("--y-up", "y_up", is_flag=True, default=False,
              help="TRC/C3D output rotated from the Z-up lab frame to OpenSim's Y-up "
                   "(x, y, z) -> (x, z, -y).")
@click.option("--calibration", "calibrations", multiple=True,
              type=click.Path(dir_okay=False, path_type=Path),
              help="Calibration JSON of `kinect-eval calibrate` for the 2nd, 3rd ... recording "
                   "(camera k into camera 1's frame); one per recording after the first.")
@click.option("--assume-same-frame", "same_frame", is_flag=True, default=False,
              help="The recordings already share one frame and clock (e.g. simulated or "
                   "pre-registered): fuse them without calibration.")
@click.option("--max-residual-mm", "max_residual_mm", type=float, default=RESIDUAL_WARN_MM,
              show_default=True,
              help="Warn when a calibrated camera disagrees with the first by more than this "
                   "(median joint distance).")
@click.option("--variant", default="H", show_default=True,
              help="H, noH, or with options _swap, _ar, _gate, _rts, _cv (e.g. noH_swap_gate_rts).")
@click.option("--protocol", default="colombel2020", show_default=True,
              help="Protocol (shipped name or TOML path) whose [fusion] table sets the filter "
                   "(the one `run` uses for a session of that protocol).")
@click.option("--model", "model_name", default="colombel2020_human", show_default=True,
              help="Human model (shipped name or TOML path).")
@click.option("--lengths", "lengths_out", default=None, type=click.Path(path_type=Path),
              help="Also write the segment lengths (segment-length CSV).")
def command(recordings: tuple[Path, ...], out: Path, fmt: str | None, y_up: bool,
            calibrations: tuple[Path, ...], same_frame: bool, max_residual_mm: float,
            variant: str, protocol: str, model_name: str,
            lengths_out: Path | None) -> None:
    """Fuse skeleton RECORDINGS (Kinect 2 / Azure Kinect files) into one skeleton."""
    from kinect_eval.alignment.multicam import calibrated_residual
    from kinect_eval.fusion.engine import fuse, load_model, make_stream, parse_variant
    from kinect_eval.io.calfile import read_calibration_json
    from kinect_eval.io.detect import load_skeleton
    from kinect_eval.io.joint_output import output_format, write_joint_centres
    from kinect_eval.session.protocol_file import load_protocol

    parse_variant(variant)  # fail before reading files
    out_fmt = output_format(out, fmt)
    if calibrations and same_frame:
        raise click.UsageError("--calibration and --assume-same-frame exclude each other")
    n_cal_needed = len(recordings) - 1
    if calibrations and len(calibrations) != n_cal_needed:
        raise click.UsageError(
            f"{len(recordings)} recordings need {n_cal_needed} --calibration file(s) (one for "
            f"each recording after the first, in order), got {len(calibrations)}")
    if n_cal_needed > 0 and not calibrations and not same_frame:
        first = recordings[0]
        how = "; ".join(f"`kinect-eval calibrate {first} {p} --json {p.stem}_cal.json`"
                        for p in recordings[1:])
        raise KinectEvalError(
            f"{len(recordings)} recordings from different cameras are each in their own frame: "
            f"calibrate each to the first ({how}), then pass --calibration FILE for each; or "
            "give --assume-same-frame if they already share one frame and clock")
    if not max_residual_mm > 0:
        raise click.BadParameter("must be > 0", param_hint="--max-residual-mm")
    cals = [read_calibration_json(c) for c in calibrations]
    cfg = load_protocol(protocol).fusion
    model = load_model(model_name, side_lengths=cfg.side_lengths)
    recs = [load_skeleton(p) for p in recordings]
    _check_fused_joints(recordings, recs)
    streams = [make_stream(recs[0], sensor_id=f"s0_{recordings[0].stem}")]
    for i, (p, rec) in enumerate(zip(recordings[1:], recs[1:], strict=True), start=1):
        if not cals:
            streams.append(make_stream(rec, sensor_id=f"s{i}_{p.stem}"))
            continue
        cal = cals[i - 1]
        res_i = calibrated_residual(recs[0], rec, cal.rotation, cal.translation_m,
                                    cal.time_offset_s)
        click.echo(f"{p} -> frame of {recordings[0]} by {cal.source}: residual "
                   f"{res_i.residual_mm:.1f} mm (median joint distance over "
                   f"{res_i.frames_matched} matched frames; offset {cal.time_offset_s:+.4f} s)")
        if not res_i.residual_mm <= max_residual_mm:
            click.echo(
                f"warning: after calibration {cal.source}, {p} and {recordings[0]} still "
                f"disagree by {res_i.residual_mm:.1f} mm (median joint distance, above "
                f"{max_residual_mm:g} mm): check that the calibration (and its time offset) "
                "belongs to these recordings", err=True)
        streams.append(make_stream(rec, sensor_id=f"s{i}_{p.stem}", rotation=cal.rotation,
                                   translation_m=cal.translation_m,
                                   time_offset_s=cal.time_offset_s))
    res = fuse(streams, model, variant, cfg)
    write_joint_centres(out, res.joint_centres(), fmt=out_fmt, y_up=y_up)
    if lengths_out is not None:
        from kinect_eval.io.tables import write_segment_lengths_csv

        write_segment_lengths_csv(lengths_out, res.time_s, res.segment_lengths)
    frame = "shared frame (assumed)" if same_frame else f"frame of {recordings[0]}"
    click.echo(f"fused {len(streams)} recording(s), {res.time_s.size} frames, variant "
               f"{res.variant}, {frame}: {out} ({out_fmt})")
    if res.n_gated:
        click.echo(f"  {res.n_gated} joint measurement(s) left out by the innovation gate")
    for note in res.notes:
        click.echo(f"  note: {note}")


def _check_fused_joints(paths: Sequence[Path], recs: Sequence[Any]) -> None:
    """A joint the human model fuses that no recording ever measures stops the command,
    named (the loaders only note joints NaN in every frame)."""
    from kinect_eval.fusion.engine import FUSED_JOINTS
    from kinect_eval.session.validate import never_measured

    lacking = [never_measured(r) for r in recs]
    # mapped but never measured (what the loaders used to refuse); a joint a layout does not
    # map at all is left as it was
    bad = [j for j in FUSED_JOINTS if any(j in m for m in lacking)
           and all(j in m or r.layout.canonical_index(j) is None
                   for m, r in zip(lacking, recs, strict=True))]
    if bad:
        raise KinectEvalError(
            f"{', '.join(map(str, paths))}: joint(s) {', '.join(bad)} missing (NaN) in every "
            "frame of every recording; the fusion needs them")
