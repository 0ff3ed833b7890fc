"""What the commands that write an output folder share: ``--wait`` and the output's lock."""

from __future__ import annotations

import contextlib
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import click

from kinect_eval.io.atomic import output_lock

__all__ = ["locked_outputs", "wait_option"]


def wait_option(f: Callable[..., Any]) -> Callable[..., Any]:
    """The ``--wait`` flag of a command that writes an output folder."""
    return click.option(
        "--wait", is_flag=True,
        help="When another kinect-eval process is writing the same output folder, wait for "
             "it to finish (default: stop at once, naming it).")(f)


@contextlib.contextmanager
def locked_outputs(outs: list[Path], wait: bool) -> Iterator[None]:
    """Hold the locks of the output folders ``outs`` (in that order) for the block, from
    before the long work to the end: a second process writing one of them stops at once
    (:class:`~kinect_eval.errors.OutputBusy`) or, with ``--wait``, waits."""
    with contextlib.ExitStack() as stack:
        for out in outs:
            def say(who: str, out: Path = out) -> None:
                click.echo(f"waiting: another kinect-eval process is writing {out} ({who})",
                           err=True)

            stack.enter_context(output_lock(out, wait=wait, on_wait=say))
        yield
