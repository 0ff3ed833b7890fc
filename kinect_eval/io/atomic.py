"""Outputs are written whole or not at all: write to a temporary file beside, then rename.

One file: :func:`atomic_path` (and :func:`write_text`, :func:`write_bytes`). A folder of
outputs (a run's results, a simulated session): :func:`staged_folder`, which fills a hidden
staging folder ``.NAME.stage-XXXXXXXX`` beside ``NAME`` and swaps it in by one rename.

What survives what (``docs/run.md``, "What survives what"):

* **A kill at any instant** (SIGKILL, a power cut): the output folder is either as it was
  (absent, or the previous complete output) or the new complete one. A folder already
  there is swapped with the staging folder by one ``renameat2(RENAME_EXCHANGE)`` (Linux;
  elsewhere two renames, an interrupted pair put back by the next run). What a killed
  run leaves beside the folder (its staging folder, temporary files, the old folder of a
  swap) is removed by the next run of the same output, once it holds the lock.
* **Two runs, one output**: a run holds an exclusive ``flock`` on ``.NAME.lock`` beside
  the folder from its first check to its last rename (:func:`output_lock`); the lock file
  says who holds it (pid, host, start time, command). A second run fails at once with
  :class:`~kinect_eval.errors.OutputBusy` naming the first, or waits (``wait=True``). The
  kernel releases the lock of a process that dies, so a killed run's lock never blocks.
* **No room** (a full disk, a quota, ``ulimit -f``): the write raises; the staging folder
  is removed and :class:`~kinect_eval.errors.OutputWriteError` names the output. A file
  that reaches the file-size limit exactly is taken as cut short (a writer that does not
  check its writes, as ezc3d's, would otherwise leave it truncated).

``KINECT_EVAL_FAULT_PAUSE=POINT`` or ``POINT:NAME`` (``commit``, ``exchanged``, ``aside``) stops
the process (SIGSTOP) at that point of the final rename (of the output named ``NAME`` only),
for the tests that kill a run there (``tests/faults``).
"""

from __future__ import annotations

import contextlib
import ctypes
import errno
import fcntl
import json
import os
import re
import resource
import shutil
import signal
import socket
import sys
import tempfile
import time
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path

from kinect_eval.errors import OutputBusy, OutputError, OutputWriteError

__all__ = ["FAULT_PAUSE_ENV", "ROOM_ERRNOS", "atomic_path", "check_output_location",
    "commit_stage", "is_room_error", "lock_file", "output_lock", "prepare_output_dir",
    "remove_leftovers", "resolve_output_dir", "resumable_stage", "staged_folder",
    "write_bytes", "write_text"]

#: errno values of a write that failed for want of room (disk, quota, file-size limit)
ROOM_ERRNOS = frozenset({errno.ENOSPC, errno.EFBIG, errno.EDQUOT})
#: environment variable naming a point of the final rename where the process stops itself
FAULT_PAUSE_ENV = "KINECT_EVAL_FAULT_PAUSE"

_RAND = r"[a-z0-9_]{8}"  # tempfile's random part
_STAGE_IN_PATH = re.compile(rf"^\..+\.(stage-{_RAND}|partial)$")


def is_room_error(exc: BaseException) -> bool:
    """Whether ``exc`` is a write that failed for want of room (:data:`ROOM_ERRNOS`)."""
    return isinstance(exc, OSError) and exc.errno in ROOM_ERRNOS


def _inside_stage(path: Path) -> bool:
    return any(_STAGE_IN_PATH.match(p.name) for p in path.parents)


def _check_size_limit(path: Path) -> None:
    """Raise ``EFBIG`` when ``path`` reached the file-size limit (``ulimit -f``): a write past
    it failed, and a writer that ignores write errors left it cut short."""
    soft, _ = resource.getrlimit(resource.RLIMIT_FSIZE)
    if soft == resource.RLIM_INFINITY:
        return
    if path.is_file() and path.stat().st_size >= soft:
        raise OSError(errno.EFBIG, os.strerror(errno.EFBIG), str(path))


