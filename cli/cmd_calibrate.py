"""``kinect-eval calibrate A_RECORDING B_RECORDING``: camera B's pose in camera A's frame."""

from __future__ import annotations

import json
from pathlib import Path

import click
import numpy as np

from kinect_eval.errors import CalibrationError
from kinect_eval.recordings import SkeletonRecording

#: Above this residual (mm) the command suggests a clock offset estimated from the motion.
HINT_RESIDUAL_MM = 80.0


@click.command("calibrate")
@click.argument("a_recording", type=click.Path(path_type=Path))
@click.argument("b_recording", type=click.Path(path_type=Path))
@click.option("--json", "json_out", type=click.Path(path_type=Path), default=None,
              help="Write {rotation, translation_m, residual_mm, frames_used, converged} here.")
@click.option("--offset-b-s", "offset_b_s", type=float, default=0.0, show_default=True,
              help="B's clock minus A's clock, seconds (a B sample stamped t happened at A's "
                   "time t - offset).")
def command(a_recording: Path, b_recording: Path, json_out: Path | None,
            offset_b_s: float) -> None:
    """Calibrate camera B to camera A from their skeletons (paper eq. 14-17).

    Both recordings may be in any supported skeleton format, each in its own units. Prints the
    rotation R and translation t (metres) with p_A = R p_B + t, the residual (median joint
    distance after alignment, mm), the frames used and whether the transform converged.
    """
    from kinect_eval.calibration import calibrate_skeletons
    from kinect_eval.io.atomic import write_text
    from kinect_eval.io.detect import load_skeleton

    if not np.isfinite(offset_b_s):
        raise click.BadParameter("must be a finite number of seconds", param_hint="--offset-b-s")
    rec_a = load_skeleton(a_recording)
    rec_b = load_skeleton(b_recording)
    try:
        res = calibrate_skeletons(rec_a, rec_b, time_offset_b_s=offset_b_s)
    except CalibrationError as exc:
        raise CalibrationError(
            f"cannot calibrate {b_recording} to {a_recording}: {exc}"
        ) from None

    angle = float(np.degrees(np.arccos(np.clip(0.5 * (np.trace(res.rotation) - 1), -1, 1))))
    click.echo(f"camera B {b_recording} in the frame of camera A {a_recording}: "
               "p_A = R p_B + t")
    click.echo(f"rotation (angle {angle:.3f} deg):")
    for row in res.rotation:
        click.echo("  [" + ", ".join(f"{v:+.6f}" for v in row) + "]")
    click.echo("translation_m: [" + ", ".join(f"{v:+.4f}" for v in res.translation_m) + "]")
    click.echo(f"residual_mm: {res.residual_mm:.1f} (median over all common joints; "
               f"{res.residual_weighted_mm:.1f} over the {res.points_used} weighted points)")
    click.echo(f"frames_used: {res.frames_used} of {res.frames_matched} matched "
               f"({rec_a.n_frames} in A, {rec_b.n_frames} in B)")
    click.echo(f"weighting: {res.weighting}; joints: {', '.join(res.joints)}")
    if res.converged:
        click.echo(f"converged: yes, after {res.converged_after_frames} frames")
    else:
        click.echo("converged: no (the transform was still changing at the last frame; "
                   "use a longer recording with more motion)")
    if res.residual_mm > HINT_RESIDUAL_MM:
        _offset_hint(rec_a, rec_b, offset_b_s)
    if json_out is not None:
        write_text(json_out, json.dumps(res.as_json_dict(), indent=2) + "\n")
        click.echo(f"wrote {json_out}")


def _offset_hint(rec_a: SkeletonRecording, rec_b: SkeletonRecording, offset_b_s: float) -> None:
    """A large residual often means the clocks differ: say what the motion suggests."""
    from kinect_eval.timealign import estimate_offset_between

    try:
        est = estimate_offset_between(rec_a, rec_b)
    except CalibrationError:
        return
    if not est.trustworthy:
        click.echo(f"note: large residual; the clock offset could not be estimated from the "
                   f"motion ({est.reason})")
    elif abs(est.offset_s - offset_b_s) > 0.5 / max(rec_a.rate_hz, 1.0):
        click.echo(f"note: large residual; the motion of both skeletons suggests "
                   f"--offset-b-s {est.offset_s:.4f} (correlation {est.quality:.2f})")
