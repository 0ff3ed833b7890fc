"""Helpers of the faults tier (``make test-faults``, ``pytest -m faults``): real
``kinect-eval`` processes killed, interrupted, starved of room, run twice at once, resumed,
given read-only inputs.

Every test here starts the CLI as a subprocess (``python -m kinect_eval.cli.main``) on a
small simulated session (one 4 s squat trial) or a 3-subject cohort of such sessions, and
checks what is left on disk. Random instants come from seeded ``numpy.random.Generator`` s.
Each test module marks itself ``faults`` (``pytestmark``).
"""

from __future__ import annotations

import hashlib
import json
import os
import signal
import subprocess
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

#: the command line of the CLI, as a user's shell would start it
KE = [sys.executable, "-m", "kinect_eval.cli.main"]
#: the short trials of every simulated session here (kinect-eval simulate options)
SHORT = ["--tasks", "squat", "--repetitions", "1", "--duration-s", "4"]
#: the small session every run here uses
SMALL = ["--protocol", "colombel2020", *SHORT]
#: seconds a command may take to stop after SIGINT / SIGTERM
STOP_S = 2.0


@dataclass
class Proc:
    """A started command: its process, its stderr file, when it started."""

    popen: subprocess.Popen
    err_path: Path
    t0: float

    @property
    def pid(self) -> int:
        return self.popen.pid

    def wait(self, timeout: float = 600.0) -> int:
        return self.popen.wait(timeout=timeout)

    @property
    def stderr(self) -> str:
        return self.err_path.read_text(encoding="utf-8", errors="replace")

    @property
    def stdout(self) -> str:
        return self.err_path.with_suffix(".out").read_text(encoding="utf-8", errors="replace")


_N = [0]


def start(args: Sequence[str], logs: Path, *, env: dict[str, str] | None = None,
          prefix: Sequence[str] = ()) -> Proc:
    """``kinect-eval ARGS`` started in its own session, stdout/stderr into files in ``logs``."""
    _N[0] += 1
    logs.mkdir(parents=True, exist_ok=True)
    err = logs / f"cmd{_N[0]:03d}.err"
    full_env = {k: v for k, v in os.environ.items() if k != "KINECT_EVAL_FAULT_PAUSE"}
    full_env.update(env or {})
    with open(err.with_suffix(".out"), "wb") as out_fh, open(err, "wb") as err_fh:
        p = subprocess.Popen([*prefix, *KE, *args], stdout=out_fh, stderr=err_fh,
                             stdin=subprocess.DEVNULL, env=full_env, start_new_session=True)
    return Proc(p, err, time.monotonic())


def run(args: Sequence[str], logs: Path, **kw) -> Proc:
    """Start ``kinect-eval ARGS`` and wait for it."""
    p = start(args, logs, **kw)
    p.wait()
    return p


def ok(p: Proc) -> Proc:
    assert p.popen.returncode == 0, p.stderr
    return p


def wait_until(pred: Callable[[], bool], timeout: float = 300.0, step: float = 0.05) -> bool:
    t_end = time.monotonic() + timeout
    while time.monotonic() < t_end:
        if pred():
            return True
        time.sleep(step)
    return False


def stopped(pid: int) -> bool:
    """Whether ``pid`` is stopped (SIGSTOP: state T)."""
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return False
    return stat[stat.rindex(")") + 2] in "Tt"


def kill_at(p: Proc, t_s: float, sig: int = signal.SIGKILL) -> float:
    """Send ``sig`` to ``p`` ``t_s`` seconds after it started (at once if later). Returns the
    instant it was sent (seconds since start), or -1 if the process had ended first."""
    while time.monotonic() - p.t0 < t_s:
        if p.popen.poll() is not None:
            return -1.0
        time.sleep(0.01)
    if p.popen.poll() is not None:
        return -1.0
    sent = time.monotonic() - p.t0
    os.kill(p.pid, sig)
    return sent


def kill_when_paused(p: Proc, timeout: float = 300.0) -> None:
    """Wait until ``p`` stopped itself (``KINECT_EVAL_FAULT_PAUSE``), then SIGKILL it."""
    assert wait_until(lambda: stopped(p.pid) or p.popen.poll() is not None, timeout), \
        "the command never reached its pause point"
    assert p.popen.poll() is None, f"ended before its pause point: {p.stderr}"
    os.kill(p.pid, signal.SIGKILL)
    p.wait()


def descendants(pid: int) -> list[tuple[int, str]]:
    """The living processes under ``pid`` (read here from /proc, independently of the CLI's
    own helper), each with its start time (to tell a reused pid)."""
    kids: dict[int, list[int]] = {}
    starts: dict[int, str] = {}
    for e in os.listdir("/proc"):
        if not e.isdigit():
            continue
        try:
            stat = Path(f"/proc/{e}/stat").read_text()
        except OSError:
            continue
        fields = stat[stat.rindex(")") + 2:].split()
        kids.setdefault(int(fields[1]), []).append(int(e))
        starts[int(e)] = fields[19]
    out, todo = [], [pid]
    while todo:
        for c in kids.get(todo.pop(), []):
            out.append((c, starts[c]))
            todo.append(c)
    return out