@contextlib.contextmanager
def atomic_path(path: str | Path) -> Iterator[Path]:
    """Yield a temporary path in the target's folder; rename it onto ``path`` on success.

    On any exception the temporary file is removed and ``path`` is left untouched. A write
    that failed for want of room raises :class:`OutputWriteError` naming ``path`` (inside a
    staging folder: an ``OSError`` naming it, which the folder's writer turns into one
    naming the output folder).
    """
    target = Path(path)
    try:
        target.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp_name = tempfile.mkstemp(prefix=f".{target.name}.", suffix=".tmp",
                                        dir=target.parent)
    except OSError as exc:
        if is_room_error(exc):
            _raise_room(target, exc)
        raise OutputError(f"{target.parent}: cannot create folder: {exc.strerror}") from None
    os.close(fd)
    tmp = Path(tmp_name)
    # mkstemp creates 0600; give the result the permissions a plain open() would.
    umask = os.umask(0)
    os.umask(umask)
    os.chmod(tmp, 0o666 & ~umask)
    try:
        yield tmp
        _check_size_limit(tmp)
        os.replace(tmp, target)
    except BaseException as exc:
        with contextlib.suppress(FileNotFoundError):
            tmp.unlink()
        if is_room_error(exc):
            _raise_room(target, exc)  # type: ignore[arg-type]
        raise


def _raise_room(target: Path, exc: OSError) -> None:
    if _inside_stage(target):
        raise OSError(exc.errno, exc.strerror, str(target)) from None
    raise OutputWriteError(target, exc.strerror or os.strerror(exc.errno or 0)) from None


def write_text(path: str | Path, text: str) -> None:
    """Write ``text`` (UTF-8, ``\\n`` newlines) to ``path`` atomically."""
    with atomic_path(path) as tmp:
        tmp.write_text(text, encoding="utf-8", newline="\n")


def write_bytes(path: str | Path, data: bytes) -> None:
    """Write ``data`` to ``path`` atomically."""
    with atomic_path(path) as tmp:
        tmp.write_bytes(data)


# --------------------------------------------------------------------------- the lock


@dataclass
class _Held:
    fd: int
    path: Path
    depth: int
    pid: int


_HELD: dict[str, _Held] = {}


def _key(out: Path) -> str:
    parent = Path(os.path.abspath(out)).parent
    with contextlib.suppress(OSError):
        parent = Path(os.path.realpath(parent))
    return str(parent / out.name)


def lock_file(out_dir: str | Path) -> Path:
    """The lock file of the output ``out_dir``: ``.NAME.lock`` beside it."""
    out = Path(out_dir)
    return Path(os.path.abspath(out)).parent / f".{out.name}.lock"


def _forget_locks_in_child() -> None:
    """A forked child must not hold its parent's output locks: close its copies of their file
    descriptors (the parent's lock stays: ``flock`` belongs to the open file, which the
    parent keeps open)."""
    for h in _HELD.values():
        with contextlib.suppress(OSError):
            os.close(h.fd)
    _HELD.clear()


if hasattr(os, "register_at_fork"):
    os.register_at_fork(after_in_child=_forget_locks_in_child)


def _holder_text(path: Path) -> str:
    """Who holds the lock ``path`` (what it wrote in it), in words."""
    info: dict[str, object] = {}
    for _ in range(20):  # the holder writes it right after taking the lock
        with contextlib.suppress(OSError, ValueError):
            info = json.loads(path.read_text(encoding="utf-8"))
            break
        time.sleep(0.05)
    if not info:
        return "another process"
    return (f"pid {info.get('pid')} on {info.get('host')}, started {info.get('started')} "
            f"({info.get('command')})")


def _acquire(path: Path, out: Path, wait: bool, on_wait: Callable[[str], None] | None) -> int:
    while True:
        fd = os.open(path, os.O_RDWR | os.O_CREAT | os.O_CLOEXEC, 0o644)
        try:
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except BlockingIOError:
                who = _holder_text(path)
                if not wait:
                    raise OutputBusy(f"{out}: another kinect-eval run is writing it ({who}); "
                                     "give --wait to wait for it to finish") from None
                if on_wait is not None:
                    on_wait(who)
                    on_wait = None
                fcntl.flock(fd, fcntl.LOCK_EX)
            # the holder removes the file when it releases it: lock the file that is there
            st = os.fstat(fd)
            try:
                now = os.stat(path)
            except FileNotFoundError:
                now = None
            if now is not None and (now.st_dev, now.st_ino) == (st.st_dev, st.st_ino):
                return fd
        except BaseException:
            os.close(fd)
            raise
        os.close(fd)


