"""One exception hierarchy. Only the CLI turns these into a message and an exit code."""

from __future__ import annotations

import contextlib
from collections.abc import Iterator
from pathlib import Path

__all__ = ["CalibrationError", "FusionError", "InputFileError", "Interrupted", "KinectEvalError",
    "ManifestError", "MarkerSetError", "ModelError", "OutputBusy", "OutputError",
    "OutputWriteError", "ResourceError", "RunStageError", "UnknownFormatError",
    "ValidationFailed", "run_context"]


class KinectEvalError(Exception):
    """Base of every error a user's input or request can cause."""

    exit_code = 1


class InputFileError(KinectEvalError):
    """A file that cannot be read as what it should be. The message names the file."""

    def __init__(self, path: str | Path | None, problem: str) -> None:
        self.path = Path(path) if path is not None else None
        self.problem = problem
        where = f"{self.path}: " if self.path is not None else ""
        super().__init__(f"{where}{problem}")


class UnknownFormatError(InputFileError):
    """A file whose layout matches none of the known layouts."""


class ManifestError(KinectEvalError):
    """A session manifest that does not follow the schema (names the file and the key)."""


class MarkerSetError(KinectEvalError):
    """A marker set that does not fit a recording (names the landmark and the labels)."""


class ModelError(KinectEvalError):
    """A human model file that cannot be turned into a kinematic model."""


class CalibrationError(KinectEvalError):
    """Two recordings that cannot be calibrated against each other."""


class FusionError(KinectEvalError):
    """Recordings that cannot be fused (no usable frames, no common joints...)."""


class OutputError(KinectEvalError):
    """An output location that cannot be written (exists and is not empty, ...)."""


class OutputBusy(OutputError):
    """An output folder another process is writing at this moment (it holds the folder's
    lock); the message names that process (pid, host, start time, command)."""


class OutputWriteError(OutputError):
    """An output that could not be written for want of room: a full disk (``ENOSPC``), a
    quota (``EDQUOT``) or the file-size limit (``EFBIG``, ``ulimit -f``). Nothing was left
    in its place. ``path`` the output, ``reason`` what failed (one line)."""

    def __init__(self, path: str | Path, reason: str) -> None:
        self.path = Path(path)
        self.reason = reason
        super().__init__(f"{self.path}: cannot write the output: {reason}; nothing was "
                         "written there")

    def __reduce__(self) -> tuple[type, tuple[str, str]]:  # crosses process boundaries
        return (type(self), (str(self.path), self.reason))


class ValidationFailed(KinectEvalError):
    """A session with one or more problems; ``problems`` lists them all."""

    def __init__(self, problems: list[str]) -> None:
        self.problems = list(problems)
        super().__init__(f"{len(self.problems)} problem(s):\n" + "\n".join(self.problems))


class ResourceError(KinectEvalError):
    """A request this machine cannot serve (a run needing more memory than it has)."""


class RunStageError(KinectEvalError):
    """An error raised while a run evaluates a trial, prefixed with the trial, the sensor and
    the file it concerns; the original error is its ``__cause__``. One message argument, so it
    crosses process boundaries (``--jobs``)."""


@contextlib.contextmanager
def run_context(where: str) -> Iterator[None]:
    """Re-raise any :class:`KinectEvalError` inside as :class:`RunStageError` ``"{where}: {msg}"``
    (an error already carrying a context is passed through unchanged)."""
    try:
        yield
    except RunStageError:
        raise
    except KinectEvalError as exc:
        raise RunStageError(f"{where}: {exc}") from exc


class CohortError(KinectEvalError):
    """A cohort manifest that does not follow the schema (names the file and the key), or a
    cohort some of whose sessions failed (``kinect-eval cohort`` exits with this code)."""


class Interrupted(BaseException):  # noqa: N818 - a stop request, not an error of the input
    """The process was asked to stop: SIGINT (Ctrl-C) or SIGTERM.

    Not a :class:`KinectEvalError` but a :class:`BaseException`, like ``KeyboardInterrupt``:
    no ``except Exception`` on the way may take it for a failed step and go on. Every output
    being staged is discarded on the way out. The CLI turns it into one line on stderr and
    the exit code ``128 + signal`` (130 for SIGINT, 143 for SIGTERM). ``hint``: a sentence
    the CLI adds (how to continue, e.g. ``--resume``).
    """

    def __init__(self, signum: int) -> None:
        import signal

        self.signum = int(signum)
        self.exit_code = 128 + self.signum
        self.hint = ""
        try:
            name = signal.Signals(self.signum).name
        except ValueError:
            name = f"signal {self.signum}"
        super().__init__(f"interrupted by {name}")

    def __reduce__(self) -> tuple[type, tuple[int]]:
        return (type(self), (self.signum,))
