"""Stopping a command cleanly: SIGINT (Ctrl-C), SIGTERM, and the processes it started.

:func:`install` (called by the console entry point, not by :func:`kinect_eval.cli.main.main`,
so that tests calling ``main`` in-process keep their own handlers) makes the process:

* on SIGINT or SIGTERM, kill every process it started (the worker processes, the C3D
  writer's children; SIGKILL: their work goes into a staging folder that is discarded
  anyway), then raise :class:`~kinect_eval.errors.Interrupted` in the main thread: the
  staging folders are removed on the way out and the CLI prints one line and exits with
  ``128 + signal`` (130, 143). Should the way out take more than :data:`DEADLINE_S` (a
  long call in C, a stuck clean-up), a watchdog thread prints the line and ends the
  process with the same code; what is left beside the output is removed by its next run.
* ignore SIGXFSZ, so that a write past the file-size limit (``ulimit -f``) fails with
  ``EFBIG`` (a one-line error naming the output) instead of killing the process.
* give every child it forks (from its main thread) ``PR_SET_PDEATHSIG``: a child dies with
  its parent, so a killed run (SIGKILL) leaves no worker writing on.
"""

from __future__ import annotations

import contextlib
import ctypes
import os
import signal
import sys
import threading
import time
from pathlib import Path

from kinect_eval.errors import Interrupted

__all__ = ["DEADLINE_S", "descendants", "exit_now", "install", "interrupted", "kill_descendants",
           "message", "reported"]

#: seconds from the signal to the end of the process at the latest
DEADLINE_S = 1.0
_PR_SET_PDEATHSIG = 1


class _State:
    main_pid = 0
    signalled = 0
    reported = False
    fork_from_main = False
    fork_parent = 0
    hooks = False


_S = _State()


def message(exc: Interrupted) -> str:
    """The one line printed for an interrupted command."""
    text = f"{exc}: stopped; no half-written output is left"
    return f"{text}; {exc.hint}" if exc.hint else text


def interrupted() -> bool:
    """Whether a SIGINT or SIGTERM arrived."""
    return bool(_S.signalled)


def exit_now(code: int) -> None:
    """End the process at once with ``code`` (standard streams flushed, no finalization)."""
    for stream in (sys.stdout, sys.stderr):
        with contextlib.suppress(Exception):
            stream.flush()
    os._exit(code)


def reported() -> None:
    """The CLI printed the message: the watchdog must not print it again."""
    _S.reported = True


def descendants(pid: int | None = None) -> list[int]:
    """Every living process under ``pid`` (default: this one), children first (``/proc``)."""
    root = os.getpid() if pid is None else pid
    children: dict[int, list[int]] = {}
    for entry in os.listdir("/proc") if os.path.isdir("/proc") else ():
        if not entry.isdigit():
            continue
        with contextlib.suppress(OSError, ValueError, IndexError):
            stat = Path(f"/proc/{entry}/stat").read_text()
            ppid = int(stat[stat.rindex(")") + 2:].split()[1])
            children.setdefault(ppid, []).append(int(entry))
    out: list[int] = []
    todo = [root]
    while todo:
        for c in children.get(todo.pop(), []):
            out.append(c)
            todo.append(c)
    return out


def kill_descendants() -> None:
    """SIGKILL every process this one started, and theirs."""
    for pid in descendants():
        with contextlib.suppress(OSError):
            os.kill(pid, signal.SIGKILL)


def _deadline(exc: Interrupted) -> None:
    time.sleep(DEADLINE_S)
    kill_descendants()
    if not _S.reported:
        with contextlib.suppress(OSError):
            os.write(2, (message(exc) + "\n").encode("utf-8", "replace"))
    os._exit(exc.exit_code)


def _on_signal(signum: int, frame: object) -> None:
    if os.getpid() != _S.main_pid:  # a child that kept the handler: just stop
        os._exit(128 + signum)
    if _S.signalled:  # the first signal is being handled; the watchdog is running
        return
    _S.signalled = signum
    kill_descendants()
    exc = Interrupted(signum)
    threading.Thread(target=_deadline, args=(exc,), name="kinect-eval-deadline",
                     daemon=True).start()
    raise exc


def _before_fork() -> None:
    _S.fork_from_main = threading.current_thread() is threading.main_thread()
    _S.fork_parent = os.getpid()


def _after_fork_in_child() -> None:
    """A forked child: default SIGINT/SIGTERM (its parent handles them and kills it), and
    dies with its parent when forked from the parent's main thread (a thread's death would
    kill a child forked from it)."""
    for sig in (signal.SIGINT, signal.SIGTERM):
        with contextlib.suppress(ValueError, OSError):
            signal.signal(sig, signal.SIG_DFL)
    if not _S.fork_from_main:
        return
    with contextlib.suppress(OSError, AttributeError):
        libc = ctypes.CDLL(None, use_errno=True)
        libc.prctl(_PR_SET_PDEATHSIG, int(signal.SIGKILL), 0, 0, 0)
    if os.getppid() != _S.fork_parent:  # the parent died before prctl took effect
        os._exit(1)


def install() -> None:
    """Install the handlers in this (the command's main) process; see the module's doc."""
    _S.main_pid = os.getpid()
    _S.signalled = 0
    _S.reported = False
    signal.signal(signal.SIGINT, _on_signal)
    signal.signal(signal.SIGTERM, _on_signal)
    if hasattr(signal, "SIGXFSZ"):
        signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
    if not _S.hooks and hasattr(os, "register_at_fork") and sys.platform.startswith("linux"):
        os.register_at_fork(before=_before_fork, after_in_child=_after_fork_in_child)
        _S.hooks = True