@contextlib.contextmanager
def output_lock(out_dir: str | Path, *, wait: bool = False,
                on_wait: Callable[[str], None] | None = None) -> Iterator[None]:
    """Hold the output ``out_dir``'s lock (``.NAME.lock`` beside it) for the block.

    Exclusive between processes (``fcntl.flock``), re-entrant within one (a command takes it
    before its long work, its writer again at the end). Another holder: raises
    :class:`OutputBusy` naming it, or with ``wait`` blocks until it is released
    (``on_wait(who)`` is called once first). Once held, what dead runs of this output left
    beside it is removed (:func:`remove_leftovers`). The lock file records the holder (pid,
    host, start time, command) and is removed on release; the kernel releases the lock of
    a process that dies, so a stale lock never blocks.
    """
    out = Path(out_dir)
    key = _key(out)
    held = _HELD.get(key)
    if held is not None and held.pid == os.getpid():
        held.depth += 1
        try:
            yield
        finally:
            held.depth -= 1
        return
    path = lock_file(out)
    # the folders the lock has to create: removed again on release when no output came of
    # the run (a refused or failed run leaves the disk as it found it)
    made = [d for d in (path.parent, *path.parent.parents) if not os.path.lexists(d)]
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        fd = _acquire(path, out, wait, on_wait)
    except OSError as exc:
        raise OutputError(f"{out}: cannot create its lock file {path.name}: "
                          f"{exc.strerror}") from None
    try:
        info = {"pid": os.getpid(), "host": socket.gethostname(),
                "started": time.strftime("%Y-%m-%d %H:%M:%S %z"),
                "command": " ".join([Path(sys.argv[0]).name, *sys.argv[1:]])[:500]}
        with contextlib.suppress(OSError):
            os.ftruncate(fd, 0)
            os.pwrite(fd, json.dumps(info).encode("utf-8"), 0)
        _HELD[key] = _Held(fd=fd, path=path, depth=1, pid=os.getpid())
        remove_leftovers(out)
        yield
    finally:
        _HELD.pop(key, None)
        with contextlib.suppress(OSError):
            path.unlink()  # while still held: a waiter then sees another file and retries
        os.close(fd)
        if not os.path.lexists(out):
            for d in made:  # deepest first; a folder something else wrote into stays
                with contextlib.suppress(OSError):
                    d.rmdir()


def _leftover_patterns(name: str) -> tuple[re.Pattern[str], re.Pattern[str], re.Pattern[str]]:
    n = re.escape(name)
    return (re.compile(rf"^\.{n}\.stage-{_RAND}$"), re.compile(rf"^\.{n}\.old-{_RAND}$"),
            re.compile(rf"^\.{n}\.{_RAND}\.tmp(\.c3d)?$"))


def remove_leftovers(out_dir: str | Path) -> list[Path]:
    """Remove what killed runs of the output ``out_dir`` left beside it: staging folders
    ``.NAME.stage-*``, temporary files ``.NAME.*.tmp``, the old folder ``.NAME.old-*`` of a
    swap cut between its two renames (put back as ``NAME`` when ``NAME`` is missing: the
    output as it was). Call it holding the lock (:func:`output_lock` does). Returns what it
    removed or restored. A resumable stage (:func:`resumable_stage`) is left alone."""
    out = Path(out_dir)
    parent = Path(os.path.abspath(out)).parent
    stage_re, old_re, tmp_re = _leftover_patterns(out.name)
    try:
        names = sorted(os.listdir(parent))
    except OSError:
        return []
    done: list[Path] = []
    for n in names:
        p = parent / n
        if old_re.match(n):
            if not os.path.lexists(out):
                os.rename(p, out)
            else:
                shutil.rmtree(p, ignore_errors=True)
            done.append(p)
    for n in names:
        p = parent / n
        if stage_re.match(n) and p.is_dir() and not p.is_symlink():
            shutil.rmtree(p, ignore_errors=True)
            done.append(p)
        elif tmp_re.match(n) and not p.is_dir():
            with contextlib.suppress(OSError):
                p.unlink()
                done.append(p)
    return done


# --------------------------------------------------------------------------- folders


def _pause(point: str, out: Path) -> None:
    """Stop here (SIGSTOP) when :data:`FAULT_PAUSE_ENV` is ``point`` or ``point:NAME`` with
    ``NAME`` the output's name (fault tests)."""
    if os.environ.get(FAULT_PAUSE_ENV) in (point, f"{point}:{out.name}"):
        os.kill(os.getpid(), signal.SIGSTOP)


_RENAME_EXCHANGE = 2
_AT_FDCWD = -100


