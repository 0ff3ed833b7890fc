"""Killed at any point: SIGKILL at random instants and during the final rename, SIGTERM and
SIGINT, for run, simulate, robustness and reproduce-paper (the cohort: test_resume.py).

The guarantee checked after each kill: the output folder is as it was before (absent, or
the previous complete output) or the new complete one, never a mix; the worker processes
are gone; the next successful run of the same command leaves nothing beside the folder.
"""

from __future__ import annotations

import signal
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest
from faultkit import (
    SMALL,
    STOP_S,
    alive,
    beside,
    descendants,
    kill_at,
    kill_when_paused,
    ok,
    one_line,
    run,
    start,
    stopped,
    tree,
    wait_until,
)

pytestmark = pytest.mark.faults

PAUSE = "KINECT_EVAL_FAULT_PAUSE"


def _same_results(now: dict[str, str], ref: dict[str, str], exact: tuple[str, ...]) -> bool:
    """A complete output: the same files as the reference, those ending in ``exact`` (the
    deterministic tables) byte-identical (a run's timings, in its JSON, differ)."""
    return set(now) == set(ref) and all(now[k] == ref[k] for k in ref if k.endswith(exact))


Args = Callable[[Path, bool], list[str]]


def _kill_scenario(args: Args, out: Path, logs: Path, rng: np.random.Generator, *,
                   n_random: int, exact: tuple[str, ...], pauses: tuple[str, ...],
                   extra: tuple[Path, ...] = (), busy: bool = False) -> dict[str, str]:
    """The reference run, then kills at ``n_random`` random instants and at the ``pauses``
    of the final rename, each checked; then a successful run, after which nothing is left
    beside ``out`` (nor beside the ``extra`` folders the command writes). ``busy``: while
    stopped before its rename, a second run of the same output fails at once, naming it."""
    t0 = time.monotonic()
    ok(run(args(out, False), logs))
    took = time.monotonic() - t0
    ref = tree(out)
    assert ref, "the reference run wrote nothing"
    instants = rng.uniform(0.05, 1.0, n_random) * took
    for t in instants:
        p = start(args(out, True), logs)
        kids: list[tuple[int, str]] = []
        while time.monotonic() - p.t0 < t and p.popen.poll() is None:
            kids = sorted(set(kids) | set(descendants(p.pid)))
            time.sleep(0.02)
        sent = kill_at(p, t)
        p.wait()
        now = tree(out)
        assert now == ref or _same_results(now, ref, exact), f"killed at {sent:.2f} s: a mix"
        # the worker processes die with it (PR_SET_PDEATHSIG), none goes on writing
        assert wait_until(lambda kids=kids: not alive(kids), 5.0), f"left running: {kids}"
    for point in pauses:
        before = tree(out)
        p = start(args(out, True), logs, env={PAUSE: point})
        if busy:
            assert wait_until(lambda p=p: stopped(p.pid) or p.popen.poll() is not None)
            second = run(args(out, True), logs)
            assert second.popen.returncode == 1 and stopped(p.pid)
            assert f"another kinect-eval run is writing it (pid {p.pid} " in second.stderr
        kill_when_paused(p)
        now = tree(out)
        if point == "commit":   # stopped with the new output complete beside it, unswapped
            assert now == before
        else:                   # swapped: the new output is in place, whole
            assert _same_results(now, ref, exact)
        assert beside(out), "a kill during the final rename leaves its staging folder"
    ok(run(args(out, True), logs))
    assert _same_results(tree(out), ref, exact)
    for folder in (out, *extra):
        assert beside(folder) == [], f"left beside {folder}: {beside(folder)}"
    return ref


def test_run_killed_at_random_instants_and_in_the_final_rename(session_dir, work):
    rng = np.random.default_rng(1001)
    base = work / "kill-run"

    def args(out: Path, force: bool) -> list[str]:
        return ["run", str(session_dir), "--out", str(out), "--quiet", "--variants", "H,noH",
                "--jobs", "2", *(["--force"] if force else [])]

    _kill_scenario(args, base / "out", base / "logs", rng, n_random=3,
                   exact=(".csv",), pauses=("commit",), busy=True)
    # a run into a new folder killed at a random instant: the folder is absent or whole
    fresh = base / "fresh"
    p = start(args(fresh, False), base / "logs")
    kill_at(p, float(rng.uniform(3.0, 12.0)))
    p.wait()
    assert not fresh.exists() or (fresh / "run.json").is_file()
    ok(run(args(fresh, True), base / "logs"))
    assert beside(fresh) == []


