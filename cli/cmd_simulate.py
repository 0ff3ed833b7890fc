"""``kinect-eval simulate OUT_DIR``: a complete simulated session of a protocol, with truth."""

from __future__ import annotations

from pathlib import Path

import click

from kinect_eval.cli.outputs import locked_outputs, wait_option

__all__ = ["command"]


def _tasks(value: str | None) -> list[str] | None:
    if value is None:
        return None
    names = [t.strip() for t in value.split(",") if t.strip()]
    if not names:
        raise click.BadParameter("give at least one task name, e.g. squat,waving",
                                 param_hint="--tasks")
    return names


@click.command("simulate")
@click.argument("out_dir", type=click.Path(path_type=Path))
@click.option("--protocol", default="colombel2020", show_default=True,
              help="Shipped protocol name (protocols/<name>.toml) or a path to one.")
@click.option("--seed", type=int, default=0, show_default=True, help="Random seed.")
@click.option("--tasks", default=None, help="Comma-separated tasks (default: all of them).")
@click.option("--repetitions", type=click.IntRange(min=1), default=None,
              help="Repetitions per task (default: the protocol's).")
@click.option("--duration-s", type=click.FloatRange(min=0.0, min_open=True), default=None,
              help="Cap on each trial's length in seconds (fewer repetitions).")
@click.option("--mocap-rate-hz", type=click.FloatRange(min=0.0, min_open=True), default=None,
              help="Motion-capture rate (default: the protocol's, 30 Hz for colombel2020).")
@click.option("--profile", default=None,
              help="Stress profile merged into the protocol (protocols/stress/<name>.toml or a "
                   "path); the merged protocol is written as OUT_DIR/protocol.toml.")
@click.option("--true-offsets", is_flag=True,
              help="Write the true clock offsets into the manifest (else they are estimated).")
@click.option("--name", default="S01", show_default=True, help="Session name in session.toml.")
@click.option("--subjects", type=click.IntRange(min=1, max=999), default=None,
              help="Write a cohort instead: OUT_DIR/S01..SNN, one subject each (session seed "
                   "SEED*1000+k, sex and stature drawn from ANSUR II), and OUT_DIR/cohort.toml "
                   "(docs/cohort.md). --name is then ignored.")
@click.option("--force", is_flag=True, help="Replace OUT_DIR when it is not empty.")
@wait_option
def command(out_dir: Path, protocol: str, seed: int, tasks: str | None,
            repetitions: int | None, duration_s: float | None, mocap_rate_hz: float | None,
            profile: str | None, true_offsets: bool, name: str, subjects: int | None,
            force: bool, wait: bool) -> None:
    """Simulate PROTOCOL and write a session folder OUT_DIR: session.toml, mocap/*.c3d,
    kinect2/*.csv, azure/*.json, and truth/ (true joint centres and segment lengths per trial
    in the mocap frame, true camera poses and clock offsets in cameras.json).

    The folder is written whole or not at all; a non-empty OUT_DIR is refused without --force.
    Same seed, same bytes. `kinect-eval validate OUT_DIR` accepts the result.
    """
    from kinect_eval.io.atomic import prepare_output_dir

    out = prepare_output_dir(out_dir, force=force)  # checked as typed, before any work
    with locked_outputs([out], wait):
        _simulate(out, protocol, seed, tasks, repetitions, duration_s, mocap_rate_hz, profile,
                  true_offsets, name, subjects, force)


def _simulate(out_dir: Path, protocol: str, seed: int, tasks: str | None,
              repetitions: int | None, duration_s: float | None, mocap_rate_hz: float | None,
              profile: str | None, true_offsets: bool, name: str, subjects: int | None,
              force: bool) -> None:
    from kinect_eval.simulate.api import simulate_cohort, simulate_session

    if subjects is not None:
        c = simulate_cohort(out_dir, subjects, protocol=protocol, seed=seed, tasks=_tasks(tasks),
                            repetitions=repetitions, duration_s=duration_s,
                            mocap_rate_hz=mocap_rate_hz, force=force, profile=profile,
                            true_offsets=true_offsets)
        statures = [s.stature_m for s in c.sessions]
        click.echo(f"wrote {c.manifest_path}: {len(c.sessions)} subject(s) "
                   f"({c.sexes.count('F')} F, {c.sexes.count('M')} M; stature "
                   f"{min(statures):.3f}-{max(statures):.3f} m), seed {c.seed} "
                   f"({c.elapsed_s:.1f} s)")
        return
    s = simulate_session(out_dir, protocol=protocol, seed=seed, tasks=_tasks(tasks),
                         repetitions=repetitions, duration_s=duration_s,
                         mocap_rate_hz=mocap_rate_hz, force=force, name=name,
                         profile=profile, true_offsets=true_offsets)
    frames = sum(s.n_mocap_frames.values())
    click.echo(f"wrote {s.root}: {len(s.trials)} trial(s) ({', '.join(s.trials)}), "
               f"{len(s.sensors)} sensor(s), {frames} mocap frames at {s.mocap_rate_hz:g} Hz, "
               f"subject {s.stature_m:.3f} m, seed {s.seed}"
               + (f", profile {s.profile}" if s.profile else "") + f" ({s.elapsed_s:.1f} s)")
