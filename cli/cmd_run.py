"""``kinect-eval run SESSION_DIR``: the study's evaluation of a session folder."""

from __future__ import annotations

import sys
import time
from pathlib import Path
from typing import Any

import click

from kinect_eval.cli.outputs import locked_outputs, wait_option
from kinect_eval.evaluation.consistency import warning_lines
from kinect_eval.pipeline.run import RunOptions, default_jobs, run_session
from kinect_eval.results import CALIBRATIONS

__all__ = ["Progress", "command", "parse_placements", "parse_variants"]


class Progress:
    """What a person reads while a run works, on stderr.

    On a terminal: a bar of fused frames (all trials, sensor models and variants) with its
    rate and ETA, then one for the report's files. Elsewhere (a log, CI): one line per
    finished trial with its compute time, the frames fused so far and the ETA, and one line
    when the report is written. ``enabled=False`` (``--quiet``): nothing.
    """

    def __init__(self, enabled: bool, *, tty: bool | None = None) -> None:
        self.enabled = enabled
        self.tty = sys.stderr.isatty() if tty is None else tty
        self.bar: Any = None
        self.stage = ""
        self.t0 = time.perf_counter()
        self.t_report = 0.0
        self.frames = (0, 0)

    def __call__(self, stage: str, done: int, total: int, note: str = "") -> None:
        if not self.enabled:
            return
        if stage == "fusion":
            self.frames = (done, total)
            if self.tty:
                self._bar("fusion", done, total, "frame")
        elif stage == "trial":
            line = f"trial {note} ({done}/{total} trials; {self._fusion_text()})"
            if self.tty and self.bar is not None:
                self.bar.write(line, file=sys.stderr)
            elif not self.tty:
                click.echo(line, err=True)
        elif stage == "report":
            if done == 0:
                self.t_report = time.perf_counter()
            if self.tty:
                self._bar("report", done, total, "step")
            elif done == total:
                click.echo(f"report written in {time.perf_counter() - self.t_report:.1f} s",
                           err=True)
        elif self.tty:  # other callers' stages (robustness "cells", multi-seed "seeds")
            self._bar(stage, done, total, stage.rstrip("s"))

    def _fusion_text(self) -> str:
        done, total = self.frames
        elapsed = time.perf_counter() - self.t0
        text = f"{done:,}/{total:,} frames fused, {elapsed:.0f} s elapsed"
        if 0 < done < total:
            text += f", ETA {_clock(elapsed / done * (total - done))}"
        elif done >= total:
            text += ", ETA 0:00"
        return text

    def _bar(self, stage: str, done: int, total: int, unit: str) -> None:
        from tqdm import tqdm

        if stage != self.stage:
            self.close()
            self.stage = stage
            self.bar = tqdm(total=total, desc=f"{stage:7s}", unit=unit,
                            file=sys.stderr, dynamic_ncols=True, leave=True,
                            bar_format="{desc} {percentage:3.0f}%|{bar}| {n_fmt}/{total_fmt} "
                                       "{unit}s [{elapsed}, ETA {remaining}, {rate_fmt}]")
        if self.bar is not None:
            self.bar.total = total
            self.bar.n = done
            self.bar.refresh()

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()
            self.bar = None
        self.stage = ""


def _clock(seconds: float) -> str:
    m, s = divmod(int(round(seconds)), 60)
    h, m = divmod(m, 60)
    return f"{h}:{m:02d}:{s:02d}" if h else f"{m}:{s:02d}"


def parse_variants(text: str | None) -> tuple[str, ...] | None:
    if not text:
        return None
    return tuple(v.strip() for v in text.split(",") if v.strip())


def parse_placements(text: str | None) -> tuple[float, ...] | None:
    if not text:
        return None
    try:
        return tuple(float(v) for v in text.split(",") if v.strip())
    except ValueError:
        raise click.BadParameter(f"not a list of angles in degrees: {text!r}") from None


@click.command("run")
@click.argument("session_dir", type=click.Path(file_okay=False, path_type=Path))
@click.option("--out", "out_dir", type=click.Path(path_type=Path), default=None,
              help="Output folder (new or empty; default SESSION_DIR-results).")