def test_simulate_killed_at_random_instants_and_in_the_final_rename(work):
    """simulate is byte-deterministic: after any kill the folder is the reference, exactly."""
    rng = np.random.default_rng(1002)
    base = work / "kill-simulate"

    def args(out: Path, force: bool) -> list[str]:
        return ["simulate", str(out), *SMALL, "--seed", "3", *(["--force"] if force else [])]

    ref = _kill_scenario(args, base / "out", base / "logs", rng, n_random=3, exact=("",),
                         pauses=("commit", "exchanged"))
    assert "session.toml" in ref


def test_robustness_killed_at_random_instants(work):
    rng = np.random.default_rng(1003)
    base = work / "kill-robustness"

    def args(out: Path, force: bool) -> list[str]:
        return ["robustness", "--profiles", "baseline", "--seed-list", "1000",
                "--repetitions", "1", "--variants", "H", "--out", str(out), "--quiet",
                *(["--force"] if force else [])]

    ref = _kill_scenario(args, base / "out", base / "logs", rng, n_random=2, exact=(".csv",),
                         pauses=("commit",))
    assert "robustness.csv" in ref


def test_reproduce_paper_killed_at_random_instants(work):
    """reproduce-paper writes two folders (--work: the simulated session; --out: the run's
    files, comparison.md): each is whole or as it was, --out appears in one rename."""
    rng = np.random.default_rng(1004)
    base = work / "kill-reproduce"
    session = base / "session"

    def args(out: Path, force: bool) -> list[str]:
        return ["reproduce-paper", "--out", str(out), "--work", str(session), "--seeds", "0",
                "--jobs", "1", "--quiet", "--tasks", "squat", "--repetitions", "1",
                "--duration-s", "4"]

    ref = _kill_scenario(args, base / "out", base / "logs", rng, n_random=2,
                         exact=(".csv",), pauses=("commit",), extra=(session,))
    assert {"comparison.md", "run.json", "table2_joint_errors.csv"} <= set(ref)


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT], ids=["SIGTERM", "SIGINT"])
def test_run_stops_on_a_signal_with_its_workers(session_dir, work, sig):
    """SIGTERM / SIGINT (what Ctrl-C sends) while the worker processes fuse: the command stops
    within 2 s, one line, exit code 128 + signal; its workers are gone; nothing is left."""
    rng = np.random.default_rng(1005 + int(sig))
    base = work / f"signal-run-{sig.name}"
    out = base / "out"
    p = start(["run", str(session_dir), "--out", str(out), "--quiet", "--variants", "H,noH",
               "--jobs", "2"], base / "logs")
    assert wait_until(lambda: len(descendants(p.pid)) >= 2 or p.popen.poll() is not None), \
        "no worker process started"
    time.sleep(float(rng.uniform(0.0, 0.5)))
    kids = descendants(p.pid)
    assert p.popen.poll() is None and kids, p.stderr
    t_sent = time.monotonic()
    p.popen.send_signal(sig)
    rc = p.wait(timeout=30)
    took = time.monotonic() - t_sent
    assert rc == 128 + int(sig), p.stderr
    assert took <= STOP_S, f"{took:.2f} s to stop"
    assert one_line(p.stderr) == (f"interrupted by {sig.name}: stopped; no half-written "
                                  "output is left")
    assert alive(kids) == []
    assert not out.exists() and beside(out) == []


def test_reproduce_paper_stops_on_sigint_with_its_background_seeds(work):
    """reproduce-paper's multi-seed summary runs seeds in worker processes from the start:
    Ctrl-C stops them too, and neither folder is left half-written."""
    base = work / "signal-reproduce"
    out, session = base / "out", base / "session"
    p = start(["reproduce-paper", "--out", str(out), "--work", str(session), "--seeds", "2",
               "--jobs", "2", "--quiet", "--tasks", "squat", "--repetitions", "1",
               "--duration-s", "4"], base / "logs")
    assert wait_until(lambda: len(descendants(p.pid)) >= 2 or p.popen.poll() is not None)
    kids = descendants(p.pid)
    t_sent = time.monotonic()
    p.popen.send_signal(signal.SIGINT)
    assert p.wait(timeout=30) == 130, p.stderr
    assert time.monotonic() - t_sent <= STOP_S
    assert one_line(p.stderr).startswith("interrupted by SIGINT")
    assert alive(kids) == []
    assert not out.exists() and beside(out) == []
    assert not session.exists() or (session / "session.toml").is_file()
    assert beside(session) == []