def _exchange(a: Path, b: Path) -> bool:
    """Swap the two paths atomically (Linux ``renameat2(RENAME_EXCHANGE)``); False where the
    system or the file system cannot."""
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        fn = libc.renameat2
    except (OSError, AttributeError):
        return False
    fn.argtypes = [ctypes.c_int, ctypes.c_char_p, ctypes.c_int, ctypes.c_char_p,
                   ctypes.c_uint]
    if fn(_AT_FDCWD, os.fsencode(a), _AT_FDCWD, os.fsencode(b), _RENAME_EXCHANGE) == 0:
        return True
    err = ctypes.get_errno()
    if err in (errno.EINVAL, errno.ENOSYS, errno.ENOTSUP, errno.EOPNOTSUPP):
        return False
    raise OSError(err, os.strerror(err), str(b))


def commit_stage(stage: str | Path, out_dir: str | Path) -> None:
    """Put the complete folder ``stage`` in place of ``out_dir`` (beside it, same file system).

    ``out_dir`` missing: one rename. There: one atomic swap (the old folder, now at
    ``stage``, is then removed), else, where the file system cannot swap, two renames
    (``out_dir`` aside as ``.NAME.old-*``, then ``stage`` onto it; a pair cut by a kill is
    put back by the next run's :func:`remove_leftovers`). At every instant ``out_dir`` is
    the old folder or the new one, or (the two-rename case only) missing until the next run.
    """
    stage, out = Path(stage), Path(out_dir)
    _pause("commit", out)
    if not os.path.lexists(out):
        try:
            os.rename(stage, out)
            return
        except OSError as exc:
            if exc.errno not in (errno.EEXIST, errno.ENOTEMPTY):
                raise
    if _exchange(stage, out):
        _pause("exchanged", out)
        shutil.rmtree(stage, ignore_errors=True)
        return
    old = Path(tempfile.mkdtemp(prefix=f".{out.name}.old-", dir=out.parent))
    os.rename(out, old)  # onto the empty folder just made
    try:
        _pause("aside", out)
        os.rename(stage, out)
    except BaseException:
        os.rename(old, out)
        raise
    shutil.rmtree(old, ignore_errors=True)


def resumable_stage(out_dir: str | Path) -> Path:
    """The staging folder of an output that a later run may continue (``kinect-eval cohort
    --resume``): ``.NAME.partial`` beside ``out_dir``, a fixed name so the next run finds it.
    Renamed onto ``out_dir`` by :func:`commit_stage` when complete."""
    out = Path(out_dir)
    return Path(os.path.abspath(out)).parent / f".{out.name}.partial"


@contextlib.contextmanager
def staged_folder(out_dir: str | Path) -> Iterator[Path]:
    """Yield a hidden staging folder beside ``out_dir``; on success it replaces ``out_dir``.

    The caller writes every output into the yielded folder. When the block ends without an
    exception, the staging folder is put in place of ``out_dir`` (:func:`commit_stage`, so
    ``out_dir`` is never half-written); on any exception the staging folder is removed and
    ``out_dir`` is left as it was. The output's lock (:func:`output_lock`) is held
    throughout: a second writer fails (or waits, if it took the lock with ``wait``) instead
    of mixing two outputs. A write that fails for want of room raises
    :class:`OutputWriteError` naming ``out_dir``. Whether an existing, non-empty ``out_dir``
    may be replaced is the caller's decision (its ``--force``). A symbolic link
    ``out_dir`` to a folder: its target is written (:func:`resolve_output_dir`).
    """
    out = resolve_output_dir(out_dir)
    parent = Path(os.path.abspath(out)).parent
    with output_lock(out):
        try:
            parent.mkdir(parents=True, exist_ok=True)
            stage = Path(tempfile.mkdtemp(prefix=f".{out.name}.stage-", dir=parent))
            stage.chmod(0o755)  # mkdtemp makes 0700; a results folder is a plain folder
        except OSError as exc:
            if is_room_error(exc):
                raise OutputWriteError(out, _room_reason(exc, parent)) from None
            raise OutputError(f"{out}: cannot create the output folder: "
                              f"{exc.strerror}") from None
        try:
            yield stage
            for f in _files(stage):
                _check_size_limit(f)
            commit_stage(stage, out)
        except OutputWriteError as exc:
            shutil.rmtree(stage, ignore_errors=True)
            raise OutputWriteError(out, exc.reason) from None
        except OSError as exc:
            shutil.rmtree(stage, ignore_errors=True)
            if is_room_error(exc):
                raise OutputWriteError(out, _room_reason(exc, stage)) from None
            raise
        except BaseException:
            shutil.rmtree(stage, ignore_errors=True)
            raise


def _files(root: Path) -> Iterable[Path]:
    for d, _, names in os.walk(root):
        for n in names:
            yield Path(d) / n