@click.option("--frame", type=click.Choice(["body", "world"]), default="body", show_default=True,
              help="Evaluation frame: each skeleton in its own body frame, or the mocap frame.")
@click.option("--jobs", type=click.IntRange(min=1), default=None,
              help="Worker processes (default: the cores this process may use, "
                   f"here {default_jobs()}); the same results as --jobs 1.")
@click.option("--variants", default=None,
              help="Comma-separated fusion variants (default: H, noH and our own).")
@click.option("--placements", default=None,
              help="Comma-separated placements (deg) of the cameras to fuse (default from the "
                   "protocol: -80,80).")
@click.option("--calibration", type=click.Choice(list(CALIBRATIONS)), default="cameras",
              show_default=True,
              help="Fused cameras into one frame: Procrustes between their skeletons pooled "
                   "over the session's trials (cameras), the same per trial as the paper "
                   "(cameras-per-trial), or through each camera's registration to the mocap.")
@click.option("--max-offset-s", type=click.FloatRange(min=0.0, min_open=True), default=None,
              help="Search window of the clock-offset estimate (default from the protocol).")
@click.option("--force", is_flag=True, help="Replace the contents of a non-empty --out folder.")
@click.option("--force-memory", is_flag=True,
              help="Run even when the session's estimated memory exceeds the machine's.")
@click.option("--quiet", is_flag=True, help="No progress display.")
@wait_option
def command(session_dir: Path, out_dir: Path | None, frame: str, jobs: int | None,
            variants: str | None, placements: str | None, calibration: str,
            max_offset_s: float | None, force: bool, force_memory: bool, quiet: bool,
            wait: bool) -> None:
    """Evaluate every camera of SESSION_DIR against the mocap reference, fuse, and report."""
    from kinect_eval.io.atomic import prepare_output_dir

    if out_dir is None:
        here = session_dir.resolve()  # `run .` : the name of the folder, not of "."
        out_dir = here.parent / f"{here.name}-results"
    opts = RunOptions(frame=frame, jobs=jobs, variants=parse_variants(variants),
                      placements_deg=parse_placements(placements), calibration=calibration,
                      max_offset_s=max_offset_s)
    # --out checked as typed (a link named as the link), then locked before the long work
    out = prepare_output_dir(out_dir, force=force, inputs=[session_dir])
    bars = Progress(not quiet)
    try:
        with locked_outputs([out], wait):
            result = run_session(session_dir, out, opts, force=force, progress=bars,
                                 force_memory=force_memory)
    finally:
        bars.close()
    t = result.table2
    totals = t[t["joint"] == "total"]
    click.echo(f"wrote {out_dir}")
    for _, r in totals.iterrows():
        what = (f"raw {r['placement_deg']:+.0f}°" if r["source"] == "raw"
                else f"fusion {r['variant']}")
        click.echo(f"  {r['sensor_model']:13s} {what:22s} {r['mean_mm']:6.1f} ± "
                   f"{r['sd_mm']:5.1f} mm")
    for line in warning_lines(result.summary.get("consistency", {"band": [0, 0],
                                                                   "by_variant": []})):
        click.echo(f"warning: {line}", err=True)
    for trial in result.trials:
        for cam in trial.cameras:
            why = str(cam.offset_info.get("reason", ""))
            if cam.offset_source == "not found":
                # the reason says whether a wider --max-offset-s can help
                click.echo(f"warning: trial {trial.trial_id}, sensor {cam.sensor_id}: no clock "
                           f"offset found; raw clocks used ({why or 'no reason recorded'})",
                           err=True)
            elif cam.offset_source == "estimated" and not cam.offset_trusted:
                ci = cam.offset_info.get("ci_s") or [float("nan")] * 2
                click.echo(f"warning: trial {trial.trial_id}, sensor {cam.sensor_id}: the "
                           f"estimated clock offset {cam.offset_s * 1000:+.1f} ms (95 % "
                           f"interval {ci[0] * 1000:+.0f} to {ci[1] * 1000:+.0f} ms) is not "
                           f"trustworthy ({why or f'correlation {cam.offset_quality:.2f}'}); "
                           "give it in the manifest (time_offsets_s) if you know it", err=True)
