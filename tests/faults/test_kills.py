"""Killed at any point: SIGKILL at random instants and during the final rename, SIGTERM and
SIGINT, for run, simulate, robustness and reproduce-paper (the cohort: test_resume.py).

The guarantee checked after each kill: the output folder is as it was before (absent, or
the previous complete output) or the new complete one, never a mix; the worker processes
are gone; the next successful run of the same command leaves nothing beside the folder.
"""

from __future__ import annotations

import os
import signal
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest
from faultkit import (
    SHORT,
    SMALL,
    STOP_S,
    alive,
    beside,
    descendants,
    joined,
    kill_at,
    kill_when_paused,
    lane,
    ok,
    one_line,
    run,
    start,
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
                   n_random: int, exact: tuple[str, ...], pauses: tuple[str, ...] = (),
                   ref_first: bool = False, extra: tuple[Path, ...] = ()) -> dict[str, str]:
    """Kills of ``args(out, force)``, each checked, then a successful run after which
    nothing is left beside ``out`` (nor beside the ``extra`` folders the command writes).

    ``ref_first``: a complete run first (the kills then meet a previous output; else they
    meet none). Then the ``pauses`` of the final rename (the command stops itself there and
    is killed), then ``n_random`` kills at instants drawn uniformly over the length of a
    complete run (of the first one, or up to the first pause). What a kill leaves is the
    previous state or an output whose files are the final run's (``exact``: byte for byte).
    """
    took = 0.0
    if ref_first:
        t0 = time.monotonic()
        ok(run(args(out, False), logs))
        took = time.monotonic() - t0
    complete: list[dict[str, str]] = []   # must be whole outputs: checked against the last
    for point in pauses:
        before = tree(out)
        p = start(args(out, True), logs, env={PAUSE: f"{point}:{out.name}"})
        kill_when_paused(p)
        took = took or time.monotonic() - p.t0
        if point == "commit":   # stopped with the new output staged beside, unswapped
            assert tree(out) == before
            # its lock file stays (unlocked: the kernel released it): the next run proceeds
            assert (out.parent / f".{out.name}.lock").is_file()
        else:                   # swapped: the new output is in place, whole
            complete.append(tree(out))
        assert beside(out), "a kill in the final rename leaves its staging folder"
    for t in rng.uniform(0.05, 1.0, n_random) * took:
        before = tree(out)
        p = start(args(out, True), logs)
        kids: set[tuple[int, str]] = set()
        while time.monotonic() - p.t0 < t and p.popen.poll() is None:
            kids |= set(descendants(p.pid))
            time.sleep(0.02)
        sent = kill_at(p, t)
        p.wait()
        now = tree(out)
        if now != before:
            complete.append(now)
        # the worker processes die with it (PR_SET_PDEATHSIG): none goes on writing
        assert wait_until(lambda kids=kids: not alive(list(kids)), 5.0), \
            f"killed at {sent:.2f} s, left running: {kids}"
    ok(run(args(out, True), logs))
    ref = tree(out)
    for now in complete:
        assert _same_results(now, ref, exact), "a kill left a mix"
    for folder in (out, *extra):
        assert beside(folder) == [], f"left beside {folder}: {beside(folder)}"
    return ref


def test_run_killed_at_random_instants(session_dir, work):
    """With a previous output there (--force): it stays whole until the new one replaces it;
    the two worker processes of --jobs 2 die with the main one."""
    rng = np.random.default_rng(1001)
    base = work / "kill-run"

    def args(out: Path, force: bool) -> list[str]:
        return ["run", str(session_dir), "--out", str(out), "--quiet", "--variants", "H,noH",
                "--jobs", "2", *(["--force"] if force else [])]

    ref = _kill_scenario(args, base / "out", base / "logs", rng, n_random=2,
                         exact=(".csv",), ref_first=True)
    assert "run.json" in ref and "fused/squat_kinect2_noH.csv" in ref


def test_simulate_killed_at_random_instants_and_in_the_final_rename(work):
    """simulate is byte-deterministic: after any kill the folder is the reference, exactly."""
    rng = np.random.default_rng(1002)
    base = work / "kill-simulate"

    def args(out: Path, force: bool) -> list[str]:
        return ["simulate", str(out), *SMALL, "--seed", "3", *(["--force"] if force else [])]

    ref = _kill_scenario(args, base / "out", base / "logs", rng, n_random=3, exact=("",),
                         pauses=("commit", "exchanged"), ref_first=True)
    assert "session.toml" in ref


@lane("test_robustness_killed_at_random_instants_and_in_the_final_rename", "work")
def _robustness_kills(work: Path) -> None:
    rng = np.random.default_rng(1003)
    base = work / "kill-robustness"

    def args(out: Path, force: bool) -> list[str]:
        return ["robustness", "--profiles", "baseline", "--seed-list", "1000",
                "--repetitions", "1", "--variants", "H", "--out", str(out), "--quiet",
                *(["--force"] if force else [])]

    ref = _kill_scenario(args, base / "out", base / "logs", rng, n_random=1,
                         exact=(".csv",), pauses=("commit",))
    assert "robustness.csv" in ref


def test_robustness_killed_at_random_instants_and_in_the_final_rename(lanes):
    joined(lanes, "test_robustness_killed_at_random_instants_and_in_the_final_rename")


@lane("test_reproduce_paper_killed_at_random_instants_and_in_the_final_rename", "work")
def _reproduce_kills(work: Path) -> None:
    """reproduce-paper writes two folders (--work: the simulated session; --out: the run's
    files with comparison.md): each whole or as it was; --out appears in one rename."""
    rng = np.random.default_rng(1004)
    base = work / "kill-reproduce"
    session = base / "session"

    def args(out: Path, force: bool) -> list[str]:
        return ["reproduce-paper", "--out", str(out), "--work", str(session), "--seeds", "0",
                "--jobs", "1", "--quiet", *SHORT]

    ref = _kill_scenario(args, base / "out", base / "logs", rng, n_random=1,
                         exact=(".csv",), pauses=("commit",), extra=(session,))
    assert {"comparison.md", "run.json", "table2_joint_errors.csv"} <= set(ref)


def test_reproduce_paper_killed_at_random_instants_and_in_the_final_rename(lanes):
    joined(lanes, "test_reproduce_paper_killed_at_random_instants_and_in_the_final_rename")


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT], ids=["SIGTERM", "SIGINT"])
def test_run_stops_on_a_signal_with_its_workers(session_dir, work, sig):
    """SIGTERM / SIGINT (what Ctrl-C sends) while the worker processes fuse: the command stops
    within 2 s, one line, exit code 128 + signal; its workers are gone; nothing is left.
    Meanwhile a second run of the same output fails at once, naming the first."""
    rng = np.random.default_rng(1005 + int(sig))
    base = work / f"signal-run-{sig.name}"
    out = base / "out"
    args = ["run", str(session_dir), "--out", str(out), "--quiet", "--variants", "H,noH",
            "--jobs", "2"]
    p = start(args, base / "logs")
    assert wait_until(lambda: len(descendants(p.pid)) >= 2 or p.popen.poll() is not None), \
        "no worker process started"
    if sig == signal.SIGTERM:  # the run and its workers frozen meanwhile (its own group)
        os.killpg(p.pid, signal.SIGSTOP)
        second = run(args, base / "logs")
        assert second.popen.returncode == 1
        assert f"another kinect-eval run is writing it (pid {p.pid} " in one_line(second.stderr)
        os.killpg(p.pid, signal.SIGCONT)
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
               "--jobs", "2", "--quiet", *SHORT], base / "logs")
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
