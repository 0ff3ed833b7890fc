"""Two runs, one output: the second fails at once naming the first (its pid, host, start,
command), or waits with ``--wait``; the folder is always one run's whole output."""

from __future__ import annotations

import json
import os
import signal
import socket
import time

import pytest
from faultkit import (
    SMALL,
    beside,
    ok,
    one_line,
    run,
    start,
    stopped,
    tree,
    wait_until,
)

pytestmark = pytest.mark.faults


def test_a_second_simulate_fails_at_once_or_waits(work):
    base = work / "two-runs"
    logs = base / "logs"
    out = base / "out"
    ref = {seed: base / f"ref{seed}" for seed in (1, 2)}
    for seed, folder in ref.items():
        ok(run(["simulate", str(folder), *SMALL, "--seed", str(seed)], logs))
    trees = {seed: tree(folder) for seed, folder in ref.items()}
    assert trees[1] != trees[2]

    # the first run, stopped with its output staged (so it holds the lock while "writing")
    a = start(["simulate", str(out), *SMALL, "--seed", "1"], logs,
              env={"KINECT_EVAL_FAULT_PAUSE": "commit"})
    assert wait_until(lambda: stopped(a.pid) or a.popen.poll() is not None), a.stderr
    holder = json.loads((base / ".out.lock").read_text())
    assert holder["pid"] == a.pid and holder["host"] == socket.gethostname()
    assert "simulate" in holder["command"] and holder["started"]

    # a second run fails at once (the first is still stopped), naming the first
    b = run(["simulate", str(out), *SMALL, "--seed", "2"], logs)
    assert b.popen.returncode == 1 and stopped(a.pid)
    line = one_line(b.stderr)
    assert f"error: {out}: another kinect-eval run is writing it (pid {a.pid} on " in line
    assert "simulate" in line and "--wait" in line, line
    assert not out.exists()

    # with --wait it waits, says so, and goes on when the first is done
    c = start(["simulate", str(out), *SMALL, "--seed", "2", "--force", "--wait"], logs)
    assert wait_until(lambda: "waiting: " in c.stderr or c.popen.poll() is not None), c.stderr
    assert c.popen.poll() is None and not out.exists()
    assert f"pid {a.pid}" in c.stderr
    os.kill(a.pid, signal.SIGCONT)
    seen = []
    while c.popen.poll() is None:  # meanwhile --out is one run's whole output, or absent
        seen.append(tree(out))
        time.sleep(0.05)
    assert a.wait() == 0 and c.popen.returncode == 0, (a.stderr, c.stderr)
    assert all(t in ({}, trees[1], trees[2]) for t in seen)
    assert trees[1] in seen or not seen  # the first run's output was in place before
    assert tree(out) == trees[2]
    assert beside(out) == []