def alive(procs: list[tuple[int, str]]) -> list[int]:
    """Those of ``procs`` still running (a zombie or a reused pid is not)."""
    left = []
    for pid, start_time in procs:
        try:
            stat = Path(f"/proc/{pid}/stat").read_text()
        except OSError:
            continue
        fields = stat[stat.rindex(")") + 2:].split()
        if fields[19] == start_time and fields[0] != "Z":
            left.append(pid)
    return left


def tree(root: Path) -> dict[str, str]:
    """Every file under ``root``: relative path -> sha256 (empty if ``root`` is absent)."""
    if not root.exists():
        return {}
    return {str(p.relative_to(root)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(root.rglob("*")) if p.is_file()}


def stamps(root: Path) -> dict[str, tuple[str, int]]:
    """Every file and folder under ``root`` with its sha256 (files) and mtime (ns)."""
    out = {}
    for p in sorted([root, *root.rglob("*")]):
        digest = hashlib.sha256(p.read_bytes()).hexdigest() if p.is_file() else "dir"
        out[str(p.relative_to(root))] = (digest, p.stat().st_mtime_ns)
    return out


def beside(out: Path) -> list[str]:
    """What is left beside ``out``: the hidden names of its staging folders, locks, temps."""
    if not out.parent.exists():
        return []
    return sorted(n for n in os.listdir(out.parent) if n.startswith(f".{out.name}."))


def one_line(text: str) -> str:
    """The single non-warning line of a command's stderr (asserts there is one)."""
    lines = [ln for ln in text.splitlines() if ln.strip() and not ln.startswith("warning: ")]
    assert len(lines) == 1, text
    assert "Traceback" not in text, text
    return lines[0]


def run_json(out: Path) -> dict:
    return json.loads((out / "run.json").read_text(encoding="utf-8"))


NSRUN = Path(__file__).with_name("nsrun.py")


def namespaces_reason() -> str | None:
    """Why a private mount namespace with a tmpfs and a read-only bind mount cannot be made
    here (None: it can): ``unshare --mount`` needs root (CAP_SYS_ADMIN)."""
    import shutil

    if shutil.which("unshare") is None or shutil.which("mount") is None:
        return "no unshare/mount on this machine"
    probe = subprocess.run(["unshare", "--mount", "--propagation", "private", "--", "sh", "-c",
                            "d=$(mktemp -d) && mount -t tmpfs -o size=64k tmpfs $d && "
                            "mount --bind $d $d && mount -o remount,bind,ro $d"],
                           capture_output=True, text=True)
    if probe.returncode != 0:
        return ("cannot make a private mount namespace with a tmpfs and a read-only bind "
                f"mount (unshare --mount: {probe.stderr.strip() or probe.returncode}); "
                "needs root")
    return None


def run_in_namespace(args: Sequence[str], logs: Path, *, tmpfs: Sequence[tuple[Path, str]] = (),
                     ro: Sequence[Path] = ()) -> tuple[Proc, dict]:
    """``kinect-eval ARGS`` in a private mount namespace (:mod:`nsrun`): returns the process
    and its report (``rc``, ``listing`` of each tmpfs, ``ro_write`` probes)."""
    _N[0] += 1
    result = logs / f"ns{_N[0]:03d}.json"
    opts: list[str] = []
    for d, size in tmpfs:
        opts += ["--tmpfs", str(d), size]
    for d in ro:
        opts += ["--ro", str(d)]
    prefix = ["unshare", "--mount", "--propagation", "private", "--", sys.executable,
              str(NSRUN), str(result), *opts, "--"]
    p = run(args, logs, prefix=prefix)
    assert p.popen.returncode == 0, p.stderr
    return p, json.loads(result.read_text(encoding="utf-8"))


#: test name -> (its body, the fixtures it takes): run in a background thread (conftest)
LANES: dict[str, tuple[Callable[..., None], tuple[str, ...]]] = {}


def lane(test_name: str, *fixtures: str) -> Callable[[Callable[..., None]], Callable[..., None]]:
    """Register ``fn(**fixtures)`` as the body of the test ``test_name``, to run in the
    background lane from the start of the session, beside the other tests (the machine has
    two cores; each command here uses one). The test itself waits for it (:func:`joined`)."""
    def register(fn: Callable[..., None]) -> Callable[..., None]:
        LANES[test_name] = (fn, fixtures)
        return fn
    return register


def joined(lanes: dict, test_name: str) -> None:
    """Wait for the background body of ``test_name``; its failure is this test's."""
    lanes[test_name].result()


def limited(file_size_b: int, ignore_sigxfsz: bool) -> list[str]:
    """A command prefix that sets ``RLIMIT_FSIZE`` (and ignores SIGXFSZ) then executes the
    command: the limit is set in the child without ``preexec_fn`` (unsafe beside threads)."""
    code = ("import os, resource, signal, sys; "
            f"resource.setrlimit(resource.RLIMIT_FSIZE, ({file_size_b}, {file_size_b})); "
            + ("signal.signal(signal.SIGXFSZ, signal.SIG_IGN); " if ignore_sigxfsz else "")
            + "os.execv(sys.argv[1], sys.argv[1:])")
    return [sys.executable, "-c", code]
