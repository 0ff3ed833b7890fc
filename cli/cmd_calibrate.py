"""``kinect-eval calibrate A_RECORDING B_RECORDING``: camera B's pose in camera A's frame, and
the offset between their clocks."""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import click
import numpy as np

from kinect_eval.errors import CalibrationError

__all__ = ["command"]


@click.command("calibrate")
@click.argument("a_recording", type=click.Path(path_type=Path))
@click.argument("b_recording", type=click.Path(path_type=Path))
@click.option("--json", "json_out", type=click.Path(path_type=Path), default=None,
              help="Write {rotation, translation_m, residual_mm, frames_used, converged, "
                   "time_offset_s, time_offset_ci_s, time_offset_source, time_offset_trusted, "
                   "same_clock} here.")
@click.option("--offset-s", "--offset-b-s", "offset_s", type=float, default=None,
              help="B's clock minus A's clock, seconds (a B sample stamped t happened at A's "
                   "time t - offset); default: estimated from the motion.")
@click.option("--same-clock", is_flag=True,
              help="A and B run on one clock (daisy-chained, or stamped by one PC): offset 0, "
                   "not estimated.")
@click.option("--max-offset-s", type=float, default=1.0, show_default=True,
              help="Search window of the offset estimate, seconds either side.")
def command(a_recording: Path, b_recording: Path, json_out: Path | None,
            offset_s: float | None, same_clock: bool, max_offset_s: float) -> None:
    """Calibrate camera B to camera A from their skeletons (paper eq. 14-17).

    Both recordings may be in any supported skeleton format, each in its own units. The
    offset between the clocks is estimated from the motion (printed with its 95 % interval)
    unless given (--offset-s) or ruled out (--same-clock); B's joints are then interpolated at
    A's frames. Prints the rotation R and translation t (metres) with p_A = R p_B + t, the
    residual (median joint distance after alignment, mm), the frames used and whether the
    transform converged.
    """
    from kinect_eval.alignment.calibration import calibrate_skeletons
    from kinect_eval.alignment.timealign import estimate_offset_between
    from kinect_eval.io.atomic import write_text
    from kinect_eval.io.detect import load_skeleton

    if offset_s is not None and not math.isfinite(offset_s):
        raise click.BadParameter("must be a finite number of seconds", param_hint="--offset-s")
    if offset_s is not None and same_clock and offset_s != 0.0:
        raise click.UsageError("--same-clock means an offset of 0; do not give --offset-s "
                               f"{offset_s:g} with it")
    if not (math.isfinite(max_offset_s) and max_offset_s > 0):
        raise click.BadParameter("must be a positive number of seconds",
                                 param_hint="--max-offset-s")
    rec_a = load_skeleton(a_recording)
    rec_b = load_skeleton(b_recording)

    timing: dict[str, Any] = {"time_offset_ci_s": None, "time_offset_trusted": True,
                              "same_clock": bool(same_clock)}
    if same_clock:
        used, timing["time_offset_source"] = 0.0, "same_clock"
        click.echo("time offset: 0 (--same-clock: one clock, not estimated)")
    elif offset_s is not None:
        used, timing["time_offset_source"] = float(offset_s), "given"
        click.echo(f"time offset: {used * 1e3:+.1f} ms (given)")
    else:
        try:
            est = estimate_offset_between(rec_a, rec_b, max_lag_s=max_offset_s)
        except CalibrationError as exc:
            raise CalibrationError(f"cannot estimate the time offset of {b_recording} against "
                                   f"{a_recording}: {exc}; give --offset-s or --same-clock"
                                   ) from None
        timing["time_offset_source"] = "estimated"
        timing["time_offset_trusted"] = bool(est.trustworthy)
        if est.found:
            used = float(est.offset_s)
            timing["time_offset_ci_s"] = [float(est.ci_low_s), float(est.ci_high_s)]
            click.echo(f"time offset (B clock minus A clock): {used * 1e3:+.1f} ms, 95 % "
                       f"interval [{est.ci_low_s * 1e3:+.1f}, {est.ci_high_s * 1e3:+.1f}] ms, "
                       f"correlation {est.quality:.2f}, "
                       + ("trusted" if est.trustworthy else f"NOT trusted: {est.reason}"))
        else:
            used = 0.0
            click.echo(f"time offset: not found within ±{max_offset_s:g} s ({est.reason}); "
                       "raw clocks used; give --offset-s, --same-clock or a wider "
                       "--max-offset-s")
    timing["time_offset_s"] = used
    try:
        res = calibrate_skeletons(rec_a, rec_b, time_offset_b_s=used)
    except CalibrationError as exc:
        raise CalibrationError(
            f"cannot calibrate {b_recording} to {a_recording}: {exc}"
        ) from None

    angle = float(np.degrees(np.arccos(np.clip(0.5 * (np.trace(res.rotation) - 1), -1, 1))))
    click.echo(f"camera B {b_recording} in the frame of camera A {a_recording}: "
               "p_A = R p_B + t (B interpolated at A's frames)")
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
    if json_out is not None:
        doc = {**res.as_json_dict(), **timing}
        write_text(json_out, json.dumps(doc, indent=2) + "\n")
        click.echo(f"wrote {json_out}")
