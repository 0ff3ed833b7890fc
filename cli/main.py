"""Entry point of ``kinect-eval``.

Each sub-command lives in its own module ``kinect_eval.cli.cmd_<name>`` exposing a click
command ``command``; they are imported lazily so ``kinect-eval --help`` stays fast. This is the
only place where a :class:`~kinect_eval.errors.KinectEvalError` becomes a message and an exit
code: one line (or a list of problems) on stderr, no traceback. An interrupted command
(SIGINT, SIGTERM: :mod:`kinect_eval.cli.interrupts`) prints one line and exits with
``128 + signal``.
"""

from __future__ import annotations

import importlib
import sys

import click

from kinect_eval import __version__
from kinect_eval.errors import Interrupted, KinectEvalError

__all__ = ["COMMANDS", "WRITERS", "LazyGroup", "cli", "entry", "main"]

#: sub-command name -> module under kinect_eval.cli
COMMANDS: dict[str, str] = {
    "inspect": "cmd_inspect",
    "init": "cmd_init",
    "validate": "cmd_validate",
    "reference": "cmd_reference",
    "calibrate": "cmd_calibrate",
    "fuse": "cmd_fuse",
    "markerset": "cmd_markerset",
    "convert": "cmd_convert",
    "simulate": "cmd_simulate",
    "run": "cmd_run",
    "reproduce-paper": "cmd_reproduce",
    "robustness": "cmd_robustness",
    "cohort": "cmd_cohort",
}

#: the commands that write an output folder and take its lock (their --wait option)
WRITERS = ("run", "cohort", "robustness", "simulate", "reproduce-paper")


class LazyGroup(click.Group):
    def list_commands(self, ctx: click.Context) -> list[str]:
        return sorted(COMMANDS)

    def get_command(self, ctx: click.Context, cmd_name: str) -> click.Command | None:
        mod_name = COMMANDS.get(cmd_name)
        if mod_name is None:
            return None
        try:
            mod = importlib.import_module(f"kinect_eval.cli.{mod_name}")
        except ModuleNotFoundError as exc:
            if exc.name == f"kinect_eval.cli.{mod_name}":
                return None
            raise
        cmd: click.Command = mod.command
        return cmd


@click.group(cls=LazyGroup, context_settings={"help_option_names": ["-h", "--help"]})
@click.version_option(__version__, prog_name="kinect-eval")
def cli() -> None:
    """Evaluate and fuse Kinect 2 / Azure Kinect skeletons against motion capture."""


def main(argv: list[str] | None = None) -> int:
    """Run the CLI; returns the exit code (0 ok, 1 bad input, 2 usage error, 130 / 143
    interrupted by SIGINT / SIGTERM)."""
    try:
        cli.main(args=argv, prog_name="kinect-eval", standalone_mode=False)
    except Interrupted as exc:
        from kinect_eval.cli import interrupts

        interrupts.reported()
        click.echo(interrupts.message(exc), err=True)
        return exc.exit_code
    except KinectEvalError as exc:
        click.echo(f"error: {exc}", err=True)
        return exc.exit_code
    except click.exceptions.Abort:
        click.echo("aborted", err=True)
        return 130
    except click.ClickException as exc:
        exc.show()
        return exc.exit_code
    except click.exceptions.Exit as exc:
        return int(exc.exit_code or 0)
    return 0



def entry() -> None:
    """Console-script entry: installs the signal handling of a command's process
    (:func:`kinect_eval.cli.interrupts.install`), then exits with :func:`main`'s code."""
    from kinect_eval.cli import interrupts

    interrupts.install()
    try:
        code = main()
    except Interrupted as exc:  # after the command's own handling (printing its result)
        interrupts.reported()
        click.echo(interrupts.message(exc), err=True)
        code = exc.exit_code
    if interrupts.interrupted():
        # the outputs are cleaned up: skip the interpreter's finalization (a second or more
        # with numba, matplotlib and pinocchio loaded), which no watchdog thread survives
        interrupts.exit_now(code)
    sys.exit(code)


if __name__ == "__main__":
    entry()