def _room_reason(exc: OSError, stage: Path) -> str:
    """``No space left on device (writing fused/x.csv)``: the file relative to the output."""
    why = exc.strerror or os.strerror(exc.errno or 0)
    if exc.filename:
        f = Path(os.fsdecode(exc.filename))
        with contextlib.suppress(ValueError):
            why += f" (writing {f.relative_to(stage)})"
    return why


# --------------------------------------------------------------------------- checks


def resolve_output_dir(out_dir: str | Path) -> Path:
    """The folder a run writes: ``out_dir``, or the folder a symbolic link ``out_dir`` points
    to (a link to an empty folder is a valid output location; its target is filled).
    A path the system refuses (a name too long, a parent that is a file) raises
    :class:`OutputError` in one line."""
    p = Path(out_dir)
    try:
        os.lstat(p)
    except FileNotFoundError:
        return p
    except OSError as exc:
        raise OutputError(f"{p}: cannot be an output folder: "
                          f"{exc.strerror or type(exc).__name__}") from None
    if p.is_symlink():
        target = Path(os.path.realpath(p))
        if target.is_dir():
            return target
        if target.exists():
            raise OutputError(f"{p}: a symbolic link to {target}, which is not a folder")
        raise OutputError(f"{p}: a symbolic link to {target}, which does not exist")
    return p


def prepare_output_dir(out_dir: str | Path, *, force: bool = False,
                       inputs: Iterable[str | Path] = (), replaceable: bool = False) -> Path:
    """Check ``--out`` before any long work; returns the folder to write (a link's target).

    One-line :class:`OutputError` s naming the path as given (a link: "LINK (a link to
    TARGET)"): a name the system refuses, a file in its place, a non-empty folder without
    ``force`` (or ``replaceable``: the caller knows its contents are its own previous
    output), an output containing or inside one of ``inputs`` (inputs are never written), a
    location that cannot be written (:func:`check_output_location`).
    """
    given = Path(out_dir)
    out = resolve_output_dir(given)
    name = str(given) if out == given else f"{given} (a link to {out})"
    if out.exists() and not out.is_dir():
        raise OutputError(f"{name}: exists and is not a folder")
    res = out.resolve()
    for src in inputs:
        sp = Path(src).resolve()
        if res == sp or sp in res.parents or res in sp.parents:
            raise OutputError(f"{name}: the output folder must not contain or be inside the "
                              f"session folder {src} (inputs are never touched)")
    if out.is_dir() and any(out.iterdir()) and not (force or replaceable):
        raise OutputError(f"{name}: folder exists and is not empty (use --force to replace "
                          "its contents)")
    check_output_location(out, name=name)
    return out


def check_output_location(out_dir: str | Path, *, name: str | None = None) -> None:
    """Check, before any long work, that the output folder can be created and written.

    Creates the missing parent folders and a staging folder beside ``out_dir`` (as the writer
    will), writes a probe file in it, then removes everything it created. Raises
    :class:`OutputError` in one line: a parent that is a file, a read-only or special file
    system (``/sys``, ``/proc``), a name too long for the file system, no permission.
    ``name``: how the messages name the folder (default ``out_dir``).
    """
    p = Path(out_dir)
    name = name or str(p)
    try:
        if p.exists() and not p.is_dir():
            raise OutputError(f"{name}: exists and is not a folder")
    except OSError as exc:
        raise OutputError(f"{name}: cannot be an output folder: {exc.strerror}") from None
    parent = Path(os.path.abspath(p)).parent
    missing: list[Path] = []
    anc = parent
    while not anc.exists() and anc != anc.parent:
        missing.append(anc)
        anc = anc.parent
    if not anc.is_dir():
        raise OutputError(f"{name}: cannot create the output folder: {anc} is not a folder")
    created: list[Path] = []
    try:
        for d in reversed(missing):
            d.mkdir()
            created.append(d)
        stage = Path(tempfile.mkdtemp(prefix=f".{p.name}.stage-", dir=parent))
        try:
            (stage / "probe.tmp").write_bytes(b"kinect-eval output probe\n")
        finally:
            with contextlib.suppress(OSError):
                (stage / "probe.tmp").unlink()
            with contextlib.suppress(OSError):
                stage.rmdir()
    except OSError as exc:
        why = exc.strerror or type(exc).__name__
        raise OutputError(f"{name}: cannot write the output folder here: {why}") from None
    finally:
        for d in reversed(created):
            with contextlib.suppress(OSError):
                d.rmdir()
